"""Whole `light -bounce 1` commands of several source trees (and the C++ tool), alternated,
on one or more levels.

    python bench/bench_bounce_ab.py LEVEL.bsp [LEVEL.bsp ...] --tree TREE [--tree TREE ...]
        [--runs 3] [--ref-bin DIR] [--bounce 1]

Each TREE is a brushwork checkout (its `src` goes on PYTHONPATH); `--ref-bin DIR` adds the
reference's `DIR/light -threads 2 -bounce 1`. Every run lights a fresh copy of the level in a
fresh process (`light -threads 2 -bounce 1 -q -nolog` for brushwork), the commands taking
turns within each round so that a busy machine weighs on all alike. Printed per level and
command: the least and the median CPU seconds (user + sys of the process and its children)
and wall seconds, each median's ratio to the reference's, and the load before and after.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from bench_light_ab import one, report  # a timed run; the table of medians


def bench_level(level: Path, commands: dict, runs: int, work: Path) -> None:
    load0 = os.getloadavg()[0]
    got: dict[str, list[tuple[float, float]]] = {name: [] for name in commands}
    for r in range(runs):
        names = list(commands)
        if r % 2:
            names.reverse()     # neither side always runs right after the other
        for i, name in enumerate(names):
            cmd, env = commands[name]
            copy = work / f"run{i}.bsp"
            shutil.copyfile(level, copy)
            got[name].append(one([*cmd, str(copy)], env))
    print(f"{level.name}: {runs} runs each, load {load0:.2f} -> {os.getloadavg()[0]:.2f}")
    report(got, places=2)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("levels", type=Path, nargs="+")
    ap.add_argument("--tree", type=Path, action="append", default=[])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--ref-bin", type=Path)
    ap.add_argument("--bounce", type=int, default=1)
    a = ap.parse_args()
    b = str(a.bounce)
    commands: dict[str, tuple[list[str], dict[str, str]]] = {}
    if a.ref_bin:
        commands["reference"] = ([str(a.ref_bin / "light"), "-threads", "2", "-bounce", b],
                                 dict(os.environ))
    for tree in a.tree:
        env = dict(os.environ, PYTHONPATH=str(tree.resolve() / "src"))
        commands[str(tree)] = ([sys.executable, "-m", "brushwork", "light", "-threads", "2",
                                "-bounce", b, "-q", "-nolog"], env)
    work = Path(tempfile.mkdtemp(prefix="bounce_ab_"))
    try:
        for level in a.levels:
            bench_level(level, commands, a.runs, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
