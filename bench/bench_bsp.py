"""Time the bsp stage on the corpus levels: the whole `brushwork bsp` command, each step,
and the peak memory.

    python bench/bench_bsp.py [--levels d6_e1m1 d8_lq_e1m1] [--runs 1]

Each level is compiled in a fresh process (as a user runs the command); the first run of
a session also warms numba's cache, so run it twice when you compare figures.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"
LEVELS = ["d1_q1_sunlight", "d2_testshadows", "d3_house", "d4_office", "d5_start",
          "d6_e1m1", "d7_lq_e0m1", "d8_lq_e1m1"]

CHILD = """
import json, sys
from brushwork.progress import Reporter
from brushwork.bsp.compile import compile_map
r = Reporter()
res = compile_map(sys.argv[1], wadpath=[sys.argv[2]], output=sys.argv[3], reporter=r)
print(json.dumps({"steps": r.step_times, "counts": res.counts, "leaked": res.leaked,
                  "version": res.bsp.version_name}))
"""


def run_one(name: str, out: Path) -> dict:
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(CORPUS / f"{name}.map"),
                             str(CORPUS / "wads"), str(out / f"{name}.bsp")],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    text = proc.stdout.read()
    if status != 0:
        raise SystemExit(f"{name}: compile failed (status {status})")
    data = json.loads(text.strip().splitlines()[-1])
    data["wall"] = wall
    data["peak_mb"] = usage.ru_maxrss / 1024
    return data


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", nargs="*", default=LEVELS)
    ap.add_argument("--runs", type=int, default=1, help="runs per level; the best is shown")
    args = ap.parse_args()
    if not CORPUS.is_dir():
        raise SystemExit("../shared/corpus not present")
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        for name in args.levels:
            runs = [run_one(name, Path(tmp)) for _ in range(args.runs)]
            rows.append((name, min(runs, key=lambda r: r["wall"])))
    steps = ["brushes", "tree", "portals", "tree 2", "portals 2", "outside", "faces", "hulls",
             "merge", "tjunc", "write"]
    head = f"{'level':<16}{'total s':>8}{'peak MB':>9}" + "".join(f"{s:>10}" for s in steps)
    print(head)
    print("-" * len(head))
    for name, r in rows:
        cells = "".join(f"{r['steps'].get(s, 0.0):>10.2f}" for s in steps)
        print(f"{name:<16}{r['wall']:>8.2f}{r['peak_mb']:>9.0f}{cells}")
    print()
    print(f"{'level':<16}{'faces':>8}{'leaves':>8}{'portals':>8}{'clip':>8}  version  leak")
    for name, r in rows:
        c = r["counts"]
        print(f"{name:<16}{c['faces']:>8}{c['leaves']:>8}{c['portals']:>8}"
              f"{c['clip nodes']:>8}  {r['version']:<7}  {'yes' if r['leaked'] else 'no'}")


if __name__ == "__main__":
    main()
