"""A leaking level, as a mapper meets it: the leak said first and plainly (entity, position,
point file), no portal file, no vis in `brushwork compile`, and `--leaktest` a failure."""

from __future__ import annotations

import subprocess
import sys

from brushwork.bsp.compile import compile_map
from brushwork.formats.mapbuild import hollow, level


def leaky(tmp_path):
    """One room with its +x wall left out; the player start at (64 128 32)."""
    world = hollow(0, 0, 0, 256, 256, 128, "wall", skip=("+x",))
    path = tmp_path / "leaky.map"
    path.write_text(level(world, [{"classname": "light", "origin": "128 128 64"},
                                  {"classname": "info_player_start", "origin": "64 128 32"}]))
    return path


def start_line(path) -> int:
    lines = path.read_text().splitlines()
    return next(i for i, ln in enumerate(lines, 1) if "info_player_start" in ln) - 1


def brushwork(*args):
    return subprocess.run([sys.executable, "-m", "brushwork", *map(str, args)],
                          capture_output=True, text=True, timeout=300, check=False)


def test_leak_writes_the_point_file_and_no_portal_file(tmp_path):
    src = leaky(tmp_path)
    stale = tmp_path / "leaky.prt"
    stale.write_text("PRT1\n3\n0\n")  # from a compile before the hole was made
    r = compile_map(src)
    assert r.leaked and r.pts_path.is_file() and r.bsp_path.is_file()
    assert r.prt_path is None and not stale.exists()
    name, value = r.summary.rows[0]
    assert name == "leak"
    assert "info_player_start" in value and "(64 128 32)" in value and "leaky.pts" in value


def test_command_line_names_the_entity_its_line_and_position(tmp_path):
    src = leaky(tmp_path)
    out = brushwork("bsp", src, "-q")
    assert out.returncode == 0, out.stderr
    line = next(ln for ln in out.stderr.splitlines() if "leaks" in ln)
    assert line.startswith(f"{src}:{start_line(src)}: warning: ")
    assert "info_player_start" in line and "(64 128 32)" in line and "leaky.pts" in line
    assert "no leaky.prt" in line


def test_leaktest_makes_a_leak_a_failure(tmp_path):
    src = leaky(tmp_path)
    out = brushwork("bsp", "-leaktest", src, "-q")
    assert out.returncode == 1
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith(f"{src}:{start_line(src)}: error: the level leaks: info_player_start")
    assert (tmp_path / "leaky.pts").is_file()
    assert not (tmp_path / "leaky.bsp").exists() and not (tmp_path / "leaky.prt").exists()
    out = brushwork("compile", "--leaktest", "-nolight", src, "-q")
    assert out.returncode == 1 and not (tmp_path / "leaky.bsp").exists()


def test_compile_skips_vis_on_a_leak_and_says_so(tmp_path):
    src = leaky(tmp_path)
    out = brushwork("compile", src, "-nolight", "-q")
    assert out.returncode == 0, out.stderr
    assert "vis skipped: the level leaks" in out.stderr
    assert (tmp_path / "leaky.bsp").is_file() and not (tmp_path / "leaky.prt").exists()
    vis = brushwork("vis", tmp_path / "leaky.bsp", "-q")
    assert vis.returncode == 2 and "a leaked level has none" in vis.stderr
