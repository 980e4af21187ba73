"""The first run's cost: each kernel's compile, and the README example compile cold and warm.

    python bench/bench_cold.py                # both parts
    python bench/bench_cold.py --kernels      # each kernel's compile only
    python bench/bench_cold.py --runs 2       # the example compile only, cold then warm, twice
    python bench/bench_cold.py --env NUMBA_OPT=2   # the same under other numba settings

Kernels: a fresh process with an empty numba cache compiles every kernel of the table
(`brushwork/data/kernel_signatures.tsv`) one after another, costliest first, as one
process of the up-front compile does; each line gives the kernel's CPU seconds, the part
that was its own and the helpers it compiled on the way (a helper is compiled once a
process, by the first kernel that calls it; numba's own library code is "impl").

Runs: the README's example compile in a new directory with only `example.map`, as a new
user runs it: with an empty kernel cache (cold), then once more with that cache (warm).
Each prints wall and CPU (user + sys, the compile processes included), peak memory, the
time spent waiting for kernels (the stages start as their own kernels are ready) and of
each stage without those waits.
The load average is printed beside each figure: with other work on the cores, wall times
stretch and even CPU seconds grow.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load() -> str:
    return f"load {os.getloadavg()[0]:.2f}"


def env_with(extra: list[str], cache: str) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache,
               PYTHONPATH=str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for kv in extra:
        key, _, value = kv.partition("=")
        env[key] = value
    return env


# ---------------------------------------------------------------------------------------
# each kernel's compile

def compile_each() -> None:
    """(In the fresh process) compile the table's kernels and print their CPU seconds."""
    from numba.core import event

    from brushwork import kernelcache

    t0 = time.process_time()
    kernelcache._warm_compiler()
    print(f"numba's first compile in a process: {time.process_time() - t0:.2f} s CPU")
    stack: list[list[float]] = []
    done: list[tuple[int, str, float]] = []   # (depth, name, own seconds)

    class Timer(event.Listener):
        def on_start(self, ev):
            stack.append([time.process_time(), 0.0])

        def on_end(self, ev):
            start, inner = stack.pop()
            took = time.process_time() - start
            if stack:
                stack[-1][1] += took
            done.append((len(stack), ev.data["dispatcher"].py_func.__name__, took - inner))

    event.register("numba:compile", Timer())
    ns = kernelcache._types_namespace()
    rows = sorted(kernelcache.load_table(), key=lambda e: -e.cost)
    total = 0.0
    lines = []
    for e in rows:
        done.clear()
        t = time.process_time()
        kernelcache._dispatcher(e.kernel).compile(kernelcache._signature(e.signature, ns))
        took = time.process_time() - t
        total += took
        own = sum(s for depth, _, s in done if depth == 0)
        impl = sum(s for depth, name, s in done if depth > 0 and name == "impl")
        helpers = " ".join(f"{name} {s:.2f}" for depth, name, s in done
                           if depth > 0 and name != "impl")
        lines.append((took, f"{took:6.2f} {own:6.2f} {impl:5.2f}  {','.join(sorted(e.stages)):9}"
                            f" {e.kernel.split(':')[1]:20} {helpers}"))
    print(f"{'CPU s':>6} {'own':>6} {'impl':>5}  {'stages':9} {'kernel':20} helpers compiled "
          "on the way (own CPU s)")
    for _, line in sorted(lines, key=lambda x: -x[0]):
        print(line)
    print(f"{total:6.2f} in all ({len(rows)} kernels, one process)")


def kernels(extra: list[str]) -> None:
    with tempfile.TemporaryDirectory(prefix="bench-cold-") as tmp:
        print(f"each kernel's cold compile, one process ({load()}, {' '.join(extra)})")
        sys.stdout.flush()
        subprocess.run([sys.executable, __file__, "_each"], env=env_with(extra, tmp),
                       check=True)
        print(f"({load()} after)")


# ---------------------------------------------------------------------------------------
# the example compile, cold and warm

STAGE_TIME = re.compile(r"^compile:\s+time (\w+)\s+([\d.]+) s", re.M)
KERNEL_STEP = re.compile(r"^(\w+): compiling kernels ([\d.]+) s", re.M)


def run_once(workdir: Path, env: dict) -> dict:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "brushwork", "compile", "example.map"],
                          cwd=workdir, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    out = proc.stdout + proc.stderr
    if proc.returncode != 0:
        raise SystemExit(f"the example compile failed:\n{out[-2000:]}")
    stages = {k: float(v) for k, v in STAGE_TIME.findall(out)}
    kern = 0.0
    for stage, took in KERNEL_STEP.findall(out):  # the waits for kernels, stage by stage
        kern += float(took)
        if stage in stages:
            stages[stage] -= float(took)
    return {"wall": wall, "cpu": (after.ru_utime - before.ru_utime)
            + (after.ru_stime - before.ru_stime), "rss": after.ru_maxrss,
            "kernels": kern, "stages": stages, "says": "compiling kernels (first run only)"
            in out}


def runs(n: int, extra: list[str]) -> None:
    print(f"README example compile ({' '.join(extra) or 'default numba settings'})")
    print(f"{'':5} {'wall s':>7} {'CPU s':>7} {'peak MB':>8} {'kernels':>8} {'bsp':>6} "
          f"{'vis':>6} {'light':>6}  load before")
    for _ in range(n):
        with tempfile.TemporaryDirectory(prefix="bench-cold-") as tmp:
            work = Path(tmp) / "level"
            work.mkdir()
            shutil.copy(ROOT / "examples" / "example.map", work)
            env = env_with(extra, str(Path(tmp) / "numba-cache"))
            for label in ("cold", "warm"):
                before = load()
                r = run_once(work, env)
                s = r["stages"]
                print(f"{label:5} {r['wall']:7.2f} {r['cpu']:7.2f} {r['rss'] / 1024:8.0f} "
                      f"{r['kernels']:8.2f} {s.get('bsp', 0):6.2f} {s.get('vis', 0):6.2f} "
                      f"{s.get('light', 0):6.2f}  {before}"
                      + ("" if r["says"] == (label == "cold") else "  (!) the compile "
                         "message was " + ("missing" if label == "cold" else "shown")))
                sys.stdout.flush()
    print("(peak MB: the largest single process; CPU: all processes of the run)")


def main() -> int:
    if sys.argv[1:] == ["_each"]:
        compile_each()
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kernels", action="store_true", help="only each kernel's compile")
    ap.add_argument("--runs", type=int, default=None, metavar="N",
                    help="only the example compile, cold then warm, N times")
    ap.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                    help="an environment setting for the compiles (e.g. NUMBA_OPT=2)")
    args = ap.parse_args()
    if args.runs is None or args.kernels:
        kernels(args.env)
    if not args.kernels:
        runs(args.runs or 1, args.env)
    return 0


if __name__ == "__main__":
    sys.exit(main())
