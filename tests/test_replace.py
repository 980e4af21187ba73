"""light replaces LEVEL.lit and LEVEL.bsp together: a kill at any moment leaves both old files
or (once the next run or the viewer reads the level) both new ones, never a mix."""

from __future__ import annotations

import os
import shutil

import pytest

from brushwork.cli import main as cli_main
from brushwork.formats import bspfile
from brushwork.formats.mapbuild import hollow, level


class Killed(BaseException):
    """Stands for SIGKILL: nothing after it runs."""


@pytest.fixture(scope="module")
def levels(tmp_path_factory):
    """(unlit .bsp bytes, .lit and .bsp bytes after a light run, old .lit bytes)."""
    folder = tmp_path_factory.mktemp("pair")
    path = folder / "room.map"
    path.write_text(level(hollow(-128, -128, 0, 128, 128, 128, "wall"),
                          [{"classname": "info_player_start", "origin": "0 0 32"},
                           {"classname": "light", "origin": "0 0 96", "light": "300",
                            "_color": "255 128 64"}]))
    assert cli_main(["bsp", str(path)]) == 0
    bsp = folder / "room.bsp"
    unlit = bsp.read_bytes()
    assert cli_main(["light", str(bsp)]) == 0
    return unlit, bsp.with_suffix(".lit").read_bytes(), bsp.read_bytes()


def _stage(tmp_path, unlit: bytes):
    bsp = tmp_path / "room.bsp"
    bsp.write_bytes(unlit)
    old_lit = b"QLIT\x01\x00\x00\x00" + b"\x07" * 30  # an older run's file
    bsp.with_suffix(".lit").write_bytes(old_lit)
    return bsp, old_lit


@pytest.mark.parametrize("kill_at", [1, 2, 3])
def test_kill_between_the_files(tmp_path, monkeypatch, levels, kill_at):
    """Kill at the n-th rename light makes: 1 = the .lit written aside, 2 = the .bsp written
    aside (decided), 3 = the .lit in place but not yet the .bsp."""
    unlit, new_lit, new_bsp = levels
    bsp, old_lit = _stage(tmp_path, unlit)
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == kill_at:
            if kill_at != 1:
                real(src, dst)  # this rename happened; the kill comes right after it
            raise Killed
        real(src, dst)

    monkeypatch.setattr(bspfile.os, "replace", replace)
    with pytest.raises(Killed):
        cli_main(["light", str(bsp)])
    monkeypatch.setattr(bspfile.os, "replace", real)
    lit = bsp.with_suffix(".lit")
    # what any reader sees: read_bsp settles the pair first
    bspfile.read_bsp(bsp)
    pair = (lit.read_bytes(), bsp.read_bytes())
    if kill_at == 1:
        assert pair == (old_lit, unlit)
    else:
        assert pair == (new_lit, new_bsp)
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix != ".log") == [
        "room.bsp", "room.lit"]
    # and the next run lights it as a clean run does
    assert cli_main(["light", str(bsp)]) == 0
    assert (lit.read_bytes(), bsp.read_bytes()) == (new_lit, new_bsp)


def test_a_clean_run_leaves_no_side_files(tmp_path, levels):
    unlit, new_lit, new_bsp = levels
    bsp, _ = _stage(tmp_path, unlit)
    assert cli_main(["light", str(bsp)]) == 0
    assert (bsp.with_suffix(".lit").read_bytes(), bsp.read_bytes()) == (new_lit, new_bsp)
    assert sorted(p.name for p in tmp_path.iterdir() if p.suffix != ".log") == [
        "room.bsp", "room.lit"]
    shutil.rmtree(tmp_path)
