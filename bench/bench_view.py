"""Frame time of the viewer on this machine's renderer (Mesa's llvmpipe through EGL when there
is no GPU), with and without PVS/frustum culling.

    python bench/bench_view.py                      # d6 and d8 if compiled, else reference d4
    python bench/bench_view.py --compile            # compile d6 and d8 first (bsp, vis, light)
    python bench/bench_view.py --compile d8_lq_e1m1 --vis fast   # one map, fast vis
    python bench/bench_view.py LEVEL.bsp ...        # any levels

Each level is drawn from its start, turning a full circle over --frames frames; a frame is
culling plus drawing plus waiting for the GPU to finish (glFinish). Prints a table.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"
CACHE = Path(tempfile.gettempdir()) / "brushwork-bench-view"
LEVELS = ("d6_e1m1", "d8_lq_e1m1")


def compile_level(name: str, vis: str = "full", light: bool = True) -> Path | None:
    """Compile a corpus map with our own stages into the cache folder; None if it fails."""
    import shutil

    from brushwork.progress import Reporter

    CACHE.mkdir(parents=True, exist_ok=True)
    src = CORPUS / f"{name}.map"
    if not src.is_file():
        return None
    dst = CACHE / src.name
    shutil.copyfile(src, dst)
    try:
        from brushwork.bsp.compile import compile_map

        t = time.perf_counter()
        result = compile_map(dst, wadpath=[CORPUS / "wads"], reporter=Reporter())
        print(f"{name}: bsp {time.perf_counter() - t:.1f} s", file=sys.stderr)
        bsp_path = Path(result.bsp_path)
        stages = ([("vis", ["--fast"] if vis == "fast" else [])] if vis != "none" else []) + \
            ([("light", [])] if light else [])
        for stage, extra in stages:
            t = time.perf_counter()
            if _run_stage(stage, bsp_path, extra):
                print(f"{name}: {stage} {time.perf_counter() - t:.1f} s", file=sys.stderr)
        return bsp_path
    except Exception as exc:  # noqa: BLE001 - a stage not written yet is not the viewer's fault
        print(f"{name}: cannot compile: {exc}", file=sys.stderr)
        return None


def _run_stage(stage: str, bsp_path: Path, extra: list[str]) -> bool:
    import importlib

    from brushwork.cli import build_parser

    try:
        module = importlib.import_module(f"brushwork.{stage}.compile")
    except ImportError:
        return False
    parser, subparsers = build_parser()
    module.add_arguments(subparsers[stage])
    args = parser.parse_args([stage, str(bsp_path), *extra])
    from brushwork.progress import Reporter

    return int(module.run(args, Reporter()) or 0) == 0


def default_levels() -> list[Path]:
    found = [CACHE / f"{n}.bsp" for n in LEVELS if (CACHE / f"{n}.bsp").is_file()]
    if found:
        return found
    return [p for p in (CORPUS / "reference_bsp" / "d4_office.bsp",) if p.is_file()]


def bench(path: Path, frames: int, size: tuple[int, int]) -> list[tuple[str, ...]]:
    from brushwork.viewer.camera import Camera
    from brushwork.viewer.headless import Offscreen
    from brushwork.viewer.level import load_level

    t = time.perf_counter()
    level = load_level(path)
    load_s = time.perf_counter() - t
    off = Offscreen(level, size)
    off.fbo.use()
    cam = Camera(pos=level.scene.camera_pos.copy(), yaw=level.scene.camera_yaw,
                 aspect=size[0] / size[1])
    modes = (True, False)
    for cull in modes:  # warm up: shaders, first uploads
        off.renderer.draw(cam, cull=cull, finish=True)
    # Culled and unculled frames alternate, so both see the same load on a shared machine.
    times: dict[bool, list[float]] = {m: [] for m in modes}
    faces: dict[bool, list[int]] = {m: [] for m in modes}
    leaves: dict[bool, list[int]] = {m: [] for m in modes}
    cull_ms: dict[bool, list[float]] = {m: [] for m in modes}
    for i in range(frames):
        cam.yaw = level.scene.camera_yaw + 360.0 * i / frames
        for cull in modes:
            stats = off.renderer.draw(cam, cull=cull, finish=True)
            times[cull].append(stats.frame_ms)
            faces[cull].append(stats.faces)
            leaves[cull].append(stats.leaves)
            t = time.perf_counter()
            off.renderer.cull(cam, cull)
            cull_ms[cull].append((time.perf_counter() - t) * 1000)
    rows = []
    for cull in modes:
        med = statistics.median(times[cull])
        rows.append((path.stem, f"{len(level.bsp.faces)}", "PVS+frustum" if cull else "none",
                     f"{np.mean(leaves[cull]):.0f}", f"{np.mean(faces[cull]):.0f}",
                     f"{statistics.median(cull_ms[cull]):.2f}", f"{med:.2f}",
                     f"{max(times[cull]):.2f}", f"{1000 / med:.0f}", f"{load_s:.2f}"))
    off.release()
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("levels", nargs="*", type=Path)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--size", default="1280x720")
    ap.add_argument("--compile", nargs="*", metavar="NAME", default=None,
                    help=f"compile corpus maps with our tools first (default: "
                    f"{' '.join(LEVELS)}) into {CACHE}")
    ap.add_argument("--vis", choices=("full", "fast", "none"), default="full",
                    help="how --compile runs vis (default full)")
    ap.add_argument("--nolight", action="store_true", help="--compile without the light stage")
    args = ap.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    levels = list(args.levels)
    if args.compile is not None:
        names = args.compile or list(LEVELS)
        levels += [p for p in (compile_level(n, args.vis, not args.nolight) for n in names)
                   if p is not None]
    if not levels:
        levels = default_levels()
    if not levels:
        print("no levels to draw (../shared/corpus absent?)", file=sys.stderr)
        return 1
    from brushwork.viewer.headless import create_context

    ctx = create_context()
    renderer_name = ctx.info["GL_RENDERER"]
    ctx.release()
    head = ("level", "faces", "culling", "leaves", "drawn", "cull ms", "frame ms", "worst ms",
            "fps", "load s")
    rows = [r for p in levels for r in bench(p, args.frames, size)]
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print(f"renderer: {renderer_name}; {size[0]}x{size[1]}; {args.frames} frames a row, "
          "median unless named")
    print("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for r in rows:
        print("  ".join(c.rjust(w) for c, w in zip(r, widths)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
