"""Where one brushwork command's process spends its time, from exec to exit.

    python bench/bench_steps.py [--runs 3] -- light LEVEL.bsp -threads 2 -bounce 0 -q -nolog

Each run is a fresh process (`python -c` with this file's probe), as a user runs the command.
The probe wraps the steps a stage passes through (the interpreter's own start, importing
brushwork's command line, numba, the stage's module, the tiers' choice, reading the level,
each reporter step, writing) and sums numba's cache loads (kernel loads, inside the steps
that first call each kernel). Printed per step: median wall and CPU seconds (CPU of all
threads of the process: user + sys), and after the last step what the interpreter takes to
exit, as measured from outside. The run's outputs are written as the command writes them, so
give it a scratch copy of the level.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = r'''
import os, sys, time, json
def _cpu():
    return time.process_time()
def _since_exec():
    with open("/proc/self/stat") as fh:
        start = int(fh.read().rsplit(")", 1)[1].split()[19])
    with open("/proc/uptime") as fh:
        up = float(fh.read().split()[0])
    return up - start / os.sysconf("SC_CLK_TCK")
_t0 = time.perf_counter()
marks = [("interpreter start", _since_exec(), _cpu())]
_base = marks[0][1] - 0.0
def mark(label):
    marks.append((label, _base + time.perf_counter() - _t0, _cpu()))
nested = {}
def wrap(obj, name, label, inner=False):
    f = getattr(obj, name)
    def g(*a, **k):
        if inner:
            w, c = time.perf_counter(), _cpu()
            try:
                return f(*a, **k)
            finally:
                s = nested.setdefault(label, [0.0, 0.0, 0])
                s[0] += time.perf_counter() - w
                s[1] += _cpu() - c
                s[2] += 1
        mark("(before " + label + ")")
        try:
            return f(*a, **k)
        finally:
            mark(label)
    setattr(obj, name, g)
import importlib
_imp = importlib.import_module
def import_module(name, *a):
    if name.startswith("brushwork.") and name not in sys.modules:
        mark("(before import " + name + ")")
        m = _imp(name, *a)
        mark("import " + name)
        return m
    return _imp(name, *a)
importlib.import_module = import_module
import brushwork.cli as cli
mark("import brushwork.cli")
getattr(cli, "_one_blas_thread", lambda: None)()   # as cli.main does, before numpy
import brushwork.kernelload as kl
wrap(kl, "lean_cache_loads", "import numba (lean_cache_loads)")
import brushwork.tiers as tiers
mark("import numpy (+ brushwork.tiers)")
wrap(tiers, "choose", "tiers.choose")
def _late():
    import brushwork.kernelcache as kc
    wrap(kc, "ensure_compiled", "kernelcache.ensure_compiled (are all cached?)")
    mod = sys.modules.get("brushwork." + ("light" if "light" in sys.argv else "x") + ".compile")
    if mod is not None and hasattr(mod, "load_checked"):
        wrap(mod, "load_checked", "read + check the bsp")
    from numba.core import caching
    wrap(caching.Cache, "load_overload", "kernel loads (numba cache)", inner=True)
    import brushwork.progress as pr
    b, e = pr.Reporter.begin, pr.Reporter.end
    def begin(self, step, total=None):
        if getattr(self, "_top", True):
            mark("(before " + step + ")")
        return b(self, step, total)
    def end(self):
        step = self._step
        r = e(self)
        if step is not None:
            mark(step)
        return r
    pr.Reporter.begin, pr.Reporter.end = begin, end
_ck = cli._run_stage
def _run_stage(*a, **k):
    _late()
    return _ck(*a, **k)
cli._run_stage = _run_stage
import atexit
def _dump():
    mark("(end of main)")
    with open(os.environ["BENCH_STEPS_OUT"], "w") as fh:
        json.dump({"marks": marks, "nested": nested}, fh)
atexit.register(_dump)
raise SystemExit(cli.main())
'''


def one_run(argv: list[str], out: Path) -> tuple[list, dict, float, float]:
    env = dict(os.environ, BENCH_STEPS_OUT=str(out),
               PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    w = time.perf_counter()
    subprocess.run([sys.executable, "-c", PROBE, *argv], env=env, check=True,
                   stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - w
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    data = json.loads(out.read_text())
    return data["marks"], data["nested"], wall, cpu


def intervals(marks: list, wall: float, cpu: float) -> list[tuple[str, float, float]]:
    rows = [(marks[0][0], marks[0][1], marks[0][2])]
    for (_, w0, c0), (label, w1, c1) in zip(marks, marks[1:]):
        if label.startswith("(before "):
            label = "(between)"
        rows.append((label, w1 - w0, c1 - c0))
    rows.append(("exit (outside view)", wall - marks[-1][1], cpu - marks[-1][2]))
    # merge consecutive between-rows and drop empty ones
    out: list[tuple[str, float, float]] = []
    for r in rows:
        if r[0] == "(between)" and r[1] < 0.0005:
            continue
        out.append(r)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--min", action="store_true",
                    help="the least of the runs for each step (on a busy machine the least "
                    "is the nearest to what the step costs alone), not the median")
    ap.add_argument("command", nargs=argparse.REMAINDER)
    a = ap.parse_args()
    argv = a.command[1:] if a.command[:1] == ["--"] else a.command
    out = Path(f"/tmp/bench_steps_{os.getpid()}.json")
    runs = []
    for _ in range(a.runs):
        runs.append(one_run(argv, out))
    out.unlink(missing_ok=True)
    pick = min if a.min else statistics.median
    tables = [intervals(m, w, c) for m, _, w, c in runs]
    print(f"load {os.getloadavg()[0]:.2f}; {'least' if a.min else 'median'} of {a.runs} "
          f"runs: brushwork {' '.join(argv)}")
    print("| step | wall s | CPU s |\n|---|---:|---:|")
    labels = [r[0] for r in tables[0]]
    for i, label in enumerate(labels):
        ws = [t[i][1] for t in tables if i < len(t) and t[i][0] == label]
        cs = [t[i][2] for t in tables if i < len(t) and t[i][0] == label]
        print(f"| {label} | {pick(ws):.3f} | {pick(cs):.3f} |")
    for key in runs[0][1]:
        ws = [r[1][key][0] for r in runs if key in r[1]]
        cs = [r[1][key][1] for r in runs if key in r[1]]
        n = runs[0][1][key][2]
        print(f"| (inside the above) {key}, {n} calls | {pick(ws):.3f} | "
              f"{pick(cs):.3f} |")
    print(f"| **whole command** | {pick(r[2] for r in runs):.3f} | "
          f"{pick(r[3] for r in runs):.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
