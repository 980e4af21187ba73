"""Clip hulls, and levels that load and play in a real Quake engine."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from bspcheck import check_indices, hull_point_contents

from brushwork.bsp.compile import compile_map
from brushwork.formats import bspfile
from brushwork.formats import contents as C
from brushwork.formats.mapbuild import box, hollow, level

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
ENGINE_CHECK = SHARED / "tools" / "engine-check"
GAMEDATA = SHARED / "engine" / "openquartz" / "id1"

SOLID, EMPTY = C.SOLID, C.EMPTY


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    """A 512 x 512 x 256 room (floor at z 0, wall at x 0) with a clip brush, a pool of water
    and a ramp."""
    world = hollow(0, 0, 0, 512, 512, 256, "wall")
    world += [box(300, 300, 0, 364, 364, 128, "clip"),
              box(400, 32, 0, 480, 112, 48, "*water")]
    # a wedge: a ramp rising along +y
    world.append("{\n( 100 100 0 ) ( 100 200 0 ) ( 100 200 50 ) ramp 0 0 0 1 1\n"
                 "( 160 200 0 ) ( 160 100 0 ) ( 160 200 50 ) ramp 0 0 0 1 1\n"
                 "( 100 100 0 ) ( 160 100 0 ) ( 160 200 0 ) ramp 0 0 0 1 1\n"
                 "( 100 200 0 ) ( 160 200 0 ) ( 160 200 50 ) ramp 0 0 0 1 1\n"
                 "( 160 200 50 ) ( 160 100 0 ) ( 100 100 0 ) ramp 0 0 0 1 1\n}\n")
    path = tmp_path_factory.mktemp("hulls") / "room.map"
    path.write_text(level(world, [{"classname": "info_player_start", "origin": "256 256 24"}]))
    return bspfile.read_bsp(compile_map(path).bsp_path)


def test_player_box_on_the_floor(room):
    # the player's box reaches 24 below its origin: it fits with its origin 24 above the floor
    assert hull_point_contents(room, 1, (256, 256, 24.5)) == EMPTY
    assert hull_point_contents(room, 1, (256, 256, 23.5)) == SOLID
    assert hull_point_contents(room, 0, (256, 256, 1)) == EMPTY
    # the large hull is as tall below (24) and reaches 64 above: ceiling at 256
    assert hull_point_contents(room, 2, (256, 256, 191.5)) == EMPTY
    assert hull_point_contents(room, 2, (256, 256, 192.5)) == SOLID
    assert hull_point_contents(room, 1, (256, 256, 223.5)) == EMPTY
    assert hull_point_contents(room, 1, (256, 256, 224.5)) == SOLID


def test_box_reaches_the_wall(room):
    """10 units in front of a wall: the player's box (16 wide) touches it, a point does not."""
    p = (10, 256, 100)
    assert hull_point_contents(room, 1, p) == SOLID
    assert hull_point_contents(room, 0, p) == EMPTY
    assert hull_point_contents(room, 1, (16.5, 256, 100)) == EMPTY
    assert hull_point_contents(room, 2, (16.5, 256, 100)) == SOLID
    assert hull_point_contents(room, 2, (32.5, 256, 100)) == EMPTY


def test_clip_brush_blocks_only_the_hulls(room):
    inside = (332, 332, 64)
    assert hull_point_contents(room, 0, inside) == EMPTY
    assert hull_point_contents(room, 1, inside) == SOLID
    # and it is grown like any brush: 16 units beyond its side
    assert hull_point_contents(room, 1, (300 - 15, 332, 64)) == SOLID
    assert hull_point_contents(room, 1, (300 - 17, 332, 64)) == EMPTY
    names = {room.textures[room.texinfo["miptex"][t]].name for t in room.faces["texinfo"]}
    assert "clip" not in names


def test_liquids_do_not_block(room):
    p = (440, 72, 40)
    assert hull_point_contents(room, 0, p) == C.WATER
    assert hull_point_contents(room, 1, p) == EMPTY


def test_ramp_is_bevelled(room):
    """Beside the ramp's sloped face the box stops where it touches the slope, and past
    the ramp's top edge it stops at the edge, not at the slope's plane extended."""
    # above the middle of the slope (z = 25 at y = 150): the box's bottom corner touches
    # the slope where it is highest under the box (y = 166, z = 33)
    assert hull_point_contents(room, 1, (130, 150, 24 + 33 + 1)) == EMPTY
    assert hull_point_contents(room, 1, (130, 150, 24 + 33 - 1)) == SOLID
    # beyond the high end (y = 200), 20 units past: the slope's plane there would be at
    # z = 60, but the ramp ends; only the vertical end face counts
    assert hull_point_contents(room, 1, (130, 220, 24 + 20)) == EMPTY
    # beside the ramp along x: the box's side reaches 16
    assert hull_point_contents(room, 1, (100 - 15, 190, 40)) == SOLID
    assert hull_point_contents(room, 1, (100 - 17, 190, 40)) == EMPTY


def test_every_clip_index_in_range(room):
    check_indices(room)
    assert len(room.clipnodes) > 10
    m = room.models[0]
    assert m["headnode"][1] != m["headnode"][2]


def test_noclip_leaves_them_out(tmp_path):
    path = tmp_path / "r.map"
    path.write_text(level(hollow(0, 0, 0, 256, 256, 128, "wall"),
                          [{"classname": "info_player_start", "origin": "128 128 24"}]))
    bsp = bspfile.read_bsp(compile_map(path, noclip=True).bsp_path)
    assert len(bsp.clipnodes) == 0


def test_submodel_has_hulls(tmp_path):
    path = tmp_path / "door.map"
    text = level(hollow(0, 0, 0, 512, 256, 128, "wall"),
                 [{"classname": "info_player_start", "origin": "64 128 24"}])
    text += "{\n\"classname\" \"func_wall\"\n" + box(200, 0, 0, 216, 256, 128, "door") + "}\n"
    path.write_text(text)
    bsp = bspfile.read_bsp(compile_map(path).bsp_path)
    assert hull_point_contents(bsp, 1, (190, 128, 64), model=1) == SOLID
    assert hull_point_contents(bsp, 1, (180, 128, 64), model=1) == EMPTY
    assert hull_point_contents(bsp, 0, (190, 128, 64), model=1) == EMPTY


# --- the real engine ----------------------------------------------------------------------------
def _engine_ready() -> str | None:
    if not ENGINE_CHECK.exists() or not GAMEDATA.is_dir():
        return "../shared/engine or ../shared/tools/engine-check not present"
    if not (shutil.which("quakespasm") or Path("/usr/games/quakespasm").exists()):
        return "quakespasm is not installed (Debian package quakespasm)"
    if not shutil.which("Xvfb"):
        return "Xvfb is not installed (Debian package xvfb)"
    return None


def _engine_check(bsp_path: Path, shot: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(ENGINE_CHECK), str(GAMEDATA), str(bsp_path),
                           "--screenshot", str(shot)], capture_output=True, text=True,
                          timeout=200, check=False)


@pytest.mark.skipif(_engine_ready() is not None, reason=_engine_ready() or "")
@pytest.mark.parametrize("name", ["d3_house", "d4_office", "d5_start", "d6_e1m1",
                                  "d7_lq_e0m1", "d8_lq_e1m1"])
def test_level_plays_in_quakespasm(name, compiled_corpus, tmp_path):
    result = compiled_corpus(name)
    shot = tmp_path / f"{name}.png"
    proc = _engine_check(result.bsp_path, shot)
    last = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr
    assert proc.returncode == 0, last
    assert "engine-check: PASS" in last
    assert shot.exists()
    # the picture shows the level, not the void: it is not one flat colour
    from PIL import Image
    pixels = np.asarray(Image.open(shot).convert("L"), dtype=np.float64)
    assert pixels.std() > 8


@pytest.mark.skipif(_engine_ready() is not None, reason=_engine_ready() or "")
def test_example_player_stands_on_the_floor(tmp_path):
    for f in ("example.map", "example.wad"):
        shutil.copy(ROOT / "examples" / f, tmp_path / f)
    result = compile_map(tmp_path / "example.map")
    proc = _engine_check(result.bsp_path, tmp_path / "shot.png")
    assert proc.returncode == 0, proc.stdout[-2000:]
    # the player start is at z 24 with the box's bottom 24 below: it stays there
    assert "Viewpos: (128 256 24)" in proc.stdout
