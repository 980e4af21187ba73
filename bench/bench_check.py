"""Time the validator that vis, light and the viewer run on every file before they use it.

    python bench/bench_check.py [LEVEL.bsp ...] [--repeat N]

With no files: the reference BSPs in ../shared/corpus/reference_bsp/ (and ericw/), and the
corpus levels that bench_vis.py compiled into its folder, when they are there
(`python bench/bench_vis.py` compiles them). Each file is checked once untimed (numba's cache
and the page cache), then N times; the table shows the least wall and CPU time of a check
(read from memory: decoding and every check, not the disk), the faces, and the verdict.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
CORPUS = ROOT.parent / "shared" / "corpus"

from brushwork.geometry.check import check_data  # noqa: E402


def default_files() -> list[Path]:
    ref = CORPUS / "reference_bsp"
    files = sorted(ref.glob("*.bsp")) + sorted(ref.glob("ericw/*.bsp"))
    compiled = Path(tempfile.gettempdir()) / "brushwork-bench-vis"
    files += sorted(compiled.glob("*.bsp"))
    return files


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    files = args.files or default_files()
    if not files:
        print("no files to check", file=sys.stderr)
        return 2
    print(f"{'file':<44} {'MB':>6} {'faces':>7} {'wall ms':>8} {'cpu ms':>7}  verdict")
    for path in files:
        data = path.read_bytes()
        lit = path.with_suffix(".lit")
        lit_data = lit.read_bytes() if lit.is_file() else None
        report = check_data(data, str(path), lit_data)
        wall, cpu = [], []
        for _ in range(args.repeat):
            w, c = time.perf_counter(), time.process_time()
            check_data(data, str(path), lit_data)
            wall.append(time.perf_counter() - w)
            cpu.append(time.process_time() - c)
        verdict = "sound" if report.sound else f"{len(report.problems)} problems"
        name = str(path.relative_to(CORPUS)) if path.is_relative_to(CORPUS) else path.name
        print(f"{name:<44} {len(data) / 1e6:6.2f} {report.counts.get('faces', 0):7d} "
              f"{min(wall) * 1e3:8.1f} {min(cpu) * 1e3:7.1f}  {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
