"""Compile released levels and play each in a real engine: does Quakespasm take them?

    python bench/bench_engine.py [--levels id1/e1m2 lq_e0m2 ...] [--full-vis]
                                 [--no-screenshot] [--out DIR] [--timeout S]

Every level of ../shared/corpus/realworld/ (or the ones named: a path under realworld/
without .map, or just the file name) is compiled by `brushwork compile` with bsp, vis
(`-fast` unless --full-vis) and light, with the corpus wads on the wad path; textures no
wad has get stand-ins. Then ../shared/tools/engine-check loads it on Quakespasm's dedicated
server (60 frames) and, unless --no-screenshot, renders it from the player start and checks
that the picture is not blank. One row per level as it finishes, then the count that pass.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
REALWORLD = SHARED / "corpus" / "realworld"
WADS = SHARED / "corpus" / "wads"
CHECK = SHARED / "tools" / "engine-check"
GAME = SHARED / "engine" / "openquartz" / "id1"


def find_levels(names: list[str] | None) -> list[Path]:
    every = sorted(REALWORLD.rglob("*.map"))
    if not names:
        return every
    out = []
    for name in names:
        stem = name.removesuffix(".map")
        hits = [p for p in every if p.relative_to(REALWORLD).with_suffix("").as_posix() == stem
                or p.stem == stem]
        if not hits:
            raise SystemExit(f"no level {name} in {REALWORLD}")
        out.extend(h for h in hits if h not in out)
    return out


def compile_level(src: Path, out: Path, full_vis: bool, timeout: float) -> tuple[bool, float, str]:
    cmd = [sys.executable, "-m", "brushwork", "compile", str(src), str(out), "-q",
           "--wadpath", str(WADS), "--wadpath", str(src.parent)]
    if not full_vis:
        cmd.append("-fast")
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    t0 = time.perf_counter()
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return False, time.perf_counter() - t0, f"compile took over {timeout:.0f} s"
    seconds = time.perf_counter() - t0
    if done.returncode != 0 or not out.exists():
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return False, seconds, f"compile failed ({done.returncode}): {last[:120]}"
    return True, seconds, ""


def engine_check(bsp: Path, screenshot: bool) -> tuple[bool, float, str]:
    cmd = [str(CHECK), str(GAME), str(bsp)]
    if screenshot:
        cmd += ["--screenshot", str(bsp.with_suffix(".png"))]
    t0 = time.perf_counter()
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    except subprocess.TimeoutExpired:
        return False, time.perf_counter() - t0, "engine check took over 180 s"
    lines = (done.stdout + done.stderr).strip().splitlines()
    last = next((ln for ln in reversed(lines) if ln.startswith("engine-check:")), "no verdict")
    return done.returncode == 0, time.perf_counter() - t0, last.removeprefix("engine-check: ")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--levels", nargs="+", default=None)
    parser.add_argument("--full-vis", action="store_true", help="full vis instead of -fast")
    parser.add_argument("--no-screenshot", action="store_true")
    parser.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "bench-engine")
    parser.add_argument("--timeout", type=float, default=1800.0, help="per compile, seconds")
    args = parser.parse_args()
    if not REALWORLD.is_dir() or not CHECK.exists():
        print("../shared/corpus/realworld or ../shared/tools/engine-check not present",
              file=sys.stderr)
        return 1
    levels = find_levels(args.levels)
    args.out.mkdir(parents=True, exist_ok=True)
    print(f"{len(levels)} levels: compile (bsp, {'full' if args.full_vis else 'fast'} vis, "
          f"light), then the engine check{'' if args.no_screenshot else ' with a screenshot'}")
    print(f"{'level':28} {'compile s':>9} {'engine s':>8}  result")
    passed = 0
    for src in levels:
        name = src.relative_to(REALWORLD).with_suffix("").as_posix()
        bsp = args.out / (name.replace("/", "_") + ".bsp")
        ok, csec, why = compile_level(src, bsp, args.full_vis, args.timeout)
        esec = 0.0
        if ok:
            ok, esec, why = engine_check(bsp, not args.no_screenshot)
        passed += ok
        print(f"{name:28} {csec:9.1f} {esec:8.1f}  {'PASS' if ok else 'FAIL'}"
              f"{'' if ok else ': ' + why}", flush=True)
    print(f"{passed} of {len(levels)} pass")
    return 0 if passed == len(levels) else 1


if __name__ == "__main__":
    raise SystemExit(main())
