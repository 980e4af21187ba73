"""What seals a level and what leaks, case by case, on small levels written here.

Each test is one way a released, sealed level was once found leaking: the rules follow what
mappers rely on (ericw-tools' qbsp is the reference the corpus verdicts come from).
"""

from __future__ import annotations

from pathlib import Path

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
