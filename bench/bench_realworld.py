"""Compile every released level in ../shared/corpus/realworld/ and print a row per level.

Each level compiles in a fresh process (`python -m brushwork bsp`), into a temporary folder,
with `--wadpath ../shared/corpus/wads`. A row gives the wall time, the peak memory of that
process, its face and leaf counts beside the reference compiler's (EXPECTED.tsv), whether it
leaked (a .pts was written) against the reference's verdict, and whether the file passes
`brushwork check` plus the tree checks below. The total time comes last.

    python bench/bench_realworld.py                 # all 81 levels, one at a time
    python bench/bench_realworld.py -j 2 lq_e1      # levels whose name holds "lq_e1", 2 at once

The tree checks are the ones a level must pass beyond the file format: every leaf is reached
from one model's tree only, every node's box holds its children's, and every face lies
inside its model's box.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"
REALWORLD = CORPUS / "realworld"
WADS = CORPUS / "wads"
TOLERANCE = 1.0  # units a box or face may reach past the box that should hold it


@dataclass
class Row:
    level: str
    seconds: float
    peak_mb: float
    exit: int
    faces: int = 0
    leaves: int = 0
    leaked: bool = False
    check: str = "-"
    trees: str = "-"
    expected: dict | None = None
    error: str = ""


def expected() -> dict[str, dict]:
    with open(REALWORLD / "EXPECTED.tsv", newline="") as fh:
        return {r["level"]: r for r in csv.DictReader(fh, delimiter="\t")}


def tree_problems(bsp) -> list[str]:
    """Leaves reached from two models, boxes not inside their parent's, faces outside
    their model's box. Independent of brushwork.geometry.check on purpose."""
    out: list[str] = []
    ch = bsp.nodes["children"].astype(np.int64)
    nmins = bsp.nodes["mins"].astype(np.float64)
    nmaxs = bsp.nodes["maxs"].astype(np.float64)
    lmins = bsp.leaves["mins"].astype(np.float64)
    lmaxs = bsp.leaves["maxs"].astype(np.float64)
    owner = np.full(len(bsp.leaves), -1, np.int64)
    twice = unnested = 0
    for mi, m in enumerate(bsp.models):
        stack = [int(m["headnode"][0])]
        while stack:
            n = stack.pop()
            lo, hi = nmins[n] - TOLERANCE, nmaxs[n] + TOLERANCE
            for c in ch[n]:
                if c >= 0:
                    stack.append(int(c))
                    cmin, cmax = nmins[c], nmaxs[c]
                elif c == -1:
                    continue  # the shared solid leaf
                else:
                    leaf = -int(c) - 1
                    if owner[leaf] >= 0:
                        twice += 1
                    owner[leaf] = mi
                    cmin, cmax = lmins[leaf], lmaxs[leaf]
                if (cmin < lo).any() or (cmax > hi).any():
                    unnested += 1
    outside = 0
    for m in bsp.models:
        lo = m["mins"].astype(np.float64) - TOLERANCE
        hi = m["maxs"].astype(np.float64) + TOLERANCE
        for fi in range(int(m["firstface"]), int(m["firstface"] + m["numfaces"])):
            v = bsp.face_vertices(fi)
            if (v < lo).any() or (v > hi).any():
                outside += 1
    if twice:
        out.append(f"{twice} leaves reached twice")
    if unnested:
        out.append(f"{unnested} boxes outside their parent's")
    if outside:
        out.append(f"{outside} faces outside their model's box")
    return out


def _checked(bsp_path: Path) -> tuple[str, list[str]]:
    from brushwork.formats import bspfile
    try:
        from brushwork.geometry.check import check_file
    except ImportError:  # an older tree without the validator: the tree checks only
        check = "-"
    else:
        problems = check_file(bsp_path).problems
        check = "ok" if not problems else f"bad ({len(problems)})"
    return check, tree_problems(bspfile.read_bsp(bsp_path))


def compile_one(level: str, exp: dict, timeout: float) -> Row:
    src = REALWORLD / level
    with tempfile.TemporaryDirectory(prefix="bench_rw_") as tmp:
        out = Path(tmp) / (src.stem + ".bsp")
        cmd = [sys.executable, "-m", "brushwork", "bsp", "-q", "--wadpath", str(WADS),
               str(src), str(out)]
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT / "src") + os.pathsep + env.get("PYTHONPATH", "")
        errfile = Path(tmp) / "stderr.txt"
        t0 = time.perf_counter()
        with open(errfile, "wb") as err:
            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env)
        timer = threading.Timer(timeout, proc.kill)
        timer.start()
        # wait4 gives this one process's resource use, so its own peak memory
        _, status, usage = os.wait4(proc.pid, 0)
        timer.cancel()
        seconds = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        row = Row(level, seconds, usage.ru_maxrss / 1024.0, proc.returncode, expected=exp)
        if proc.returncode != 0 or not out.exists():
            lines = errfile.read_text(errors="replace").strip().splitlines()
            row.error = lines[-1] if lines else f"exit {proc.returncode}"
            if seconds >= timeout:
                row.error = "timed out"
            return row
        from brushwork.formats import bspfile
        bsp = bspfile.read_bsp(out)
        row.faces, row.leaves = len(bsp.faces), len(bsp.leaves)
        row.leaked = out.with_suffix(".pts").exists()
        row.check, trees = _checked(out)
        row.trees = "ok" if not trees else "bad: " + "; ".join(trees)
        return row


def ratio(ours: int, theirs: str) -> str:
    try:
        ref = int(theirs)
    except (TypeError, ValueError):
        return "   -"
    return f"{ours / ref:4.2f}" if ref else "   -"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("filter", nargs="*", help="only levels whose path holds one of these")
    ap.add_argument("-j", "--jobs", type=int, default=1, help="levels compiled at once")
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per level")
    args = ap.parse_args(argv)
    if not REALWORLD.is_dir():
        print(f"{REALWORLD} is not present", file=sys.stderr)
        return 2
    exp = expected()
    levels = [lv for lv in sorted(exp) if not args.filter or any(f in lv for f in args.filter)]
    head = (f"{'level':28} {'time s':>7} {'peak MB':>7} {'faces':>7} {'×ref':>5} {'leaves':>7} "
            f"{'×ref':>5} {'leak':>4} {'ref':>4} {'check':>7}  trees")
    print(head)
    print("-" * len(head))
    t0 = time.perf_counter()
    rows: list[Row] = []
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(compile_one, lv, exp[lv], args.timeout) for lv in levels]
        for fut in futures:
            r = fut.result()
            rows.append(r)
            e = r.expected or {}
            if r.error:
                print(f"{r.level:28} {r.seconds:7.1f} {r.peak_mb:7.0f}  failed: {r.error}",
                      flush=True)
                continue
            print(f"{r.level:28} {r.seconds:7.1f} {r.peak_mb:7.0f} {r.faces:7d} "
                  f"{ratio(r.faces, e.get('faces')):>5} {r.leaves:7d} "
                  f"{ratio(r.leaves, e.get('leafs')):>5} {'yes' if r.leaked else 'no':>4} "
                  f"{e.get('anchor_leaks', '-'):>4} {r.check:>7}  {r.trees}", flush=True)
    total = time.perf_counter() - t0
    cpu = sum(r.seconds for r in rows)
    ref = sum(float(r.expected.get("qbsp_s") or 0) for r in rows if r.expected)
    done = [r for r in rows if not r.error]
    wrong = [r.level for r in done
             if ("yes" if r.leaked else "no") != (r.expected or {}).get("anchor_leaks")]
    bad = [r.level for r in done if r.check.startswith("bad") or r.trees != "ok"]
    far = [r.level for r in done
           if any(abs(x / max(int((r.expected or {}).get(k) or 0), 1) - 1) > 0.4
                  for x, k in ((r.faces, "faces"), (r.leaves, "leafs")))]
    print("-" * len(head))
    print(f"levels {len(rows)}, failed {len(rows) - len(done)}, verdicts unlike the reference "
          f"{len(wrong)} {wrong}")
    print(f"files that fail a check {len(bad)} {bad}")
    print(f"face or leaf count more than 40% from the reference {len(far)} {far}")
    print(f"total time {total:.1f} s (sum of levels {cpu:.1f} s; the reference qbsp "
          f"{ref:.1f} s)")
    return 0 if not wrong and not bad and len(done) == len(rows) else 1


if __name__ == "__main__":
    sys.exit(main())
