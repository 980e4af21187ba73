"""Whole `light` commands of several source trees (and the C++ tool) on one bsp, alternated.

    python bench/bench_light_ab.py LEVEL.bsp TREE [TREE ...] [--runs 5] [--ref-bin DIR]

Each TREE is a brushwork checkout (its `src` goes on PYTHONPATH); `--ref-bin DIR` adds the
reference's `DIR/light -threads 2`. Every run lights a fresh copy of LEVEL.bsp in a fresh
process (`light -threads 2 -bounce 0`: direct light, as the reference's default), the
commands taking turns so that a busy machine weighs on all alike. Printed per command: the
least and the median CPU seconds (user + sys of the process and its children) and wall
seconds, each median's ratio to the reference's, and the medians' CPU/wall (whether the
command had both cores: the reference's shows how busy the machine was).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime), wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("level", type=Path)
    ap.add_argument("trees", type=Path, nargs="*")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--ref-bin", type=Path)
    a = ap.parse_args()
    commands: dict[str, tuple[list[str], dict[str, str]]] = {}
    work = Path(tempfile.mkdtemp(prefix="light_ab_"))
    if a.ref_bin:
        # -bounce 0 on both sides: a worldspawn `_bounce` (most LibreQuake levels) would
        # otherwise make the reference bounce
        commands["reference"] = ([str(a.ref_bin / "light"), "-threads", "2", "-bounce", "0"],
                                 dict(os.environ))
    for tree in a.trees:
        env = dict(os.environ, PYTHONPATH=str(tree.resolve() / "src"))
        commands[str(tree)] = ([sys.executable, "-m", "brushwork", "light", "-threads", "2",
                                "-bounce", "0", "-q", "-nolog"], env)
    got: dict[str, list[tuple[float, float]]] = {name: [] for name in commands}
    load0 = os.getloadavg()[0]
    try:
        for _ in range(a.runs):
            for i, (name, (cmd, env)) in enumerate(commands.items()):
                level = work / f"run{i}.bsp"
                shutil.copyfile(a.level, level)
                got[name].append(one([*cmd, str(level)], env))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"{a.level.name}: {a.runs} runs each, load {load0:.2f} -> {os.getloadavg()[0]:.2f}")
    report(got)
    return 0


def report(got: dict[str, list[tuple[float, float]]], places: int = 3) -> None:
    """A line per command: least and median CPU and wall seconds of its runs, and each
    median's ratio to the reference's when the reference ran."""
    ref = statistics.median(c for c, _ in got["reference"]) if "reference" in got else None
    ref_wall = statistics.median(w for _, w in got["reference"]) if ref else None
    for name, runs in got.items():
        cpu = [c for c, _ in runs]
        wall = [w for _, w in runs]
        line = (f"{name:32s} CPU least {min(cpu):.{places}f} "
                f"median {statistics.median(cpu):.{places}f}   "
                f"wall least {min(wall):.{places}f} median {statistics.median(wall):.{places}f}")
        if ref:
            line += (f"   x{statistics.median(cpu) / ref:.2f} CPU, "
                     f"x{statistics.median(wall) / ref_wall:.2f} wall")
        # how much of two cores the command had: the reference's tells how busy the machine
        # was (some 1.7 when quiet; near 1 when others take the second core)
        line += f"   CPU/wall {statistics.median(cpu) / max(statistics.median(wall), 1e-9):.2f}"
        print(line, flush=True)


if __name__ == "__main__":
    raise SystemExit(main())
