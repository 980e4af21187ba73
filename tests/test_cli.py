"""The command lines a mapper types or a TrenchBroom profile written for ericw-tools runs,
on the example level: ericw's spellings on every stage, LEVEL.log, plain lines off a
terminal, the stage's usage on a bad option, --version."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from brushwork import __version__
from brushwork.formats.bspfile import read_bsp

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "brushwork", *args], capture_output=True,
                          text=True, timeout=300, check=False, cwd=cwd)


@pytest.fixture(scope="module")
def level(tmp_path_factory) -> Path:
    """The example level in maps/, its wad in a folder of its own."""
    root = tmp_path_factory.mktemp("ericw")
    (root / "maps").mkdir()
    (root / "wads").mkdir()
    shutil.copy(EXAMPLES / "example.map", root / "maps" / "example.map")
    shutil.copy(EXAMPLES / "example.rad", root / "maps" / "example.rad")
    shutil.copy(EXAMPLES / "example.wad", root / "wads" / "example.wad")
    return root


def summary(out: str, stage: str, name: str) -> str:
    """A figure of a stage's summary as printed off a terminal: `stage:   name   value`."""
    m = re.search(rf"^{stage}:\s+{re.escape(name)}\s+(.+)$", out, re.MULTILINE)
    assert m, f"no {name!r} in {stage}'s summary:\n{out}"
    return m.group(1).strip()


def test_ericw_profile_command_lines(level):
    root = level
    # qbsp -wadpath DIR in.map out.bsp, with the .map left out as qbsp allows
    r = run("bsp", "-wadpath", "wads", "maps/example", "out.bsp", cwd=root)
    assert r.returncode == 0, r.stderr
    assert (root / "out.bsp").is_file() and (root / "out.prt").is_file()
    assert "bsp: wrote out.bsp, out.prt" in r.stderr
    # never wrapped, every line named: a long warning stays on one line
    assert all(line.startswith(("bsp:", "warning: bsp:")) for line in
               (r.stdout + r.stderr).splitlines()), r.stdout + r.stderr
    assert re.search(r"^bsp: tree [\d.]+ s$", r.stderr, re.MULTILINE)
    log = (root / "out.log").read_text()
    assert log.startswith("bsp: brushwork") and "bsp: wrote out.bsp" in log

    r = run("vis", "-fast", "out.bsp", cwd=root)
    assert r.returncode == 0, r.stderr
    assert "visible leaves, full" not in r.stdout
    fast = summary(r.stdout, "vis", "visible leaves, fast")
    r = run("vis", "-level", "4", "-threads", "2", "out", cwd=root)
    assert r.returncode == 0, r.stderr
    full = summary(r.stdout, "vis", "visible leaves, full")
    assert float(full.split()[0]) <= float(fast.split()[0])
    assert len(read_bsp(root / "out.bsp").visibility) > 0

    r = run("light", "-extra", "-bounce", "2", "-threads", "2", "out.bsp", cwd=root)
    assert r.returncode == 0, r.stderr
    assert summary(r.stdout, "light", "bounces") == "2"
    extra = int(summary(r.stdout, "light", "samples (-extra)"))
    luxels = int(summary(r.stdout, "light", "luxels"))
    assert extra == 4 * luxels
    assert "light: wrote out.bsp, out.lit" in r.stderr

    # -bounce without its number is one bounce; ericw options brushwork lacks are named,
    # skipped with their values, and the run goes on; -extra4 takes 16 samples a luxel
    r = run("light", "-sunsamples", "32", "-gate", "0.01", "-extra4", "-lit", "-dist", "2",
            "-bounce", "out.bsp", cwd=root)
    assert r.returncode == 0, r.stderr
    assert summary(r.stdout, "light", "bounces") == "1"
    assert "warning: light: -sunsamples 32: an ericw-tools option that brushwork light does " \
        "not implement; ignored" in r.stderr
    assert "-gate 0.01" in r.stderr
    assert int(summary(r.stdout, "light", "samples (-extra)")) == 16 * luxels
    bsp = read_bsp(root / "out.bsp")
    assert len(bsp.lighting) > 0 and (root / "out.lit").stat().st_size > 8
    # the worldspawn override was for that run only
    assert "_dist" not in bsp.entity_list()[0]

    log = (root / "out.log").read_text()
    for stage in ("bsp", "vis", "light"):
        assert f"\n{stage}: brushwork {__version__}" in "\n" + log


def test_bad_option_shows_that_stages_usage(level):
    r = run("light", "-nosuchoption", "out.bsp", cwd=level)
    assert r.returncode == 2
    assert r.stderr.startswith("usage: brushwork light ")
    assert "unrecognized arguments: -nosuchoption" in r.stderr
    r = run("vis", "-level", "9", "out.bsp", cwd=level)
    assert r.returncode == 2 and r.stderr.startswith("usage: brushwork vis ")


def test_version(tmp_path):
    for flag in ("--version", "-version"):
        r = run(flag, cwd=tmp_path)
        assert r.returncode == 0 and r.stdout.strip() == f"brushwork {__version__}"


def test_bad_map_leaves_no_log(tmp_path):
    bad = tmp_path / "bad.map"
    bad.write_text('{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 ) foo\n}\n}\n')
    r = run("bsp", "bad", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.startswith("bad.map:4:")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.map"]


@pytest.mark.parametrize("command,name,text", [
    ("bsp", "bad.map", '{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 ) foo\n}\n}\n'),
    ("compile", "bad.map", '{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 ) foo\n}\n}\n'),
    ("vis", "bad.bsp", "BSP2 but cut short"),
    ("light", "bad.bsp", "BSP2 but cut short"),
])
def test_bad_input_is_one_line_with_no_kernels_compiled(tmp_path, command, name, text):
    """With an empty kernel cache a small level's stage would say its kernels run as
    Python; for a bad input that line is not said, and the error line comes alone."""
    (tmp_path / name).write_text(text)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "kernels")}
    r = subprocess.run([sys.executable, "-m", "brushwork", command, name], capture_output=True,
                       text=True, timeout=300, check=False, cwd=tmp_path, env=env)
    lines = r.stderr.splitlines()
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith(f"{name}") and ": error: " in lines[0]
    assert r.stdout == ""


def test_each_stage_summary_is_shown_as_that_stage_ends(level):
    """`compile` shows bsp's figures before vis starts, vis's before light starts."""
    import argparse

    from brushwork import pipeline
    from brushwork.progress import Reporter

    class Recorder(Reporter):
        def __init__(self) -> None:
            super().__init__()
            self.events: list[str] = []
            self.stage = ""

        def begin(self, step, total=None):
            super().begin(step, total)
            self.events.append(f"{self.stage} begins {step}")

        def summary(self, s):
            self.events.append(f"summary {s.title.split()[0].rstrip(':')}")

    parser = argparse.ArgumentParser()
    pipeline.add_arguments(parser)
    args = parser.parse_args([str(level / "maps" / "example.map"), str(level / "c.bsp"),
                              "-wadpath", str(level / "wads"), "-fast", "-bounce", "0",
                              "-threads", "1"])
    rec = Recorder()
    assert pipeline.run(args, rec) == 0
    ev = rec.events
    first_vis = next(i for i, e in enumerate(ev) if e.startswith("vis begins"))
    first_light = next(i for i, e in enumerate(ev) if e.startswith("light begins"))
    assert ev.index("summary bsp") < first_vis
    assert ev.index("summary vis") < first_light
    assert ev[-1] == "summary compile"


def test_lines_off_a_terminal_are_never_wrapped(capsys):
    """A long warning about a place in a map stays one line that starts with the place."""
    from brushwork.console import ConsoleReporter
    from brushwork.progress import Summary

    rep = ConsoleReporter(stage="bsp", terminal=False)
    long = "entity 3 brush 12: " + "a side with three points on one line, " * 6 + "dropped"
    rep.warning(f"house.map:120: {long}")
    rep.warning("worldspawn has no wad key")
    rep.begin("tree")
    rep.end()
    s = Summary("bsp: house.map")
    s.add("leaves", 12)
    rep.summary(s)
    err = capsys.readouterr()
    lines = err.err.splitlines()
    assert lines[0] == f"house.map:120: warning: bsp: {long}"
    assert lines[1] == "warning: bsp: worldspawn has no wad key"
    assert re.fullmatch(r"bsp: tree \d+\.\d\d s", lines[2])
    assert err.out.splitlines()[0] == "bsp: house.map"
    assert re.fullmatch(r"bsp:\s+leaves\s+12", err.out.splitlines()[1])
    assert rep.log_lines[:2] == lines[:2]


def test_an_option_a_stage_implements_is_never_taken_for_ericws():
    """When a stage comes to implement an ericw option, the stage's own declaration wins."""
    from brushwork.ericw import translate

    warned: list[str] = []
    assert translate("bsp", ["-leaktest", "-nofill", "x.map"], warned.append) == ["x.map"]
    assert len(warned) == 2
    warned.clear()
    assert translate("bsp", ["-leaktest", "x.map"], warned.append,
                     known={"-leaktest"}) == ["-leaktest", "x.map"]
    assert warned == []
    # values go with the option they belong to; an optional number only when it is one
    assert translate("light", ["-sunsamples", "x.bsp"], warned.append) == ["x.bsp"]
    assert translate("light", ["-debugface", "1", "2", "3", "x.bsp"], warned.append) == ["x.bsp"]
    assert translate("light", ["-bounce", "x.bsp"], warned.append) == ["-bounce", "1", "x.bsp"]
    assert translate("light", ["-bounce", "3", "x.bsp"], warned.append) == ["-bounce", "3",
                                                                           "x.bsp"]
