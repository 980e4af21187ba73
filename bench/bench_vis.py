"""Time the vis stage on the corpus levels: the whole `brushwork vis` command, fast and full.

    python bench/bench_vis.py [--levels d6_e1m1 d8_lq_e1m1] [--modes full fast] [--threads N]
                              [--out DIR]

Each level is compiled once by our bsp stage into the output folder (default: a folder in
the system's temp directory, kept between runs so later runs skip the compile). Every timed
run is a fresh `python -m brushwork vis LEVEL.bsp --no-resume` process on a fresh copy of the
compiled level, after one untimed run that fills numba's cache: the figures are those of the
command run a second time. Wall time is what a user waits; CPU time adds up the workers.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"
LEVELS = ["d3_house", "d4_office", "d5_start", "d6_e1m1", "d7_lq_e0m1", "d8_lq_e1m1"]
# targets from the issue (seconds, wall, this 2-core machine)
TARGETS = {("d6_e1m1", "full"): 20.0, ("d7_lq_e0m1", "full"): 3.0,
           ("d8_lq_e1m1", "full"): 45.0, ("d8_lq_e1m1", "fast"): 5.0}


def compile_level(name: str, out: Path) -> Path:
    bsp = out / f"{name}.bsp"
    if bsp.exists() and bsp.with_suffix(".prt").exists():
        return bsp
    print(f"compiling {name} ...", file=sys.stderr, flush=True)
    cmd = [sys.executable, "-m", "brushwork", "bsp", str(CORPUS / f"{name}.map"), str(bsp),
           "--wadpath", str(CORPUS / "wads"), "-q"]
    done = subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                          text=True)
    if done.returncode != 0:
        raise SystemExit(f"{name}: bsp stage failed: {done.stderr.strip()[-300:]}")
    if not bsp.with_suffix(".prt").exists():
        raise SystemExit(f"{name}: no portal file (does it leak?)")
    return bsp


def run_vis(compiled: Path, work: Path, mode: str, threads: int | None) -> dict:
    """One timed `brushwork vis` on a fresh copy of the compiled level."""
    shutil.copy(compiled, work)
    shutil.copy(compiled.with_suffix(".prt"), work.with_suffix(".prt"))
    cmd = [sys.executable, "-m", "brushwork", "vis", str(work), "--no-resume"]
    if mode == "fast":
        cmd.append("--fast")
    if threads:
        cmd += ["--threads", str(threads)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read()
    if status != 0:
        raise SystemExit(f"{work.name}: vis failed: {err.strip()[-300:]}")
    return {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime, **figures(work)}


def figures(path: Path) -> dict:
    """Leaves, portals, mean visible leaves and lump size, read back from the files."""
    from brushwork.formats.bspfile import read_bsp
    from brushwork.geometry.bsputil import decompress_row

    bsp = read_bsp(path)
    n = int(bsp.models[0]["visleafs"])
    seen = sum(int(decompress_row(bsp.visibility, int(bsp.leaves["visofs"][i + 1]), n).sum())
               for i in range(n))
    with open(path.with_suffix(".prt")) as fh:
        lines = [fh.readline().strip() for _ in range(4)]
    portals = int(lines[3] if lines[0] == "PRT2" else lines[2])
    return {"leaves": n, "portals": portals, "avg": seen / max(n, 1),
            "lump": len(bsp.visibility)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", nargs="*", default=LEVELS)
    ap.add_argument("--modes", nargs="*", default=["full", "fast"], choices=["full", "fast"])
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--out", type=Path,
                    default=Path(tempfile.gettempdir()) / "brushwork-bench-vis")
    args = ap.parse_args()
    if not CORPUS.is_dir():
        raise SystemExit("../shared/corpus not present")
    args.out.mkdir(parents=True, exist_ok=True)
    compiled = {name: compile_level(name, args.out) for name in args.levels}
    # fill numba's cache (compiling the kernels is not what we time)
    first = compiled[args.levels[0]]
    run_vis(first, args.out / "warm.bsp", "full", args.threads)

    print(f"cores: {os.cpu_count()}, load average at start: "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    head = (f"{'level':<12} {'mode':<5} {'leaves':>6} {'portals':>7} {'wall s':>7} "
            f"{'cpu s':>7} {'visible/leaf':>13} {'lump':>9}  target")
    print(head)
    print("-" * len(head))
    for name in args.levels:
        for mode in args.modes:
            r = run_vis(compiled[name], args.out / f"{name}.{mode}.bsp", mode, args.threads)
            target = TARGETS.get((name, mode))
            verdict = "" if target is None else (
                f"< {target:g} s {'ok' if r['wall'] < target else 'MISSED'}")
            share = 100.0 * r["avg"] / max(r["leaves"], 1)
            print(f"{name:<12} {mode:<5} {r['leaves']:>6} {r['portals']:>7} {r['wall']:>7.2f} "
                  f"{r['cpu']:>7.2f} {r['avg']:>6.1f} {share:>4.1f}% {r['lump']:>9,}  {verdict}",
                  flush=True)
    print(f"load average at end: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
