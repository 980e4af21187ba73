"""vis, light and the viewer refuse a corrupted file before any kernel sees it: one line that
names the file and what is wrong, exit status 2, the input untouched, nothing written."""

from __future__ import annotations

import os
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import HEADER, LUMP_NAMES

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> tuple[bytes, bytes, bytes]:
    """check_room.map compiled (bsp, vis, light): the .bsp, .prt and .lit bytes."""
    from brushwork.pipeline import CompileOptions, compile_level

    folder = tmp_path_factory.mktemp("room")
    src = folder / "room.map"
    src.write_bytes((DATA / "check_room.map").read_bytes())
    bsp = compile_level(src, CompileOptions(threads=1)).bsp_path
    return (bsp.read_bytes(), bsp.with_suffix(".prt").read_bytes(),
            bsp.with_suffix(".lit").read_bytes())


def lump_span(data: bytes, lump: str) -> tuple[int, int]:
    fields = HEADER.unpack_from(data, 0)
    i = LUMP_NAMES.index(lump)
    return fields[1 + 2 * i], fields[2 + 2 * i]


def scrambled(data: bytes, lump: str, seed: int = 1) -> bytes:
    """The file with the lump's bytes replaced by random ones (its size kept)."""
    ofs, length = lump_span(data, lump)
    noise = np.random.default_rng(seed).integers(0, 256, length, np.uint8).tobytes()
    return data[:ofs] + noise + data[ofs + length:]


def patched(data: bytes, lump: str, at: int, fmt: str, *values) -> bytes:
    ofs, _ = lump_span(data, lump)
    out = bytearray(data)
    struct.pack_into(fmt, out, ofs + at, *values)
    return bytes(out)


def lay_out(folder: Path, files: tuple[bytes, bytes, bytes]) -> Path:
    bsp = folder / "room.bsp"
    for data, suffix in zip(files, (".bsp", ".prt", ".lit")):
        bsp.with_suffix(suffix).write_bytes(data)
    return bsp


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


CORRUPTIONS = {
    # what fuzzing found: kernels crashed (surfedges, faces, nodes) or a luxel count taken on
    # trust (texinfo); and what was accepted and written back
    "surfedges": lambda d: scrambled(d, "surfedges"),
    "faces": lambda d: scrambled(d, "faces"),
    "nodes": lambda d: scrambled(d, "nodes"),
    "texinfo": lambda d: scrambled(d, "texinfo"),
    "vertex NaN": lambda d: patched(d, "vertices", 12, "<f", float("nan")),
    "zero normal": lambda d: patched(d, "planes", 0, "<fff", 0.0, 0.0, 0.0),
    "face index": lambda d: patched(d, "faces", 0, "<h", 30000),
    "miptex 65536": lambda d: patched(d, "textures", struct.unpack_from(
        "<i", d, lump_span(d, "textures")[0] + 4)[0] + 16, "<II", 65536, 65536),
    "entities": lambda d: patched(d, "entities", 3, "<8s", b"\x01\x02garb}"),
}


@pytest.mark.parametrize("stage", ["vis", "light", "view"])
@pytest.mark.parametrize("what", list(CORRUPTIONS))
def test_stage_refuses_a_corrupted_level(room, tmp_path, stage, what):
    bsp = lay_out(tmp_path, (CORRUPTIONS[what](room[0]), room[1], room[2]))
    before = snapshot(tmp_path)
    with pytest.raises(BrushworkError) as exc:
        if stage == "vis":
            from brushwork.vis.compile import vis_bsp

            vis_bsp(bsp, threads=1)
        elif stage == "light":
            from brushwork.light.compile import light_bsp

            light_bsp(bsp, threads=1)
        else:
            from brushwork.viewer.level import load_level

            load_level(bsp)
    line = str(exc.value)
    assert line.startswith(f"{bsp}: error: ") and "\n" not in line
    assert snapshot(tmp_path) == before


def test_vis_refuses_a_corrupted_portal_file(room, tmp_path):
    from brushwork.vis.compile import vis_bsp

    prt = room[1].decode().splitlines()
    first = next(i for i, ln in enumerate(prt) if ln.count("(") >= 3)
    prt[first] = re.sub(r"\(\s*[^\s()]+", "(nan", prt[first], count=1)
    bsp = lay_out(tmp_path, (room[0], ("\n".join(prt) + "\n").encode(), room[2]))
    before = snapshot(tmp_path)
    with pytest.raises(BrushworkError) as exc:
        vis_bsp(bsp, threads=1)
    line = str(exc.value)   # the reader's own words, at the line, or the check's
    assert line.startswith(f"{bsp.with_suffix('.prt')}:") and ": error: " in line
    assert snapshot(tmp_path) == before


def test_command_line_one_line_exit_2(room, tmp_path):
    bsp = lay_out(tmp_path, (scrambled(room[0], "surfedges"), room[1], room[2]))
    before = snapshot(tmp_path)
    for stage in ("light", "vis"):
        out = subprocess.run([sys.executable, "-m", "brushwork", stage, str(bsp), "-q",
                              "-nolog"], capture_output=True, text=True, timeout=300,
                             check=False)
        assert out.returncode == 2
        assert out.stderr.count("\n") == 1 and "Traceback" not in out.stderr
        assert out.stderr.startswith(f"{bsp}: error: surfedges: ")
    assert snapshot(tmp_path) == before


def test_vis_refuses_a_lit_file_of_another_compile(room, tmp_path):
    from brushwork.vis.compile import vis_bsp

    bsp = lay_out(tmp_path, (room[0], room[1], room[2][:-3]))
    before = snapshot(tmp_path)
    with pytest.raises(BrushworkError) as exc:
        vis_bsp(bsp, threads=1)
    assert str(exc.value).startswith(f"{bsp.with_suffix('.lit')}: error: lit: ")
    assert snapshot(tmp_path) == before


def test_bsp_removes_the_lit_file_of_the_last_compile(tmp_path):
    from brushwork.bsp.compile import compile_map

    src = tmp_path / "room.map"
    src.write_bytes((DATA / "check_room.map").read_bytes())
    (tmp_path / "room.lit").write_bytes(b"QLIT\1\0\0\0" + bytes(30))
    compile_map(src)
    assert not (tmp_path / "room.lit").exists()


@pytest.mark.parametrize("stage", ["bsp", "vis", "light"])
def test_a_bad_input_is_refused_before_the_kernels_are_compiled(stage, room, tmp_path):
    """With no kernel compiled yet, a stage told to compile them (or one that decides to)
    checks its inputs first: a broken file's one line comes at once, not after a compile
    of a minute, and no compile starts."""
    bsp, prt, _lit = room
    if stage == "bsp":
        target = tmp_path / "broken.map"
        target.write_text('{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 )\n')
        extra: list[str] = []
    else:
        target = tmp_path / "room.bsp"
        target.write_bytes(bsp)
        if stage == "vis":
            (tmp_path / "room.prt").write_text("PRT1\n3\n")
            extra = []
        else:
            (tmp_path / "bad.rad").write_text("x\n")
            extra = ["--lights", str(tmp_path / "bad.rad")]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "empty-cache"),
               PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    res = subprocess.run([sys.executable, "-m", "brushwork", stage, str(target), *extra,
                          "--kernels", "compiled"], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=120)
    assert res.returncode == 2, res.stderr
    assert "compiling kernels" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and ": error: " in lines[0], res.stderr
