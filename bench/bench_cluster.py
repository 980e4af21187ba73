"""vis and light on a Dask cluster against the local pool, on one large level.

    python bench/bench_cluster.py [--level d8_lq_e1m1] [--workers 1 2] [--out DIR] [--fast]

The level is compiled once by the bsp stage (kept in the output folder between runs). Then,
for the local pool (`--threads 2`) and for a local cluster of each worker count: the time to
start the cluster and load the kernels on its workers (a vis and light of a small level,
not counted below), then full vis and light on fresh copies of the level, each timed, with
the number of tasks the cluster ran. Every cluster result is checked byte for byte against
the pool's. The last column is the cluster's time over the pool's.
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"
sys.path.insert(0, str(ROOT / "src"))


def compile_level(name: str, out: Path) -> Path:
    from brushwork.bsp.compile import compile_map

    bsp = out / f"{name}.bsp"
    if not (bsp.exists() and bsp.with_suffix(".prt").exists()):
        print(f"compiling {name} ...", file=sys.stderr, flush=True)
        compile_map(CORPUS / f"{name}.map", wadpath=[CORPUS / "wads"], output=bsp)
    return bsp


def fresh(src: Path, folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    dst = folder / src.name
    shutil.copy(src, dst)
    shutil.copy(src.with_suffix(".prt"), dst.with_suffix(".prt"))
    return dst


def digest(path: Path) -> str:
    h = hashlib.sha256(path.read_bytes())
    lit = path.with_suffix(".lit")
    if lit.exists():
        h.update(lit.read_bytes())
    return h.hexdigest()[:16]


def run(src: Path, work: Path, fast: bool, cluster) -> dict:
    from brushwork.light.compile import light_bsp
    from brushwork.vis.compile import vis_bsp

    path = fresh(src, work)
    t0 = time.perf_counter()
    v = vis_bsp(path, fast=fast, threads=2, resume=False, cluster=cluster)
    t1 = time.perf_counter()
    vis_digest = digest(path)
    lr = light_bsp(path, threads=2, cluster=cluster)
    t2 = time.perf_counter()
    rows = dict(v.summary.rows)
    lrows = dict(lr.summary.rows)
    return {"vis": t1 - t0, "light": t2 - t1, "vis_digest": vis_digest,
            "digest": digest(path), "vis_tasks": rows.get("cluster tasks", "-"),
            "light_tasks": lrows.get("cluster tasks", "-"),
            "workers": rows.get("cluster workers", "-")}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--level", default="d8_lq_e1m1")
    parser.add_argument("--warm-level", default="d3_house")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--fast", action="store_true", help="fast vis only")
    parser.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "bench-cluster")
    args = parser.parse_args()
    if not CORPUS.is_dir():
        print("../shared/corpus not present", file=sys.stderr)
        return 1
    from brushwork.cluster import Cluster

    args.out.mkdir(parents=True, exist_ok=True)
    level = compile_level(args.level, args.out)
    warm = compile_level(args.warm_level, args.out)
    run(warm, args.out / "warm", args.fast, None)   # fills numba's cache for everyone

    results = {}
    print(f"{args.level}: {'full' if not args.fast else 'fast'} vis and light", flush=True)
    results["pool"] = run(level, args.out / "pool", args.fast, None)
    results["pool"]["start"] = 0.0
    for n in args.workers:
        t0 = time.perf_counter()
        with Cluster(f"local:{n}") as cluster:
            run(warm, args.out / f"warm{n}", args.fast, cluster)
            start = time.perf_counter() - t0
            r = run(level, args.out / f"local{n}", args.fast, cluster)
        r["start"] = start
        results[f"local:{n}"] = r

    base = results["pool"]
    print(f"{'run':10} {'start+warm':>10} {'vis s':>8} {'light s':>8} {'total s':>8} "
          f"{'vs pool':>8} {'vis tasks':>9} {'light tasks':>11} {'workers':>7}  same bytes")
    for name, r in results.items():
        total = r["vis"] + r["light"]
        ratio = total / (base["vis"] + base["light"])
        same = "yes" if r["digest"] == base["digest"] and \
            r["vis_digest"] == base["vis_digest"] else "NO"
        print(f"{name:10} {r['start']:10.1f} {r['vis']:8.1f} {r['light']:8.1f} {total:8.1f} "
              f"{ratio:8.2f} {r['vis_tasks']:>9} {r['light_tasks']:>11} {r['workers']:>7}  "
              f"{same}")
    return 0


if __name__ == "__main__":
    from brushwork.errors import BrushworkError

    try:
        raise SystemExit(main())
    except BrushworkError as exc:
        raise SystemExit(f"bench_cluster: {exc}") from None
