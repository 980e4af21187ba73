"""`_phong` (smooth normals across edges), as ericw-tools gives it: an octagonal pillar whose
sides are lit as one round surface, so that the lightmap runs on across the edges between
its sides where without the key it steps.

The level: a closed 512 x 512 x 256 room, the pillar (128 units across, floor to ceiling)
in its middle, a light in front of it. The bsp stage writes which faces are smoothed beside
the level (LEVEL.texinfo.json, as the reference's qbsp does); light reads it back.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_light import lightmaps
from test_vis import _box_brush

from brushwork.bsp.compile import compile_map
from brushwork.formats.bspfile import read_bsp
from brushwork.formats.texinfoflags import decode_flags, flags_path
from brushwork.light.compile import light_bsp

CENTRE = np.array([256.0, 256.0])
# an octagon 128 across: its sides are 45 degrees apart
OCTAGON = [(26.5, -64), (64, -26.5), (64, 26.5), (26.5, 64), (-26.5, 64), (-64, 26.5),
           (-64, -26.5), (-26.5, -64)]
LIGHT = (256, 64, 128)


def _plane_text(p1, p2, p3, texture="wall") -> str:
    return " ".join("( " + " ".join(f"{c:g}" for c in p) + " )" for p in (p1, p2, p3)) + \
        f" {texture} 0 0 0 1 1"


def _outward(pts, inside):
    """The three points in the order whose plane faces away from `inside`."""
    a, b, c = (np.array(p, float) for p in pts)
    n = np.cross(a - b, c - b)
    return pts if n @ (np.array(inside, float) - b) < 0 else (pts[2], pts[1], pts[0])


def _pillar() -> str:
    lines = ["{"]
    mid = (CENTRE[0], CENTRE[1], 128.0)
    for i, (x0, y0) in enumerate(OCTAGON):
        x1, y1 = OCTAGON[(i + 1) % len(OCTAGON)]
        p = [(CENTRE[0] + x0, CENTRE[1] + y0, 0.0), (CENTRE[0] + x1, CENTRE[1] + y1, 0.0),
             (CENTRE[0] + x1, CENTRE[1] + y1, 64.0)]
        lines.append(_plane_text(*_outward(p, mid)))
    for z in (0.0, 256.0):
        p = [(0.0, 0.0, z), (64.0, 0.0, z), (0.0, 64.0, z)]
        lines.append(_plane_text(*_outward(p, mid)))
    lines.append("}")
    return "\n".join(lines)


def _level(pillar_class: str, pillar_keys: str, world_keys: str = "") -> str:
    walls = [((-16, -16, -16), (528, 528, 0)), ((-16, -16, 256), (528, 528, 272)),
             ((-16, -16, 0), (0, 528, 256)), ((512, -16, 0), (528, 528, 256)),
             ((0, -16, 0), (512, 0, 256)), ((0, 512, 0), (512, 528, 256))]
    text = '{\n"classname" "worldspawn"\n' + world_keys
    text += "\n".join(_box_brush(a, b, "wall") for a, b in walls) + "\n}\n"
    text += f'{{\n"classname" "{pillar_class}"\n{pillar_keys}{_pillar()}\n}}\n'
    text += '{{\n"classname" "light"\n"origin" "{} {} {}"\n"light" "400"\n}}\n'.format(*LIGHT)
    text += '{\n"classname" "info_player_start"\n"origin" "64 64 32"\n}\n'
    return text


def _compile(tmp_path: Path, name: str, text: str, **light) -> Path:
    src = tmp_path / f"{name}.map"
    src.write_text(text)
    path = compile_map(src).bsp_path
    light_bsp(path, bounce=0, **light)
    return path


def _edge_steps(path: Path) -> list[float]:
    """Round mid-height, for the two edges either side of the face toward the light (the
    next ones round are where the light's grazing angle ends: a step of its own), the jump
    between the mean of the luxels within 12 units of the edge on one side and the other."""
    bsp = read_bsp(path)
    edges = [np.array(OCTAGON[k]) + CENTRE for k in (0, 7)]
    near: list[dict[tuple, list[float]]] = [{} for _ in edges]
    for f, world, mono, _col in lightmaps(bsp):
        pts = bsp.face_vertices(f)
        pl = bsp.planes[bsp.faces[f]["planenum"]]
        n = pl["normal"].astype(float) * (-1 if bsp.faces[f]["side"] else 1)
        if abs(n[2]) > 0.01 or np.linalg.norm(pts[:, :2].mean(axis=0) - CENTRE) > 80:
            continue   # not a side of the pillar
        row = np.abs(world[:, 2] - 128) < 40
        for e, v in enumerate(edges):
            d = np.linalg.norm(pts[:, :2] - v, axis=1)
            if d.min() > 0.5:
                continue   # this side does not hold that edge
            t = np.array([-n[1], n[0]])   # along the face, into it from the edge
            t = t if (pts[np.argmax(d), :2] - v) @ t > 0 else -t
            u = (world[:, :2] - v) @ t
            key = tuple(np.round(n, 2))   # the side (the tree may cut it in pieces)
            near[e].setdefault(key, []).extend(mono[0][row & (u > 0) & (u < 12)].tolist())
    steps = []
    for sides in near:
        assert len(sides) == 2 and all(sides.values()), "an edge between two lit sides"
        a, b = (float(np.mean(v)) for v in sides.values())
        steps.append(abs(a - b))
    return steps


@pytest.fixture(scope="module")
def lit(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("phong")
    return {
        "plain": _compile(tmp, "plain", _level("func_detail", "")),
        "phong": _compile(tmp, "phong", _level("func_detail", '"_phong" "1"\n')),
        "narrow": _compile(tmp, "narrow", _level("func_detail",
                                                 '"_phong" "1"\n"_phong_angle" "30"\n')),
        "model": _compile(tmp, "model", _level("func_wall", '"_phong" "1"\n')),
        "off": _compile(tmp, "off", _level("func_wall", '"_phong" "1"\n', '"_phong" "0"\n')),
    }


def test_side_file_lists_the_smoothed_faces(lit):
    bsp = read_bsp(lit["phong"])
    flags = decode_flags(flags_path(lit["phong"]).read_bytes(), len(bsp.texinfo))
    smooth = {i for i, p in enumerate(flags) if p}
    pillar = {int(bsp.faces[f]["texinfo"]) for f in range(len(bsp.faces))
              if np.linalg.norm(bsp.face_vertices(f)[:, :2].mean(axis=0) - CENTRE) < 70}
    used = {int(bsp.faces[f]["texinfo"]) for f in range(len(bsp.faces))}
    # the pillar's sides, and no wall (its top and bottom, buried, left no faces)
    assert smooth & used and smooth & used <= pillar and not smooth & (used - pillar)
    assert all(flags[i].angle == 89 for i in smooth)       # `_phong 1`: 89 degrees
    narrow = read_bsp(lit["narrow"])
    got = decode_flags(flags_path(lit["narrow"]).read_bytes(), len(narrow.texinfo))
    assert {p.angle for p in got if p} == {30}
    assert not flags_path(lit["plain"]).exists()           # nothing smoothed, no file


def test_stale_side_file_is_removed(tmp_path):
    src = tmp_path / "level.map"
    src.write_text(_level("func_group", '"_phong" "1"\n'))
    path = compile_map(src).bsp_path
    assert json.loads(flags_path(path).read_text())
    src.write_text(_level("func_group", ""))
    compile_map(src)
    assert not flags_path(path).exists()


def test_phong_makes_the_lightmap_run_on_across_edges(lit):
    plain = _edge_steps(lit["plain"])
    smooth = _edge_steps(lit["phong"])
    assert min(plain) > 8                          # flat sides: a step at every edge
    assert max(smooth) < 0.35 * min(plain)         # smoothed: the light runs on
    # an angle below the 45 degrees between the sides smooths nothing
    assert np.allclose(_edge_steps(lit["narrow"]), plain, atol=1.0)


def test_brush_model_phong_key_and_worldspawn_switch(lit):
    plain = _edge_steps(lit["plain"])
    assert max(_edge_steps(lit["model"])) < 0.35 * min(plain)   # light reads the entity
    assert np.allclose(_edge_steps(lit["off"]), plain, atol=1.0)  # worldspawn `_phong 0`


def test_bad_side_file_is_one_error(tmp_path):
    from brushwork.errors import BrushworkError
    path = lit_path = tmp_path / "level.map"
    path.write_text(_level("func_detail", '"_phong" "1"\n'))
    bsp_path = compile_map(path).bsp_path
    flags_path(bsp_path).write_text('{"99999": {"phong_angle": 89}}')
    with pytest.raises(BrushworkError, match="texinfo '99999' is not one of"):
        light_bsp(bsp_path, bounce=0)
    flags_path(bsp_path).write_text("{not json")
    with pytest.raises(BrushworkError, match="not a texinfo settings file"):
        light_bsp(bsp_path, bounce=0)
    assert lit_path.exists()


def _ledge(keys: str) -> str:
    """A sky-roofed room and a block hanging in it whose face toward +x meets a chamfer
    below it at 45 degrees; the sun is straight overhead."""
    from brushwork.formats.mapbuild import box, hollow
    world = hollow(0, 0, 0, 512, 512, 512, "wall", skip=("+z",))
    world.append(box(-16, -16, 512, 528, 528, 528, "sky1"))
    inside = (256.0, 256.0, 224.0)
    planes = [((320, 0, 320), (320, 64, 320), (320, 0, 160)),      # +x, vertical
              ((320, 0, 160), (320, 64, 160), (288, 0, 128)),      # the chamfer
              ((0, 0, 128), (64, 0, 128), (0, 64, 128)),           # bottom
              ((192, 0, 0), (192, 64, 0), (192, 0, 64)),           # -x
              ((0, 192, 0), (64, 192, 0), (0, 192, 64)),           # -y
              ((0, 320, 0), (64, 320, 0), (0, 320, 64)),           # +y
              ((0, 0, 320), (64, 0, 320), (0, 64, 320))]           # top
    lines = ["{"] + [_plane_text(*_outward(p, inside)) for p in planes] + ["}"]
    text = '{\n"classname" "worldspawn"\n"_sunlight" "200"\n"_sunlight_mangle" "0 -90 0"\n'
    text += "".join(world) + "}\n"
    text += f'{{\n"classname" "func_detail"\n{keys}' + "\n".join(lines) + "\n}\n"
    text += '{\n"classname" "info_player_start"\n"origin" "64 64 32"\n}\n'
    return text


def _vertical_face_rows(path: Path) -> tuple[float, float]:
    """The mean light of the block's +x face near its top and near the chamfer."""
    bsp = read_bsp(path)
    top, low = [], []
    for f, world, mono, _col in lightmaps(bsp):
        pts = bsp.face_vertices(f)
        if not (np.abs(pts[:, 0] - 320) < 0.5).all() or pts[:, 2].min() < 159:
            continue
        inside = (world[:, 1] > 200) & (world[:, 1] < 312)
        top.extend(mono[0][inside & (world[:, 2] > 280) & (world[:, 2] < 316)].tolist())
        low.extend(mono[0][inside & (world[:, 2] > 162) & (world[:, 2] < 190)].tolist())
    assert top and low
    return float(np.mean(top)), float(np.mean(low))


def test_bent_normals_do_not_put_out_the_sun(tmp_path):
    """The sun grazes the vertical face; smoothed with the chamfer below, its normals there
    turn away from the sun, which the reference then lights as at a right angle."""
    flat = _vertical_face_rows(_compile(tmp_path, "flat", _ledge("")))
    smooth = _vertical_face_rows(_compile(tmp_path, "smooth", _ledge('"_phong" "1"\n')))
    assert flat[0] > 20 and abs(flat[0] - flat[1]) <= 1          # sun at a right angle
    assert abs(smooth[1] - flat[1]) <= 1 and abs(smooth[0] - flat[0]) <= 1
