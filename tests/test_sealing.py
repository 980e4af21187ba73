"""What seals a level and what leaks, case by case, on small levels written here.

Each test is one way a released, sealed level was once found leaking: the rules follow what
mappers rely on (ericw-tools' qbsp is the reference the corpus verdicts come from).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from brushwork.bsp.compile import compile_map
from brushwork.formats import bspfile
from brushwork.formats import contents as C
from brushwork.formats.mapbuild import box, entity, hollow, level


def compile_text(tmp_path: Path, text: str, name: str = "lvl.map", **kw):
    p = tmp_path / name
    p.write_text(text)
    return compile_map(p, noclip=True, **kw)


def room(**kw) -> list[str]:
    """A closed 256 x 256 x 128 room whose floor's top is z=0 (walls 16 thick)."""
    return hollow(0, 0, 0, 256, 256, 128, "wall", **kw)


START = {"classname": "info_player_start", "origin": "64 128 32"}


def test_no_entities_is_not_a_leak(tmp_path):
    # nothing to flood from: nothing is filled, and the origin, here in the void below the
    # room, does not count as someone standing there
    world = hollow(0, 0, 64, 256, 256, 192, "wall")
    r = compile_text(tmp_path, level(world))
    assert not r.leaked and r.pts_path is None
    assert not (tmp_path / "lvl.pts").exists()
    assert r.counts["filled leaves"] == 0


def test_light_flush_on_outer_face_does_not_leak(tmp_path):
    # the light's origin lies exactly on the outside face of the -x wall (x = -16): it
    # touches the wall, it does not stand in the void
    r = compile_text(tmp_path, level(room(), [START, {"classname": "light",
                                                      "origin": "-16 128 64"}]))
    assert not r.leaked
    # one step further out it is in the void, and that is a leak
    r2 = compile_text(tmp_path, level(room(), [START, {"classname": "light",
                                                       "origin": "-17 128 64"}]), "b.map")
    assert r2.leaked and r2.leak_entity == "light"


def test_nofill_entity_in_the_void_does_not_leak(tmp_path):
    void_light = {"classname": "light", "origin": "-512 128 64"}
    r = compile_text(tmp_path, level(room(), [START, dict(void_light, _nofill="1")]))
    assert not r.leaked
    r2 = compile_text(tmp_path, level(room(), [START, void_light]), "b.map")
    assert r2.leaked and r2.leak_entity == "light"


def test_brush_entity_origin_occupies_its_leaf(tmp_path):
    # a brush entity's origin key places it like a point entity: in the void, it leaks
    door = entity({"classname": "func_door", "origin": "-512 0 0"},
                  [box(16, 16, 0, 32, 32, 64, "door")])
    r = compile_text(tmp_path, level(room(), [START]) + door)
    assert r.leaked and r.leak_entity == "func_door"
    # without an origin (the usual case) it sits at 0 0 0, which is not a position
    door = entity({"classname": "func_door"}, [box(16, 16, 0, 32, 32, 64, "door")])
    r2 = compile_text(tmp_path, level(room(), [START]) + door, "b.map")
    assert not r2.leaked
    bsp = bspfile.read_bsp(r2.bsp_path)
    assert len(bsp.models) == 2
    assert C.SOLID in set(bsp.leaves["contents"].tolist())


def brush(inside, *faces) -> str:
    """A brush from faces given as (three whole-unit points, texture), each plane's normal
    turned to point away from the point `inside`, as editors write them."""
    lines = []
    centre = np.array(inside, dtype=float)
    for (p0, p1, p2), tex in faces:
        a, b, c = (np.array(p, dtype=float) for p in (p0, p1, p2))
        n = np.cross(a - b, c - b)
        if n @ (centre - b) > 0:  # the normal must point away from the brush's inside
            p0, p2 = p2, p0
        pts = " ".join("( " + " ".join(str(int(v)) for v in p) + " )" for p in (p0, p1, p2))
        lines.append(f"{pts} {tex} 0 0 0 1 1\n")
    return "{\n" + "".join(lines) + "}\n"


def slanted_divider() -> list[str]:
    """Two wall brushes that meet at one vertical edge, at (-2588, 2894), along two
    slanted planes of different slopes (as rock walls are often built). The slanted planes
    pass through whole-unit points, but their distances from the origin are not whole:
    -3436.99... for the western one."""
    z0, z1 = 0, 128
    west = brush((-2700, 2900, 64),
        (((-2844, 0, z0), (-2844, 1, z0), (-2844, 0, z1)), "rock"),           # x = -2844
        (((-2588, 2894, z0), (-2588, 2895, z0), (-2588, 2894, z1)), "rock"),  # x = -2588
        (((0, 2926, z0), (1, 2926, z0), (0, 2926, z1)), "rock"),              # y = 2926
        (((-2588, 2894, z0), (-2835, 2832, z0), (-2588, 2894, z1)), "rock"),  # slant, south
        (((0, 0, z1), (1, 0, z1), (0, 1, z1)), "rock"),
        (((0, 0, z0), (1, 0, z0), (0, 1, z0)), "rock"))
    east = brush((-2500, 2880, 64),
        (((-2588, 0, z0), (-2588, 1, z0), (-2588, 0, z1)), "rock"),           # x = -2588
        (((-2460, 0, z0), (-2460, 1, z0), (-2460, 0, z1)), "rock"),           # x = -2460
        (((0, 2862, z0), (1, 2862, z0), (0, 2862, z1)), "rock"),              # y = 2862
        (((-2588, 2894, z0), (-2576, 2897, z0), (-2588, 2894, z1)), "rock"),  # slant, north
        (((0, 0, z1), (1, 0, z1), (0, 1, z1)), "rock"),
        (((0, 0, z0), (1, 0, z0), (0, 1, z0)), "rock"))
    return [west, east]


def test_slanted_walls_meeting_at_an_edge_seal(tmp_path):
    # a box cut in two by the divider; the northern half is open to the void, the player
    # stands in the southern one: the only way out is through the edge where they meet
    world = hollow(-2844, 2638, 0, -2460, 3150, 128, "wall", skip=("+y",)) + slanted_divider()
    start = {"classname": "info_player_start", "origin": "-2700 2700 64"}
    r = compile_text(tmp_path, level(world, [start]))
    assert not r.leaked
    assert r.counts["filled leaves"] > 0
    # the slanted plane is where the map puts it: rounding its distance to -3437 would
    # move the face 0.004 units and open a sheet of empty space at the corner
    bsp = bspfile.read_bsp(r.bsp_path)
    pl = bsp.planes
    slant = np.abs(pl["normal"][:, 1]) > 0.9
    slant &= np.abs(pl["normal"][:, 0] - np.sign(pl["normal"][:, 0]) * 0.243459) < 1e-4
    assert slant.any()
    assert np.abs(np.abs(pl["dist"][slant].astype(np.float64)) - 3436.99573).min() < 1e-3
    corner = np.abs(bsp.vertices["point"][:, :2].astype(np.float64) - [-2588, 2894]).max(axis=1)
    assert corner.min() < 1e-3
    # the same divider pulled apart by one unit does leak, through the slot
    world[-1] = world[-1].replace("-2588 ", "-2587 ")
    r2 = compile_text(tmp_path, level(world, [start]), "b.map")
    assert r2.leaked


# --- the trees written ------------------------------------------------------------------------
def tree_owners(bsp) -> tuple[dict[int, list[int]], list[str]]:
    """Walk each model's node tree: the models that reach each leaf (but the shared solid
    leaf 0), and every node or leaf whose box is not inside its parent's."""
    owners: dict[int, list[int]] = {}
    bad: list[str] = []
    ch = bsp.nodes["children"].astype(np.int64)
    for mi, m in enumerate(bsp.models):
        stack = [int(m["headnode"][0])]
        while stack:
            n = stack.pop()
            lo, hi = bsp.nodes[n]["mins"] - 1, bsp.nodes[n]["maxs"] + 1
            for c in ch[n]:
                box = bsp.nodes[c] if c >= 0 else bsp.leaves[-c - 1]
                if c >= 0:
                    stack.append(int(c))
                elif c == -1:
                    continue
                else:
                    owners.setdefault(int(-c - 1), []).append(mi)
                if (box["mins"] < lo).any() or (box["maxs"] > hi).any():
                    bad.append(f"{'node' if c >= 0 else 'leaf'} {c} of model {mi}")
    return owners, bad


def test_clip_only_brush_entity(tmp_path):
    # a func_wall made of clip alone: nothing to draw, but it must block, so its box is
    # the clip brush's, and its one-leaf tree still gives each leaf a single parent
    wall = entity({"classname": "func_wall"}, [box(96, 96, 0, 160, 160, 96, "clip")])
    p = tmp_path / "lvl.map"
    p.write_text(level(room(), [START]) + wall)
    r = compile_map(p)
    bsp = bspfile.read_bsp(r.bsp_path)
    assert len(bsp.models) == 2
    assert bsp.models[1]["mins"].tolist() == [96, 96, 0]
    assert bsp.models[1]["maxs"].tolist() == [160, 160, 96]
    assert bsp.models[1]["numfaces"] == 0
    owners, bad = tree_owners(bsp)
    assert bad == []
    assert all(len(m) == 1 for m in owners.values())
    assert any(m == [1] for m in owners.values())
    # it blocks the player: hull 1 is solid in its middle
    from bspcheck import hull_point_contents
    assert hull_point_contents(bsp, 1, (128, 128, 48), model=1) == C.SOLID
    assert hull_point_contents(bsp, 1, (128, 128, 300), model=1) != C.SOLID
    from brushwork.geometry.check import check_file
    assert check_file(r.bsp_path).problems == []


def test_sliver_between_rocks_makes_no_world_sized_face(tmp_path):
    # three slanted rocks whose nearly coplanar sides leave a sliver between them: the
    # pieces of its boundary are all too small to keep, and the polygon on the plane that
    # splits it must still stay inside it, not span the world
    data = Path(__file__).parent / "data" / "sliver_rocks.map"
    r = compile_map(data, output=tmp_path / "rocks.bsp", noclip=True)
    bsp = bspfile.read_bsp(r.bsp_path)
    m = bsp.models[0]
    assert len(bsp.faces) > 10
    for i in range(len(bsp.faces)):
        v = bsp.face_vertices(i)
        assert (v >= m["mins"] - 1).all() and (v <= m["maxs"] + 1).all(), i
    _owners, bad = tree_owners(bsp)
    assert bad == []


def test_first_textured_side_decides_what_a_brush_is(tmp_path):
    # the room's +x wall has one side textured clip (its outer face) or water: it is still
    # a wall, as its first side says, and seals
    for odd in ("clip", "*water", "sky1"):
        world = room(skip=("+x",))
        wall = box(256, -16, 0, 272, 272, 128, "wall").splitlines(keepends=True)
        wall[1] = wall[1].replace(" wall ", f" {odd} ")  # the first side: x = 272, outside
        wall[1], wall[3] = wall[3], wall[1]              # ... but listed third
        r = compile_text(tmp_path, level(world + ["".join(wall)], [START]), f"{odd[-4:]}.map")
        assert not r.leaked, odd
    # a brush whose first side is clip is a clip brush: it stops the player, not the flood
    wall = box(256, -16, 0, 272, 272, 128, "clip")
    r = compile_text(tmp_path, level(room(skip=("+x",)) + [wall], [START]), "clip2.map")
    assert r.leaked


def test_waterskip_surface_is_not_drawn(tmp_path):
    world = room() + [box(0, 0, 0, 256, 256, 64, "*waterskip")]
    r = compile_text(tmp_path, level(world, [START]))
    bsp = bspfile.read_bsp(r.bsp_path)
    names = {bsp.textures[t].name.lower() for t in bsp.texinfo["miptex"][bsp.faces["texinfo"]]}
    assert "*waterskip" not in names
    assert C.WATER in set(bsp.leaves["contents"].tolist())


def test_boxes_nest_where_leaves_have_no_portals(tmp_path):
    # slivers between these brushes lose every portal; with no entity nothing is filled,
    # so they are written, and each still needs a box inside its parent's
    data = Path(__file__).parent / "data" / "cut_off_leaves.map"
    r = compile_map(data, output=tmp_path / "cave.bsp", noclip=True)
    bsp = bspfile.read_bsp(r.bsp_path)
    owners, bad = tree_owners(bsp)
    assert bad == []
    assert owners and all(m == [0] for m in owners.values())
