"""Ambient sounds in the real engine: Quakespasm plays the water ambient beside water in a level
brushwork compiled, and not when vis was told `-noambientwater`.

Quakespasm sets its ambient channels' volumes every frame from `ambient_sound_level` of the
leaf the listener stands in (S_UpdateAmbientSounds), and with `snd_show 1` prints each frame
how many channels are playing (`----(N)----`). The client runs with sound on SDL's dummy
audio driver, under a private Xvfb display; the level has no other sound source, so N counts
the water ambient alone.
"""

from __future__ import annotations

import os
import pwd
import secrets
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from brushwork.bsp.compile import compile_map
from brushwork.formats.bspfile import read_bsp
from brushwork.formats.mapbuild import box, hollow, level
from brushwork.geometry.bsputil import point_leaf
from brushwork.vis.compile import vis_bsp

SHARED = Path(__file__).resolve().parents[2] / "shared"
GAMEDATA = SHARED / "engine" / "openquartz" / "id1"
ENGINE = shutil.which("quakespasm") or "/usr/games/quakespasm"
START = (128.0, 128.0, 24.0)
AMBIENT_WATER = 0


def _missing() -> str | None:
    if not (GAMEDATA / "sound" / "ambience" / "water1.wav").is_file():
        return "../shared/engine/openquartz (game data with ambience/water1.wav) not present"
    if not Path(ENGINE).is_file():
        return "quakespasm is not installed (Debian package quakespasm)"
    if not shutil.which("Xvfb"):
        return "Xvfb is not installed"
    return None


def _level(tmp_path: Path, name: str, **vis) -> Path:
    """A closed room, its far half a pool of water; the player starts on the dry half."""
    world = hollow(0, 0, 0, 512, 256, 192, "wall") + [box(256, 0, 0, 512, 256, 48, "*water")]
    text = level(world, [{"classname": "info_player_start",
                          "origin": " ".join(f"{c:g}" for c in START)},
                         {"classname": "light", "origin": "256 128 160", "light": "300"}])
    src = tmp_path / f"{name}.map"
    src.write_text(text)
    bsp = compile_map(src).bsp_path
    vis_bsp(bsp, **vis)
    return bsp


def _channels_playing(bsp: Path, tmp_path: Path) -> list[int]:
    """Run the client on the level for 150 frames, then read `snd_show` for three frames."""
    base = tmp_path / "base"
    game = "amb" + secrets.token_hex(5)   # a new folder name: safe to remove afterwards
    (base / game / "maps").mkdir(parents=True)
    (base / "id1").symlink_to(GAMEDATA)
    shutil.copy(bsp, base / game / "maps" / "amb.bsp")
    (base / game / "quake.rc").write_text("exec default.cfg\nstuffcmds\n")
    # one command a frame ("wait"); "quit" in the game needs the console first
    script = ["map amb", *["wait"] * 150, "snd_show 1", *["wait"] * 3, "snd_show 0",
              "toggleconsole", "quit"]
    (base / game / "amb.cfg").write_text("\n".join(script) + "\n")
    cwd = tmp_path / "run"
    cwd.mkdir()
    userdir = Path(pwd.getpwuid(os.getuid()).pw_dir) / ".quakespasm" / game
    read_fd, write_fd = os.pipe()
    xvfb = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "400x300x24",
                             "-nolisten", "tcp"], pass_fds=(write_fd,),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    try:
        display = os.read(read_fd, 32).decode().strip()
        os.close(read_fd)
        env = {**os.environ, "DISPLAY": f":{display}", "SDL_AUDIODRIVER": "dummy",
               "LIBGL_ALWAYS_SOFTWARE": "1"}
        subprocess.run([ENGINE, "-basedir", str(base), "-game", game, "-window", "-width",
                        "320", "-height", "240", "-condebug", "-nojoy", "-nomouse", "-noudp",
                        "+exec", "amb.cfg"], cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                       capture_output=True, timeout=120, check=False)
    finally:
        xvfb.terminate()
        xvfb.wait(timeout=10)
        shutil.rmtree(userdir, ignore_errors=True)
    log = (cwd / "qconsole.log").read_text(errors="replace").splitlines()
    assert any(line.startswith("Audio:") for line in log), "the engine started no sound"
    return [int(line[5:line.index(")")]) for line in log if line.startswith("----(")]


def _water_level_at_start(bsp_path: Path) -> int:
    """The water ambient of the leaf the start is in (the engine's walk down the tree)."""
    bsp = read_bsp(bsp_path)
    leaf = point_leaf(bsp, np.array(START))
    return int(bsp.leaves["ambient"][leaf, AMBIENT_WATER])


@pytest.mark.skipif(_missing() is not None, reason=_missing() or "")
def test_quakespasm_plays_the_water_ambient_beside_water(tmp_path):
    wet = _level(tmp_path, "wet")
    dry = _level(tmp_path, "dry", ambient_off=frozenset({"water"}))
    assert _water_level_at_start(wet) == 255 and _water_level_at_start(dry) == 0
    assert _channels_playing(wet, tmp_path / "wet") == [1, 1, 1]
    assert _channels_playing(dry, tmp_path / "dry") == [0, 0, 0]
