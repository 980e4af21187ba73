"""The first run's cost: each kernel's compile, the README example compile cold and warm in
both tiers, and the tiers' cost model against measurement.

    python bench/bench_cold.py                # kernels and runs
    python bench/bench_cold.py --kernels      # each kernel's compile only
    python bench/bench_cold.py --runs 2       # the example compile only, twice over
    python bench/bench_cold.py --env NUMBA_OPT=2   # the same under other numba settings
    python bench/bench_cold.py --tiers LEVEL.map...  # model and measurement, stage by stage

Kernels: a fresh process with an empty numba cache compiles every kernel of the table
(`brushwork/data/kernel_signatures.tsv`) one after another, costliest first, as one
process of the up-front compile does; each line gives the kernel's CPU seconds, the part
that was its own and the helpers it compiled on the way (a helper is compiled once a
process, by the first kernel that calls it; numba's own library code is "impl").

Runs: the README's example compile in a new directory with only `example.map`, as a new
user runs it, with an empty kernel cache: as it comes (the cost model runs a level this
small as Python: "cold"), then with the compiled tier forced ("cold jit": the kernels
compile up front), then once more with the cache that filled ("warm"). Each prints wall
and CPU (user + sys, the compile processes included), peak memory, the time spent waiting
for kernels (the stages start as their own kernels are ready) and each stage's time
without those waits.

Tiers: each level compiled with its kernels forced to Python, then compiled; per stage its
size, the model's estimate as Python, the Python stage's measured time, the model's
compile estimate with an empty cache, the compiled stage's time (warm), and the tier the
model picks with an empty cache. The Python rates in `brushwork/tiers.py` come from here.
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
            "kernels": kern, "stages": stages, "out": out}


# what each run should say: the Python tier's line, the up-front compile's, or neither
SAYS = {"cold": "run as Python", "cold jit": "compiling kernels (first run only)", "warm": None}


def runs(n: int, extra: list[str]) -> None:
    print(f"README example compile ({' '.join(extra) or 'default numba settings'})")
    print(f"{'':8} {'wall s':>7} {'CPU s':>7} {'peak MB':>8} {'kernels':>8} {'bsp':>6} "
          f"{'vis':>6} {'light':>6}  load before")
    for _ in range(n):
        with tempfile.TemporaryDirectory(prefix="bench-cold-") as tmp:
            work = Path(tmp) / "level"
            work.mkdir()
            shutil.copy(ROOT / "examples" / "example.map", work)
            env = env_with(extra, str(Path(tmp) / "numba-cache"))
            env.pop("BRUSHWORK_KERNELS", None)
            for label in SAYS:
                before = load()
                r = run_once(work, dict(env, BRUSHWORK_KERNELS="compiled")
                             if label == "cold jit" else env)
                s = r["stages"]
                wrong = [m for m in SAYS.values() if m and (m in r["out"]) != (m == SAYS[label])]
                print(f"{label:8} {r['wall']:7.2f} {r['cpu']:7.2f} {r['rss'] / 1024:8.0f} "
                      f"{r['kernels']:8.2f} {s.get('bsp', 0):6.2f} {s.get('vis', 0):6.2f} "
                      f"{s.get('light', 0):6.2f}  {before}"
                      + "".join(f"  (!) {m!r} " + ("shown" if m in r["out"] else "missing")
                                for m in wrong))
                sys.stdout.flush()
    print("(peak MB: the largest single process; CPU: all processes of the run)")


# ---------------------------------------------------------------------------------------
# the cost model against measurement

def tiers_table(levels: list[Path]) -> None:
    from brushwork import kernelcache, tiers
    from brushwork.formats.bspfile import read_bsp

    wads = ROOT.parent / "shared" / "corpus" / "wads"
    table = kernelcache.load_table()
    print(f"{'level':16} {'stage':5} {'size':>7} {'unit':11} {'model py':>8} {'py s':>7} "
          f"{'model jit':>9} {'jit s':>6}  cold tier (load)")
    for level in levels:
        with tempfile.TemporaryDirectory(prefix="bench-tiers-") as tmp:
            measured = {}
            for tier in ("python", "compiled"):
                work = Path(tmp) / tier
                work.mkdir()
                for f in level.parent.glob(level.stem + ".*"):
                    if f.suffix in (".map", ".wad", ".rad"):
                        shutil.copy(f, work)
                env = dict(env_with([], os.environ.get("NUMBA_CACHE_DIR", "")),
                           BRUSHWORK_KERNELS=tier)
                if not env["NUMBA_CACHE_DIR"]:
                    env.pop("NUMBA_CACHE_DIR")
                args = ["-wadpath", str(wads)] if wads.is_dir() else []
                before = load()
                proc = subprocess.run([sys.executable, "-m", "brushwork", "compile",
                                       level.name, *args], cwd=work, env=env,
                                      capture_output=True, text=True, check=False)
                if proc.returncode != 0:
                    raise SystemExit(proc.stdout[-2000:] + proc.stderr[-2000:])
                measured[tier] = ({k: float(v) for k, v in STAGE_TIME.findall(proc.stdout
                                                                              + proc.stderr)},
                                  before)
            work = Path(tmp) / "compiled"
            bsp = read_bsp(work / f"{level.stem}.bsp")
            sizes = {"bsp": tiers.map_size(work / level.name),
                     "vis": tiers.prt_size(work / f"{level.stem}.prt"),
                     "light": tiers.luxel_count(bsp)}
            passes = {"light": tiers.light_passes(bsp, bsp_path=work / f"{level.stem}.bsp")}
            for stage, size in sizes.items():
                rows = [e for e in table if stage in e.stages]
                c = tiers.decide(stage, size, sum(e.cost for e in rows), len(rows),
                                 passes=passes.get(stage, 1.0))
                py, jit = (measured[t][0].get(stage, float("nan"))
                           for t in ("python", "compiled"))
                print(f"{level.stem[:16]:16} {stage:5} {size:7d} {tiers.UNIT[stage]:11} "
                      f"{c.python_s:8.2f} {py:7.2f} {c.compile_s:9.2f} {jit:6.2f}  "
                      f"{c.tier} ({c.reason}) ({measured['python'][1]})")
                sys.stdout.flush()
    print("(py s, jit s: the stage's wall time with its kernels as Python / compiled; the "
          "model's figures are seconds on this machine with an empty cache)")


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
    ap.add_argument("--tiers", nargs="+", type=Path, default=None, metavar="LEVEL.map",
                    help="only the cost model against measurement, on these levels")
    args = ap.parse_args()
    if args.tiers:
        sys.path.insert(0, str(ROOT / "src"))
        tiers_table([p.resolve() for p in args.tiers])
        return 0
    if args.runs is None or args.kernels:
        kernels(args.env)
    if not args.kernels:
        runs(args.runs or 1, args.env)
    return 0


if __name__ == "__main__":
    sys.exit(main())
