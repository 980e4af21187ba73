"""Shared vertices, T-junction mending and edge sharing."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from bspcheck import oriented

from brushwork.bsp.brushes import PlaneTable
from brushwork.bsp.merge import Face
from brushwork.bsp.tjunc import build_edges, face_points
from brushwork.formats import contents as C


def floor_face(planes, x0, y0, x1, y1, contents=C.EMPTY, node=0):
    pn = planes.find(np.array([0.0, 0.0, 1.0]), 0.0)
    w = oriented([(x0, y0, 0), (x1, y0, 0), (x1, y1, 0), (x0, y1, 0)], (0, 0, 1))
    return Face(pn, 0, w, node, [1], contents)


def box_faces(planes, lo, hi, rng, pieces=3, node=0, contents=C.EMPTY) -> list[Face]:
    """The six outward faces of a box, each cut into a grid of rectangles at random places,
    so neighbouring sides meet with T-junctions along the box's edges."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    faces = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for sign in (-1.0, 1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            coord = hi[axis] if sign > 0 else lo[axis]
            pn = planes.find(normal, sign * coord)
            cu = np.unique(np.concatenate([[lo[u], hi[u]],
                                           rng.integers(lo[u] + 1, hi[u], pieces - 1)]))
            cv = np.unique(np.concatenate([[lo[v], hi[v]],
                                           rng.integers(lo[v] + 1, hi[v], pieces - 1)]))
            for i in range(len(cu) - 1):
                for j in range(len(cv) - 1):
                    pts = []
                    for a, b in ((cu[i], cv[j]), (cu[i + 1], cv[j]), (cu[i + 1], cv[j + 1]),
                                 (cu[i], cv[j + 1])):
                        p = np.zeros(3)
                        p[axis] = coord
                        p[u] = a
                        p[v] = b
                        pts.append(p)
                    faces.append(Face(pn, 0, oriented(pts, normal), node + axis * 2 + (sign > 0),
                                      [1], contents))
    return faces


def directed_uses(data) -> Counter:
    uses = Counter()
    for i in range(len(data.face_first)):
        s = data.surfedges[data.face_first[i]:data.face_first[i] + data.face_count[i]]
        e = data.edges[np.abs(s)]
        a = np.where(s >= 0, e[:, 0], e[:, 1])
        b = np.where(s >= 0, e[:, 1], e[:, 0])
        for x, y in zip(a.tolist(), b.tolist()):
            uses[(x, y)] += 1
    return uses


def test_big_square_beside_two_small_ones_gets_the_midpoint():
    planes = PlaneTable()
    faces = [floor_face(planes, 0, 0, 128, 128), floor_face(planes, 128, 0, 192, 64),
             floor_face(planes, 128, 64, 192, 128)]
    data = build_edges(faces)
    assert data.tjunctions_fixed == 1
    big = face_points(data, 0)
    assert len(big) == 5
    assert any(np.allclose(p, (128, 64, 0)) for p in big)
    assert data.face_count.tolist() == [5, 4, 4]
    assert len(data.vertices) == 8
    # the midpoint sits between the big square's corners on its right side, in order
    k = next(i for i, p in enumerate(big) if np.allclose(p, (128, 64, 0)))
    side = {tuple(big[k - 1]), tuple(big[(k + 1) % 5])}
    assert side == {(128.0, 0.0, 0.0), (128.0, 128.0, 0.0)}


def test_two_faces_share_an_edge_as_plus_and_minus():
    planes = PlaneTable()
    faces = [floor_face(planes, 0, 0, 64, 64), floor_face(planes, 64, 0, 128, 64)]
    data = build_edges(faces)
    assert data.edges[0].tolist() == [0, 0]
    assert len(data.edges) == 1 + 7  # 8 uses, one edge shared
    s0 = set(data.surfedges[0:4].tolist())
    s1 = set(data.surfedges[4:8].tolist())
    shared = [e for e in s0 if -e in s1]
    assert len(shared) == 1
    e = abs(shared[0])
    assert sorted(map(tuple, data.vertices[data.edges[e]][:, :2].tolist())) == [(64, 0), (64, 64)]
    assert data.surfedges.dtype == np.int32
    assert data.tjunctions_fixed == 0


def test_outline_from_edges_matches_the_face():
    planes = PlaneTable()
    faces = [floor_face(planes, 0, 0, 64, 64), floor_face(planes, 64, 0, 128, 64)]
    data = build_edges(faces)
    for i, f in enumerate(faces):
        assert np.allclose(face_points(data, i), f.winding)


def test_points_a_hair_apart_become_one_vertex():
    planes = PlaneTable()
    a = floor_face(planes, 0, 0, 64, 64)
    b = floor_face(planes, 64, 0, 128, 64)
    b.winding = b.winding + np.array([0.004, -0.003, 0.0])
    data = build_edges([a, b])
    assert len(data.vertices) == 6
    assert len(data.edges) == 1 + 7
    # a shared vertex takes the first face's point
    mid = data.vertices[np.abs(data.vertices[:, 0] - 64) < 0.1]
    assert sorted(map(tuple, mid.tolist())) == [(64, 0, 0), (64, 64, 0)]


def test_near_whole_coordinates_are_snapped():
    planes = PlaneTable()
    a = floor_face(planes, 0, 0, 64, 64)
    a.winding = a.winding + np.array([0.0004, -0.0002, 0.0])
    data = build_edges([a])
    assert np.all(data.vertices == np.round(data.vertices))


def test_an_edge_is_used_at_most_once_each_way():
    planes = PlaneTable()
    # three faces on one edge (a fin): the third use needs an edge of its own
    f1 = floor_face(planes, 0, 0, 64, 64)
    f2 = floor_face(planes, 64, 0, 128, 64)
    pn = planes.find(np.array([1.0, 0.0, 0.0]), 64.0)
    fin = Face(pn, 0, oriented([(64, 0, 0), (64, 64, 0), (64, 64, 64), (64, 0, 64)], (1, 0, 0)),
               1, [1], C.EMPTY)
    data = build_edges([f1, f2, fin])
    counts = Counter(abs(int(s)) for s in data.surfedges)
    assert max(counts.values()) <= 2
    pos = Counter(int(s) for s in data.surfedges)
    assert max(pos.values()) == 1  # no edge twice in one direction
    assert 0 not in pos


def test_faces_of_different_contents_or_models_do_not_share_edges():
    planes = PlaneTable()
    a = floor_face(planes, 0, 0, 64, 64)
    b = floor_face(planes, 64, 0, 128, 64, contents=C.WATER)
    data = build_edges([a, b])
    assert len(data.edges) == 1 + 8
    a = floor_face(planes, 0, 0, 64, 64)
    b = floor_face(planes, 64, 0, 128, 64)
    data = build_edges([a, b], model=[0, 1])
    assert len(data.edges) == 1 + 8
    assert len(data.vertices) == 8


def test_no_tjunction_mending_across_models():
    planes = PlaneTable()
    faces = [floor_face(planes, 0, 0, 128, 128), floor_face(planes, 128, 0, 192, 64),
             floor_face(planes, 128, 64, 192, 128)]
    data = build_edges(faces, model=[0, 1, 1])
    assert data.tjunctions_fixed == 0
    data = build_edges(faces, model=[0, 0, 0])
    assert data.tjunctions_fixed == 1


def test_box_with_mismatched_cuts_is_closed_after_mending():
    planes = PlaneTable()
    rng = np.random.default_rng(5)
    faces = box_faces(planes, (0, 0, 0), (256, 192, 128), rng, pieces=4)
    data = build_edges(faces)
    assert data.tjunctions_fixed > 0
    uses = directed_uses(data)
    # watertight: every directed edge is matched by one the other way, and each edge is
    # shared by exactly the two faces on either side of it
    for (a, b), n in uses.items():
        assert n == 1
        assert uses[(b, a)] == 1
    assert len(data.edges) - 1 == len(data.surfedges) // 2


def test_every_vertex_lies_on_its_face_plane():
    planes = PlaneTable()
    rng = np.random.default_rng(2)
    faces = []
    for k in range(4):
        lo = np.array([k * 300, 0, 0])
        faces += box_faces(planes, lo, lo + rng.integers(64, 256, 3), rng, pieces=3, node=k * 6)
    # a slope too
    n = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    pn = planes.find(n, 0.0)
    faces.append(Face(pn, 0, oriented([(0, -100, 0), (0, -40, 0), (-64, -40, 64),
                                       (-64, -100, 64)], planes.normal(pn)), 99, [1]))
    data = build_edges(faces)
    for i, f in enumerate(faces):
        pts = face_points(data, i)
        d = pts @ planes.normal(f.planenum) - planes.dist(f.planenum)
        assert np.abs(d).max() < 0.02
        # still clockwise seen from the front
        c = pts.mean(axis=0)
        area_normal = sum(np.cross(pts[j - 1] - c, pts[j] - c) for j in range(len(pts)))
        assert area_normal @ planes.normal(f.planenum) < 0


def test_thousands_of_faces():
    planes = PlaneTable()
    rng = np.random.default_rng(7)
    faces = []
    for k in range(60):
        lo = np.array([(k % 8) * 600, (k // 8) * 600, rng.integers(-50, 50)])
        faces += box_faces(planes, lo, lo + rng.integers(100, 500, 3), rng, pieces=4,
                           node=k * 6)
    assert len(faces) > 3000
    data = build_edges(faces)
    assert len(data.face_first) == len(faces)
    assert int(data.face_count.sum()) == len(data.surfedges)
    assert np.all(data.face_count >= 4)
    assert data.tjunctions_fixed > 0
    uses = directed_uses(data)
    assert all(uses[(b, a)] == 1 for (a, b) in uses)
    assert np.abs(data.surfedges).max() == len(data.edges) - 1


def test_empty_input():
    data = build_edges([])
    assert data.edges.shape == (1, 2)
    assert len(data.surfedges) == 0


CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"


def reference_faces(name: str):
    from brushwork.formats.bspfile import read_bsp

    path = CORPUS / "reference_bsp" / name
    if not path.exists():
        pytest.skip("../shared/corpus not present")
    bsp = read_bsp(path)
    node_of = np.full(len(bsp.faces), -1)
    for i, n in enumerate(bsp.nodes):
        node_of[n["firstface"]:n["firstface"] + n["numfaces"]] = i
    model_of = np.zeros(len(bsp.faces), dtype=np.int64)
    for m, mod in enumerate(bsp.models):
        model_of[mod["firstface"]:mod["firstface"] + mod["numfaces"]] = m
    faces = [Face(int(f["planenum"]) * 2 + int(f["side"]), int(f["texinfo"]),
                  bsp.face_vertices(i).astype(np.float64), int(node_of[i]), [], 0)
             for i, f in enumerate(bsp.faces)]
    return bsp, faces, model_of


def test_reference_level_edges_come_out_as_the_original_tools_made_them():
    # d3_house's faces already carry the original qbsp's T-junction vertices: welding and
    # sharing them again must give the same vertex, edge and surfedge counts
    bsp, faces, model = reference_faces("d3_house.bsp")
    data = build_edges(faces, model)
    assert data.tjunctions_fixed == 0
    assert len(data.vertices) == len(bsp.vertices)
    assert len(data.edges) == len(bsp.edges)
    assert len(data.surfedges) == len(bsp.surfedges)
    for i, f in enumerate(faces):
        assert np.allclose(face_points(data, i), f.winding, atol=1e-3)


def test_reference_level_mending_only_adds_points_on_edges():
    bsp, faces, model = reference_faces("d4_office.bsp")
    data = build_edges(faces, model)
    assert len(data.vertices) == len(bsp.vertices)
    for i, f in enumerate(faces):
        pts = face_points(data, i)
        # every original corner is kept, in order; anything added lies on an edge
        assert len(pts) >= len(f.winding)
        a = f.winding
        for p in pts:
            p0, p1 = a, np.roll(a, -1, axis=0)
            d = p1 - p0
            t = np.clip(((p - p0) * d).sum(axis=1) / (d * d).sum(axis=1), 0, 1)
            assert np.linalg.norm(p0 + t[:, None] * d - p, axis=1).min() < 0.02


def test_merge_subdivide_and_mend_leave_boxes_closed():
    from brushwork.bsp.brushes import TexInfoTable
    from brushwork.bsp.merge import merge_faces, subdivide_faces

    planes = PlaneTable()
    ti = TexInfoTable()
    ti.find(np.array([[0.7, 0.5, 0.3, 3.0], [-0.2, 0.6, 0.7, -5.0]]), 0, 0)
    rng = np.random.default_rng(11)
    faces = []
    for k in range(5):
        lo = np.array([k * 1500, 0, 0])
        faces += box_faces(planes, lo, lo + rng.integers(300, 1200, 3), rng, pieces=3,
                           node=k * 6)
    merged = merge_faces(faces, planes)
    assert len(merged) == 30  # every side of every box back in one piece
    cut = subdivide_faces(merged, planes, ti)
    assert len(cut) > len(merged)
    data = build_edges(cut)
    assert data.tjunctions_fixed > 0
    uses = directed_uses(data)
    assert all(n == 1 and uses[(b, a)] == 1 for (a, b), n in uses.items())
