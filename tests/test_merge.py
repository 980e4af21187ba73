"""Face merging and lightmap subdivision: what a level designer would check."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bspcheck import oriented

from brushwork.bsp.brushes import PlaneTable, TexInfoTable
from brushwork.bsp.merge import Face, merge_faces, subdivide_faces
from brushwork.formats import contents as C
from brushwork.geometry.winding import winding_area


def floor_square(x0, y0, x1, y1, z=0.0) -> np.ndarray:
    return oriented([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], (0, 0, 1))


def floor_face(planes, x0, y0, x1, y1, texinfo=0, node=0, leaves=(1,), contents=C.EMPTY):
    pn = planes.find(np.array([0.0, 0.0, 1.0]), 0.0)
    return Face(pn, texinfo, floor_square(x0, y0, x1, y1), node, list(leaves), contents)


def is_convex(w: np.ndarray, normal: np.ndarray) -> bool:
    n = len(w)
    for i in range(n):
        a, b, c = w[i - 1], w[i], w[(i + 1) % n]
        if np.cross(a - b, c - b) @ normal < -1e-6:
            return False
    return True


def lightmap_size(w: np.ndarray, vecs: np.ndarray) -> tuple[int, int]:
    """Luxels a side as a Quake engine computes them."""
    out = []
    for ax in range(2):
        s = w @ vecs[ax, :3] + vecs[ax, 3]
        out.append(math.ceil(s.max() / 16) - math.floor(s.min() / 16) + 1)
    return out[0], out[1]


def test_two_squares_make_one_rectangle():
    planes = PlaneTable()
    faces = [floor_face(planes, 0, 0, 64, 64, leaves=[3]),
             floor_face(planes, 64, 0, 128, 64, leaves=[1, 3])]
    out = merge_faces(faces, planes)
    assert len(out) == 1
    w = out[0].winding
    assert len(w) == 4  # the two points in the middle of the long sides are gone
    assert winding_area(w) == pytest.approx(128 * 64)
    assert sorted(map(tuple, w[:, :2].tolist())) == [(0, 0), (0, 64), (128, 0), (128, 64)]
    assert out[0].leaves == [1, 3]
    # still clockwise seen from above
    n = np.cross(w[0] - w[1], w[2] - w[1])
    assert n[2] > 0


def test_l_of_three_squares_stays_convex():
    planes = PlaneTable()
    faces = [floor_face(planes, 0, 0, 64, 64), floor_face(planes, 64, 0, 128, 64),
             floor_face(planes, 0, 64, 64, 128)]
    out = merge_faces(faces, planes)
    assert len(out) == 2
    up = np.array([0.0, 0.0, 1.0])
    assert all(is_convex(f.winding, up) for f in out)
    assert sum(winding_area(f.winding) for f in out) == pytest.approx(3 * 64 * 64)


def test_strip_of_many_squares_merges_fully():
    planes = PlaneTable()
    rng = np.random.default_rng(1)
    order = rng.permutation(20)
    faces = [floor_face(planes, 32 * i, 0, 32 * (i + 1), 32) for i in order]
    out = merge_faces(faces, planes)
    assert len(out) == 1
    assert len(out[0].winding) == 4
    assert winding_area(out[0].winding) == pytest.approx(20 * 32 * 32)


def test_grid_of_squares_merges_to_one():
    planes = PlaneTable()
    faces = [floor_face(planes, 16 * i, 16 * j, 16 * (i + 1), 16 * (j + 1))
             for i in range(6) for j in range(5)]
    out = merge_faces(faces, planes)
    assert len(out) == 1
    assert winding_area(out[0].winding) == pytest.approx(96 * 80)


@pytest.mark.parametrize("field,value", [("texinfo", 1), ("node", 7), ("contents", C.WATER)])
def test_different_texture_node_or_contents_never_merge(field, value):
    planes = PlaneTable()
    a = floor_face(planes, 0, 0, 64, 64)
    b = floor_face(planes, 64, 0, 128, 64)
    setattr(b, field, value)
    out = merge_faces([a, b], planes)
    assert len(out) == 2


def test_faces_seen_from_opposite_sides_never_merge():
    planes = PlaneTable()
    a = floor_face(planes, 0, 0, 64, 64)
    pn_down = planes.find(np.array([0.0, 0.0, -1.0]), 0.0)
    b = Face(pn_down, 0, oriented(floor_square(64, 0, 128, 64), (0, 0, -1)), 0, [1], C.EMPTY)
    assert pn_down == a.planenum ^ 1
    assert len(merge_faces([a, b], planes)) == 2


def test_merge_keeps_order_and_untouched_faces():
    planes = PlaneTable()
    lone = floor_face(planes, 500, 500, 520, 520, texinfo=3)
    faces = [lone, floor_face(planes, 0, 0, 64, 64), floor_face(planes, 64, 0, 128, 64)]
    out = merge_faces(faces, planes)
    assert len(out) == 2
    assert out[0] is lone


def test_squares_that_only_touch_at_a_corner_stay_apart():
    planes = PlaneTable()
    faces = [floor_face(planes, 0, 0, 64, 64), floor_face(planes, 64, 64, 128, 128)]
    assert len(merge_faces(faces, planes)) == 2


def test_triangles_merge_into_a_square_on_a_slope():
    planes = PlaneTable()
    n = np.array([1.0, 0.0, 1.0]) / math.sqrt(2)
    pn = planes.find(n, 0.0)
    normal = planes.normal(pn)
    p = [(0, 0, 0), (0, 64, 0), (-64, 64, 64), (-64, 0, 64)]
    t1 = oriented([p[0], p[1], p[2]], normal)
    t2 = oriented([p[0], p[2], p[3]], normal)
    out = merge_faces([Face(pn, 0, t1, 0, [1]), Face(pn, 0, t2, 0, [2])], planes)
    assert len(out) == 1
    assert len(out[0].winding) == 4
    assert is_convex(out[0].winding, normal)
    assert out[0].leaves == [1, 2]


def make_texinfo(vecs) -> TexInfoTable:
    ti = TexInfoTable()
    ti.find(np.asarray(vecs, dtype=np.float64), 0, 0)
    return ti


def test_long_strip_is_cut_to_the_lightmap_limit():
    planes = PlaneTable()
    ti = make_texinfo([[1, 0, 0, 0], [0, 1, 0, 0]])
    face = floor_face(planes, 0, 0, 1000, 16)
    out = subdivide_faces([face], planes, ti)
    assert len(out) > 1
    vecs = ti.vec_array(0)
    for f in out:
        assert max(lightmap_size(f.winding, vecs)) <= 16
        assert f.texinfo == face.texinfo and f.node == face.node and f.leaves == face.leaves
    assert sum(winding_area(f.winding) for f in out) == pytest.approx(1000 * 16)


def test_small_face_is_left_whole():
    planes = PlaneTable()
    ti = make_texinfo([[1, 0, 0, 0], [0, 1, 0, 0]])
    face = floor_face(planes, 0, 0, 200, 200)
    out = subdivide_faces([face], planes, ti)
    assert out == [face]


def test_sky_and_liquids_are_not_cut():
    planes = PlaneTable()
    ti = TexInfoTable()
    ti.find(np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]]), 0, C.TEX_SPECIAL)
    face = floor_face(planes, 0, 0, 4000, 4000)
    assert subdivide_faces([face], planes, ti) == [face]


def rotated_vecs(deg: float, scale_s: float, scale_t: float, offset=(7.0, -3.0)) -> np.ndarray:
    a = math.radians(deg)
    s = np.array([math.cos(a), math.sin(a), 0.0]) / scale_s
    t = np.array([-math.sin(a), math.cos(a), 0.0]) / scale_t
    return np.array([[*s, offset[0]], [*t, offset[1]]])


@pytest.mark.parametrize("vecs", [
    rotated_vecs(0, 0.5, 0.5),
    rotated_vecs(0, 2.0, 2.0),
    rotated_vecs(45, 1.0, 1.0),
    rotated_vecs(30, 0.5, 2.0),
    rotated_vecs(-60, 1.3, 0.7, offset=(0.25, 100.5)),
    # skewed: s axis leans out of the floor, t axis not square to s
    np.array([[0.8, 0.3, 0.5, 11.0], [0.2, 1.1, -0.4, 5.0]]),
])
def test_rotated_scaled_and_skewed_projections(vecs):
    planes = PlaneTable()
    ti = make_texinfo(vecs)
    faces = [floor_face(planes, 0, 0, 1000, 16), floor_face(planes, -300, -200, 700, 900)]
    out = subdivide_faces(faces, planes, ti)
    v = ti.vec_array(0)
    for f in out:
        assert max(lightmap_size(f.winding, v)) <= 16
        assert np.allclose(f.winding[:, 2], 0.0)
    area_in = sum(winding_area(f.winding) for f in faces)
    assert sum(winding_area(f.winding) for f in out) == pytest.approx(area_in)


def test_a_face_on_a_wall_with_the_axis_through_it():
    # t runs along the wall's normal: t is constant over the face and needs no cut
    planes = PlaneTable()
    ti = make_texinfo([[0, 1, 0, 0], [1, 0, 0, 0]])
    pn = planes.find(np.array([1.0, 0.0, 0.0]), 0.0)
    w = oriented([(0, 0, 0), (0, 600, 0), (0, 600, 64), (0, 0, 64)], (1, 0, 0))
    out = subdivide_faces([Face(pn, 0, w, 0, [1])], planes, ti)
    v = ti.vec_array(0)
    assert len(out) >= 3
    for f in out:
        assert max(lightmap_size(f.winding, v)) <= 16


def test_merge_then_subdivide():
    planes = PlaneTable()
    ti = make_texinfo([[1, 0, 0, 0], [0, 1, 0, 0]])
    faces = [floor_face(planes, 64 * i, 64 * j, 64 * (i + 1), 64 * (j + 1))
             for i in range(10) for j in range(10)]
    merged = merge_faces(faces, planes)
    out = subdivide_faces(merged, planes, ti)
    assert len(out) < len(faces)
    v = ti.vec_array(0)
    assert all(max(lightmap_size(f.winding, v)) <= 16 for f in out)
    assert sum(winding_area(f.winding) for f in out) == pytest.approx(640 * 640)


def test_subdivide_rejects_a_limit_it_cannot_meet():
    planes = PlaneTable()
    ti = make_texinfo([[1, 0, 0, 0], [0, 1, 0, 0]])
    with pytest.raises(ValueError):
        subdivide_faces([floor_face(planes, 0, 0, 64, 64)], planes, ti, max_luxels=2)
