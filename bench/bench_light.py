"""Time the whole `brushwork light` command on real levels, with and without bounce.

    python bench/bench_light.py [--levels d3_house d6_e1m1 d7_lq_e0m1] [--no-vis]
                                [--workdir DIR] [--threads N]

Each level is compiled once (`brushwork bsp`, then `brushwork vis` unless --no-vis) into the
work directory, which is kept between runs so later runs skip that. For each bounce setting
the light command runs twice on a fresh copy of the unlit level; the second run is the one
reported, so numba's compiled kernels come from its cache as they would for a user.
Targets on a 2-core machine: d6_e1m1 direct under 5 s, with one bounce under 20 s.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"


def brushwork(*args: str) -> float:
    """Run a brushwork command quietly; return its wall time (raises on failure)."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "brushwork", *args], capture_output=True,
                          text=True, check=False)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"brushwork {' '.join(args)} failed:\n{proc.stderr[-2000:]}")
    return dt


def prepare(level: str, work: Path, vis: bool) -> Path:
    """The unlit compiled level (compiled on first use, then reused)."""
    src = CORPUS / f"{level}.map"
    unlit = work / f"{level}{'' if vis else '.novis'}.unlit.bsp"
    if unlit.is_file() and unlit.stat().st_mtime >= src.stat().st_mtime:
        return unlit
    map_path = work / f"{level}.map"
    shutil.copy(src, map_path)
    print(f"compiling {level} ...", flush=True)
    brushwork("bsp", str(map_path), "--wadpath", str(CORPUS / "wads"))
    bsp = map_path.with_suffix(".bsp")
    if vis:
        print(f"vis {level} ...", flush=True)
        brushwork("vis", str(bsp))
    shutil.copy(bsp, unlit)
    return unlit


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", nargs="+", default=["d3_house", "d6_e1m1", "d7_lq_e0m1"])
    ap.add_argument("--no-vis", action="store_true", help="light levels without a PVS")
    ap.add_argument("--workdir", type=Path,
                    default=Path(tempfile.gettempdir()) / "brushwork-bench-light")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if not CORPUS.is_dir():
        print("../shared/corpus not present")
        return 1
    args.workdir.mkdir(parents=True, exist_ok=True)
    sys.path.insert(0, str(ROOT / "src"))
    from brushwork.formats.bspfile import read_bsp

    rows = []
    for level in args.levels:
        unlit = prepare(level, args.workdir, not args.no_vis)
        info = read_bsp(unlit)
        times = {}
        for bounce in (0, 1):
            run = args.workdir / f"{level}.run.bsp"
            extra = ["--threads", str(args.threads)] if args.threads else []
            for _attempt in range(2):
                shutil.copy(unlit, run)
                dt = brushwork("light", str(run), "--bounce", str(bounce), "--quiet", *extra)
            times[bounce] = dt
            lit = read_bsp(run)
            luxels = len(lit.lighting)
        rows.append((level, len(info.faces), luxels, bool(info.visibility), times[0], times[1]))
        print(f"{level}: direct {times[0]:.2f} s, bounce 1 {times[1]:.2f} s", flush=True)

    print()
    print(f"{'level':<14}{'faces':>8}{'lightmap bytes':>16}{'vis':>5}"
          f"{'direct (s)':>12}{'bounce 1 (s)':>14}")
    for level, faces, luxels, has_vis, t0, t1 in rows:
        print(f"{level:<14}{faces:>8}{luxels:>16,}{'yes' if has_vis else 'no':>5}"
              f"{t0:>12.2f}{t1:>14.2f}")
    print("\nwhole `brushwork light` command, second run (kernels cached); "
          "targets: d6_e1m1 direct < 5 s, bounce 1 < 20 s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
