"""Entities Quake's own game code deletes at spawn (objerror): the bsp stage warns at each
one's line in the map and leaves it out of the entity lump, unless -keepspawnerrors."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from brushwork.bsp.compile import compile_map
from brushwork.formats.bspfile import parse_entities, read_bsp
from brushwork.formats.mapbuild import box, entity, hollow, level

SHARED = Path(__file__).resolve().parents[2] / "shared"
ENGINE_CHECK = SHARED / "tools" / "engine-check"
GAMEDATA = SHARED / "engine" / "openquartz" / "id1"
START = {"classname": "info_player_start", "origin": "64 64 32"}
GOOD = [
    {"classname": "path_corner", "targetname": "p2", "target": "p1", "origin": "200 64 40"},
    {"classname": "info_teleport_destination", "targetname": "dest", "origin": "200 200 40"},
    {"classname": "item_sigil", "spawnflags": "1", "origin": "128 200 40"},
    # ruled out of every skill and deathmatch: never spawned, so never an objerror
    {"classname": "path_corner", "spawnflags": "3840", "origin": "40 200 40"},
    {"classname": "Path_Corner", "origin": "40 180 40"},  # no spawn function of that name
]
BAD = [  # (keys, what the warning says)
    ({"classname": "path_corner", "target": "p2", "origin": "100 100 40"},
     "path_corner at (100 100 40) has no targetname"),
    ({"classname": "info_teleport_destination", "targetname": "", "origin": "120 40 40"},
     "info_teleport_destination at (120 40 40) has no targetname"),
    ({"classname": "item_sigil", "spawnflags": "0", "origin": "150 40 40"},
     "item_sigil at (150 40 40) has no spawnflags"),
]


def make_level(tmp_path):
    """A room with a door (kept), a trigger_teleport without a target and a trigger_multiple
    with a health and the notouch flag (both brush entities, both objerrors), and the point
    entities of GOOD and BAD; returns the map and each bad entity's line and warning."""
    world = hollow(0, 0, 0, 256, 256, 128, "wall")
    brush_ents = [
        entity({"classname": "trigger_teleport"}, [box(16, 16, 0, 48, 48, 64, "trigger")]),
        entity({"classname": "func_door", "angle": "90"}, [box(96, 120, 0, 160, 136, 96, "door")]),
        entity({"classname": "trigger_multiple", "health": "10", "spawnflags": "1"},
               [box(200, 16, 0, 240, 48, 64, "trigger")]),
    ]
    text = level(world, [START, {"classname": "light", "origin": "128 128 100"}] + GOOD
                 + [keys for keys, _ in BAD])
    cut = text.index('{\n"classname" "info_player_start"')
    text = text[:cut] + "".join(brush_ents) + text[cut:]
    path = tmp_path / "spawn.map"
    path.write_text(text)
    lines = text.splitlines()
    expected = []
    for keys, said in BAD + [({"classname": "trigger_teleport"}, "trigger_teleport (1 brush) has "
                              "no target"),
                             ({"classname": "trigger_multiple", "health": "10"},
                              "trigger_multiple (1 brush) has both a health and the notouch")]:
        probe = f'"{keys["classname"]}"'
        tail = f'"origin" "{keys["origin"]}"' if "origin" in keys else None
        for i, ln in enumerate(lines):
            if ln == f'"classname" {probe}' and (tail is None or tail in lines[i:i + 5]):
                expected.append((i, said))  # the entity's "{" is the line before (1-based i)
                break
    assert len(expected) == len(BAD) + 2
    return path, expected


def brushwork(*args):
    return subprocess.run([sys.executable, "-m", "brushwork", *map(str, args)],
                          capture_output=True, text=True, timeout=300, check=False)


def lump(bsp_path):
    return [dict(e) for e in parse_entities(read_bsp(bsp_path).entities)]


def test_each_spawn_error_is_warned_at_its_line(tmp_path):
    src, expected = make_level(tmp_path)
    out = brushwork("bsp", src, "-q")
    assert out.returncode == 0, out.stderr
    warned = [ln for ln in out.stderr.splitlines() if "deletes it at spawn" in ln]
    assert len(warned) == len(expected)
    for line, said in expected:
        hit = [w for w in warned if w.startswith(f"{src}:{line}: warning: bsp: {said}")]
        assert len(hit) == 1, (line, said, warned)
        assert "left out of the entity lump" in hit[0]
    assert 'movetarget_f: "monster_movetarget: no targetname"' in out.stderr


def test_the_entity_lump_leaves_them_out(tmp_path):
    src, _ = make_level(tmp_path)
    r = compile_map(src)
    ents = lump(r.bsp_path)
    names = [e["classname"] for e in ents]
    assert names.count("path_corner") == 2  # p2 and the never-spawned one
    assert not any(e["classname"] == "path_corner" and not e.get("targetname")
                   and e.get("spawnflags") != "3840" for e in ents)
    assert names.count("info_teleport_destination") == 1
    assert [e["spawnflags"] for e in ents if e["classname"] == "item_sigil"] == ["1"]
    assert "Path_Corner" in names
    assert "trigger_teleport" not in names and "trigger_multiple" not in names
    # the dropped brush entities make no models: the world and the door only
    assert len(r.bsp.models) == 2
    assert [e["model"] for e in ents if "model" in e] == ["*1"]
    assert next(e for e in ents if e.get("model") == "*1")["classname"] == "func_door"


def test_keepspawnerrors_keeps_them_and_still_warns(tmp_path):
    src, expected = make_level(tmp_path)
    out = brushwork("bsp", "-keepspawnerrors", src, "-q")
    assert out.returncode == 0, out.stderr
    warned = [ln for ln in out.stderr.splitlines() if "deletes it at spawn" in ln]
    assert len(warned) == len(expected) and all("kept as asked" in w for w in warned)
    ents = lump(src.with_suffix(".bsp"))
    names = [e["classname"] for e in ents]
    assert names.count("path_corner") == 3 and "trigger_teleport" in names
    assert len(read_bsp(src.with_suffix(".bsp")).models) == 4


def _engine_missing() -> str | None:
    if not ENGINE_CHECK.exists() or not GAMEDATA.is_dir():
        return "../shared/engine or ../shared/tools/engine-check not present"
    if not (shutil.which("quakespasm") or Path("/usr/games/quakespasm").exists()):
        return "quakespasm is not installed (Debian package quakespasm)"
    return None


@pytest.mark.skipif(_engine_missing() is not None, reason=_engine_missing() or "")
def test_quakespasm_meets_no_object_error(tmp_path):
    """The server runs the stock game code on the level: no OBJECT ERROR when they are left
    out, one per entity when they are kept."""
    src, expected = make_level(tmp_path)
    for keep in (False, True):
        out = brushwork("bsp", *(["-keepspawnerrors"] if keep else []), src, "-q")
        assert out.returncode == 0, out.stderr
        run = subprocess.run(["bash", str(ENGINE_CHECK), str(GAMEDATA), str(src.with_suffix(
            ".bsp")), "--verbose"], capture_output=True, text=True, timeout=200, check=False)
        log = run.stdout + run.stderr
        if keep:
            named = {ln.split("OBJECT ERROR in ")[1] for ln in log.splitlines()
                     if "error: QuakeC OBJECT ERROR in " in ln}
            assert len(named) == len(expected), log[-2000:]
            assert run.returncode == 1
        else:
            assert "OBJECT ERROR" not in log
            assert run.returncode == 0, log[-2000:]
