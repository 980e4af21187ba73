"""`brushwork compile`: bsp, vis and light in one go, with the options of each.

The window runs the same `compile_level` on its worker thread, so the command line and the
window compile a level the same way.
"""

from __future__ import annotations

import argparse
import os
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

from brushwork.bsp.options import QbspOptions, add_options, options_from
from brushwork.cluster import add_argument as add_cluster_argument
from brushwork.cluster import parse_address
from brushwork.progress import Reporter, Summary

STAGES = ("bsp", "vis", "light")


@dataclass
class CompileOptions:
    bsp: QbspOptions = field(default_factory=QbspOptions)
    novis: bool = False
    fast_vis: bool = False
    vis_level: int | None = None
    ambient_off: frozenset[str] = frozenset()
    nolight: bool = False
    bounce: int | None = None
    extra: bool = False
    extra4: bool = False
    lights_file: Path | None = None
    threads: int | None = None
    worldspawn: dict[str, str] = field(default_factory=dict)  # light's key overrides
    radiosity: bool = False
    glow_mode: str = "points"
    soft: int | None = None
    cluster: str | None = None      # a Dask scheduler address or local:N for vis and light
    kernels: str | None = None      # "python", "compiled"; None: the cost model's (tiers.py)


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
    from brushwork import tiers
    from brushwork.bsp.compile import compile_map
    from brushwork.kernelcache import Compiling, ensure_compiled
    from brushwork.light.compile import light_bsp
    from brushwork.vis.compile import vis_bsp

    opts = options or CompileOptions()
    if opts.cluster is not None:
        parse_address(opts.cluster)  # a bad address fails before any work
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
    # Each stage's kernels run in the tier the cost model gives it (tiers.py). A level too
    # large for bsp to run them as Python is too large for the later stages too: their
    # kernels go on compiling in other processes while bsp runs. On a smaller level each
    # later stage is weighed when it starts, from its own input (portals, luxels).
    # A missing file is reported at once, not after compiling.
    want = tiers.forced(opts.kernels)
    wanted = [s for s, skip in zip(STAGES, (False, opts.novis, opts.nolight)) if not skip]
    exists = Path(map_path).is_file()
    choices: dict[str, tiers.Choice] = {}
    if exists:
        choices["bsp"] = tiers.choose("bsp", map_path, want=want)
    big = exists and not choices["bsp"].python and choices["bsp"].reason in ("large", "beyond",
                                                                             "forced")
    upfront = wanted if big else []

    def tier(name: str, source) -> tiers.Choice:
        """The stage's tier: said when it is Python; its kernels compiled when not."""
        if name in upfront:  # compiling already, as the level is large
            kernels.wait(name)
            return choices.get(name) or tiers.Choice(name, "compiled", 0, 0.0, 0.0, "large")
        choice = choices.get(name) or tiers.choose(
            name, source, want=want, extra=opts.extra, extra4=opts.extra4, bounce=opts.bounce)
        if choice.python:
            reporter.hold(tiers.message(choice, first=not said))
            said.append(name)
        else:
            if choice.reason == "paid":
                reporter.info(tiers.message(choice))
            ensure_compiled([name], reporter, opts.threads)
        return choice

    said: list[str] = []
    with Compiling(upfront, reporter, opts.threads) as kernels:
        with tiers.running(tier("bsp", map_path)) if exists else nullcontext():
            # (the wait is inside the bsp stage, so a window shows the step under a stage)
            bsp_result = compile_map(map_path, reporter=reporter, options=opts.bsp)
        finished("bsp", bsp_result, t)
        bsp_path = bsp_result.bsp_path
        # one cluster connection (or local cluster) for both stages
        cluster = None
        if opts.cluster is not None and not (opts.novis and opts.nolight):
            from brushwork.cluster import Cluster

            cluster = Cluster(opts.cluster)
        try:
            if bsp_result.leaked and not opts.novis:
                # no portal file on a leak: vis would only see the void
                reporter.warning("vis skipped: the level leaks (seal the leak that "
                                 f"{bsp_path.with_suffix('.pts').name} traces, then compile "
                                 "again)")
            elif not opts.novis:
                t = stage("vis")
                with tiers.running(tier("vis", bsp_path)):
                    vis_result = vis_bsp(bsp_path, fast=opts.fast_vis, threads=opts.threads,
                                         level=opts.vis_level, ambient_off=opts.ambient_off,
                                         reporter=reporter, cluster=cluster)
                finished("vis", vis_result, t)
            if not opts.nolight:
                t = stage("light")
                with tiers.running(tier("light", bsp_path)):
                    light_result = light_bsp(bsp_path, bounce=opts.bounce, extra=opts.extra,
                                             extra4=opts.extra4, lights_file=opts.lights_file,
                                             threads=opts.threads, worldspawn=opts.worldspawn,
                                             radiosity=opts.radiosity,
                                             glow_mode=opts.glow_mode, soft=opts.soft,
                                             reporter=reporter, cluster=cluster)
                finished("light", light_result, t)
        finally:
            if cluster is not None:
                cluster.close()
    return CompileResult(bsp_path=bsp_path, leaked=bsp_result.leaked, summaries=summaries,
                         stage_times=times, results=results)


def compile_summary(result: CompileResult) -> Summary:
    """The figures of a whole compile: each stage's time and the total."""
    total = Summary("compile")
    for name, t in result.stage_times.items():
        total.add(f"time {name}", f"{t:.2f} s")
    total.add("time total", f"{sum(result.stage_times.values()):.2f} s")
    return total


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from brushwork.light.compile import add_options as light_options
    from brushwork.vis.compile import add_options as vis_options

    parser.add_argument("map", type=Path, help="the .map file to compile (the .map may be "
                        "left out)")
    parser.add_argument("output", type=Path, nargs="?", help="the .bsp to write "
                        "(default: beside the map)")
    add_options(parser.add_argument_group("bsp"))
    g = parser.add_argument_group("vis")
    g.add_argument("-novis", "--novis", action="store_true", help="skip vis")
    vis_options(g)
    g = parser.add_argument_group("light")
    g.add_argument("-nolight", "--nolight", action="store_true", help="skip light")
    light_options(g)
    parser.add_argument("-threads", "--threads", type=int, default=None, metavar="N",
                        help="cores for vis and light (default: all)")
    add_cluster_argument(parser)


def options_from_args(args: argparse.Namespace) -> CompileOptions:
    from brushwork.light.compile import worldspawn_from
    from brushwork.vis.compile import ambient_off_from

    return CompileOptions(bsp=options_from(args), novis=args.novis, fast_vis=args.fast,
                          vis_level=args.level, ambient_off=ambient_off_from(args),
                          nolight=args.nolight, bounce=args.bounce,
                          extra=args.extra, extra4=args.extra4, lights_file=args.lights,
                          threads=args.threads, worldspawn=worldspawn_from(args),
                          radiosity=args.radiosity, glow_mode=args.glow, soft=args.soft,
                          cluster=args.cluster, kernels=getattr(args, "kernels", None))


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    """Each stage's figures and files are shown as the stage ends, not after light."""

    def started(name: str) -> None:
        if hasattr(reporter, "stage"):
            reporter.stage = name

    def done(name: str, summary: Summary) -> None:
        reporter.summary(summary)

    result = compile_level(args.map, options_from_args(args), reporter, on_stage=started,
                           on_stage_done=done)
    if hasattr(reporter, "stage"):
        reporter.stage = "compile"
    written = [result.bsp_path]
    bsp = result.results["bsp"]
    written += [p for p in (bsp.prt_path, bsp.pts_path) if p is not None and p.exists()]
    if "light" in result.results:
        written.append(result.results["light"].lit_path)
    reporter.summary(compile_summary(result))
    reporter.info("wrote " + ", ".join(str(p) for p in written))
    return 0
