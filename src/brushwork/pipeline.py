"""`brushwork compile`: bsp, vis and light in one go, with the options of each.

The window runs the same `compile_level` on its worker thread, so the command line and the
window compile a level the same way.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from brushwork.progress import Reporter, Summary

STAGES = ("bsp", "vis", "light")


@dataclass
class CompileOptions:
    wadpath: list[Path] = field(default_factory=list)
    output: Path | None = None
    noclip: bool = False
    bsp2: bool = False
    onepass: bool = False
    novis: bool = False
    fast_vis: bool = False
    nolight: bool = False
    bounce: int | None = None
    extra: bool = False
    lights_file: Path | None = None
    threads: int | None = None


@dataclass
class CompileResult:
    bsp_path: Path
    leaked: bool
    summaries: list[Summary]
    stage_times: dict[str, float]
    results: dict[str, object]


def compile_level(map_path: str | os.PathLike, options: CompileOptions | None = None,
                  reporter: Reporter | None = None, on_stage=None,
                  on_stage_done=None) -> CompileResult:
    """Run the stages in order. `on_stage(name)` is called as each stage starts and
    `on_stage_done(name, summary)` as it ends, so a window can show each table at once."""
    from brushwork.bsp.compile import compile_map
    from brushwork.light.compile import light_bsp
    from brushwork.vis.compile import vis_bsp

    opts = options or CompileOptions()
    reporter = reporter or Reporter()
    summaries: list[Summary] = []
    times: dict[str, float] = {}
    results: dict[str, object] = {}

    def stage(name: str):
        if on_stage is not None:
            on_stage(name)
        reporter.check_cancel()
        return time.perf_counter()

    def finished(name: str, result, t0: float) -> None:
        times[name] = time.perf_counter() - t0
        summaries.append(result.summary)
        results[name] = result
        if on_stage_done is not None:
            on_stage_done(name, result.summary)

    t = stage("bsp")
    bsp_result = compile_map(map_path, wadpath=opts.wadpath, reporter=reporter,
                             output=opts.output, noclip=opts.noclip, bsp2=opts.bsp2,
                             onepass=opts.onepass)
    finished("bsp", bsp_result, t)
    bsp_path = bsp_result.bsp_path
    if not opts.novis:
        t = stage("vis")
        vis_result = vis_bsp(bsp_path, fast=opts.fast_vis, threads=opts.threads,
                             reporter=reporter)
        finished("vis", vis_result, t)
    if not opts.nolight:
        t = stage("light")
        light_result = light_bsp(bsp_path, bounce=opts.bounce, extra=opts.extra,
                                 lights_file=opts.lights_file, threads=opts.threads,
                                 reporter=reporter)
        finished("light", light_result, t)
    return CompileResult(bsp_path=bsp_path, leaked=bsp_result.leaked, summaries=summaries,
                         stage_times=times, results=results)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("map", type=Path, help="the .map file to compile")
    parser.add_argument("output", type=Path, nargs="?", help="the .bsp to write "
                        "(default: beside the map)")
    g = parser.add_argument_group("bsp")
    g.add_argument("--wadpath", "-wadpath", action="append", type=Path, default=[],
                   metavar="DIR", help="a folder to look for wads in (repeatable)")
    g.add_argument("--noclip", "-noclip", action="store_true", help="leave out the clip hulls")
    g.add_argument("--bsp2", "-bsp2", action="store_true", help="always write BSP2")
    g.add_argument("--onepass", action="store_true", help="build the tree once (faster)")
    g = parser.add_argument_group("vis")
    g.add_argument("--novis", action="store_true", help="skip vis")
    g.add_argument("--fast", "-fast", action="store_true", help="fast vis only")
    g = parser.add_argument_group("light")
    g.add_argument("--nolight", action="store_true", help="skip light")
    g.add_argument("--bounce", "-bounce", type=int, default=None, metavar="N",
                   help="radiosity passes (default: worldspawn _bounce, else 1)")
    g.add_argument("--extra", "-extra", action="store_true", help="four samples a luxel")
    g.add_argument("--lights", type=Path, default=None, metavar="FILE",
                   help="glowing textures file (lights.rad syntax)")
    parser.add_argument("--threads", type=int, default=None, metavar="N",
                        help="cores for vis and light (default: all)")
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress bars")


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    opts = CompileOptions(wadpath=args.wadpath, output=args.output, noclip=args.noclip,
                          bsp2=args.bsp2, onepass=args.onepass, novis=args.novis,
                          fast_vis=args.fast, nolight=args.nolight, bounce=args.bounce,
                          extra=args.extra, lights_file=args.lights, threads=args.threads)
    result = compile_level(args.map, opts, reporter)
    show = getattr(reporter, "summary", None)
    if callable(show):
        for s in result.summaries:
            show(s)
        total = Summary("compile")
        for name, t in result.stage_times.items():
            total.add(f"time {name}", f"{t:.2f} s")
        total.add("time total", f"{sum(result.stage_times.values()):.2f} s")
        show(total)
    return 0
