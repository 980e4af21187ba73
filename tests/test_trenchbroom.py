"""The TrenchBroom compile profile in docs/trenchbroom.md, run as TrenchBroom runs it: its
variables expanded, the map exported, each tool's parameters split as TrenchBroom splits
them, the files copied into a game folder, and the result played in the real engine."""

from __future__ import annotations

import glob
import json
import os
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "trenchbroom.md"
EXAMPLES = ROOT / "examples"
SHARED = ROOT.parent / "shared"
ENGINE_CHECK = SHARED / "tools" / "engine-check"
GAMEDATA = SHARED / "engine" / "openquartz" / "id1"


def profile() -> dict:
    """The one JSON block of the document: TrenchBroom's CompilationProfiles.cfg."""
    blocks = re.findall(r"```json\n(.*?)```", DOC.read_text(), re.DOTALL)
    assert len(blocks) == 1
    config = json.loads(blocks[0])
    assert config["version"] == 1
    return config["profiles"][0]


def expand(text: str, variables: dict) -> str:
    """TrenchBroom's `${NAME}` and `${NAME[-1]}`; a variable it does not define fails."""
    def one(m: re.Match) -> str:
        name, index = m.group(1), m.group(2)
        value = variables[name]
        return str(value[int(index)] if index is not None else value)

    out = re.sub(r"\$\{\s*([A-Z_]+)(?:\[(-?\d+)\])?\s*\}", one, text)
    assert "${" not in out, out
    return out


def test_profile_uses_trenchbroom_variables():
    p = profile()
    text = json.dumps(p)
    for name in ("WORK_DIR_PATH", "MAP_BASE_NAME", "CPU_COUNT", "GAME_DIR_PATH"):
        assert "${" + name in text
    assert [t["type"] for t in p["tasks"]] == ["export", "tool", "tool", "tool", "copy", "copy"]


def test_profile_compiles_and_the_engine_plays_it(tmp_path):
    if shutil.which("brushwork") is None:
        pytest.skip("the brushwork command is not on PATH (pip install .)")
    maps = tmp_path / "maps"
    game = tmp_path / "quake"
    maps.mkdir()
    (game / "id1").mkdir(parents=True)
    source = maps / "example.map"
    shutil.copy(EXAMPLES / "example.map", source)
    shutil.copy(EXAMPLES / "example.rad", maps / "example.rad")
    shutil.copy(EXAMPLES / "example.wad", game / "id1" / "example.wad")  # found by -wadpath
    p = profile()
    variables = {"MAP_DIR_PATH": str(maps), "MAP_BASE_NAME": "example",
                 "MAP_FULL_NAME": "example.map", "GAME_DIR_PATH": str(game),
                 "MODS": ["id1"], "CPU_COUNT": os.cpu_count() or 1}
    workdir = Path(expand(p["workdir"], variables))
    variables["WORK_DIR_PATH"] = str(workdir)
    log = []
    for task in p["tasks"]:
        if task["type"] == "export":
            target = workdir / expand(task["target"], variables)
            target.write_bytes(source.read_bytes())
        elif task["type"] == "tool":
            tool = shutil.which(expand(task["tool"], variables))
            args = shlex.split(expand(task["parameters"], variables))
            r = subprocess.run([tool, *args], cwd=workdir, capture_output=True, text=True,
                               timeout=600, check=False)
            log.append(r.stdout + r.stderr)
            assert r.returncode == 0, r.stdout + r.stderr
            # TrenchBroom's compile view: plain lines, each naming its stage
            stage = args[0]
            for line in (r.stdout + r.stderr).splitlines():
                assert line.startswith((f"{stage}:", "warning:")) or \
                    re.match(r"\S+:\d+(:\d+)?: warning: ", line), line
        elif task["type"] == "copy":
            target = workdir / expand(task["target"], variables)
            target.mkdir(parents=True, exist_ok=True)
            sources = glob.glob(str(workdir / expand(task["source"], variables)))
            assert sources, task
            for s in sources:
                shutil.copy(s, target)
    placed = game / "id1" / "maps"
    assert sorted(q.name for q in placed.iterdir()) == ["example.bsp", "example.lit"]
    assert (workdir / "example.log").is_file()
    assert "light: wrote" in (workdir / "example.log").read_text()

    if not (ENGINE_CHECK.exists() and GAMEDATA.is_dir()):
        pytest.skip("../shared/engine or ../shared/tools/engine-check not present")
    if not (shutil.which("quakespasm") or Path("/usr/games/quakespasm").exists()):
        pytest.skip("quakespasm is not installed (Debian package quakespasm)")
    if not shutil.which("Xvfb"):
        pytest.skip("Xvfb is not installed (Debian package xvfb)")
    shot = tmp_path / "shot.png"
    r = subprocess.run(["bash", str(ENGINE_CHECK), str(GAMEDATA), str(placed / "example.bsp"),
                        "--screenshot", str(shot)], capture_output=True, text=True,
                       timeout=300, check=False)
    last = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr
    assert r.returncode == 0 and "engine-check: PASS" in last, last
    import numpy as np
    from PIL import Image

    assert np.asarray(Image.open(shot).convert("L"), dtype=float).std() > 8
