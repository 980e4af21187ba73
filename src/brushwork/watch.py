"""`brushwork watch LEVEL.map`: compile the level each time it is saved, and once more, fully,
when it has been left alone for a while; an open viewer shows each result where its camera
stands.

Each save gets a quick compile, what the viewer needs to show the change: bsp without the
clip hulls and with one tree build, fast vis, light without bounces. When no save has come
for `--quiet-time` seconds the level is compiled as `brushwork compile` would (clip hulls,
full vis, the bounces), which is what the engine needs; a save during it stops it and starts
over.

Every compile happens in a folder of its own beside the map; its files replace the level's
only when all of them are done, the .bsp last, so a viewer (or an engine) never reads a
half-compiled level. The process stays warm between compiles, so its kernels load once.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

from brushwork.bsp.options import QbspOptions, add_options, options_from
from brushwork.errors import BrushworkError, Cancelled, missing_file
from brushwork.progress import Reporter

POLL = 0.03  # seconds between looks at the map


@dataclass
class WatchOptions:
    bsp: QbspOptions
    quiet_time: float = 5.0          # seconds without a save before the full compile
    bounce: int | None = None        # the full compile's bounces (None: the level's)
    extra: bool = False              # the full compile's four samples a luxel
    threads: int | None = None


@dataclass
class Compiled:
    """One finished compile: which kind, when its save was seen, how long it took."""

    full: bool
    saved_at: float                  # time.perf_counter() when the save was seen
    seconds: float
    leaked: bool


def stamp(path: Path) -> tuple[int, int, int] | None:
    """What changes when a file is saved: inode, size, modification time."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


class _CancelOnSave:
    """While a full compile runs, a save of the map asks the reporter to stop it."""

    def __init__(self, path: Path, seen, reporter: Reporter) -> None:
        self.path, self.seen, self.reporter = path, seen, reporter
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.done.wait(POLL):
            if stamp(self.path) != self.seen:
                self.reporter.cancel_requested = True
                return

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.done.set()
        self.thread.join()
        self.reporter.cancel_requested = False


def compile_once(map_path: Path, opts: WatchOptions, reporter: Reporter, *, full: bool) -> bool:
    """Compile into a work folder beside the map and move the results into place; returns
    whether the level leaks."""
    from brushwork.bsp.compile import compile_map
    from brushwork.light.compile import light_bsp
    from brushwork.vis.compile import vis_bsp

    folder = map_path.parent / f".{map_path.stem}.watch"
    folder.mkdir(exist_ok=True)
    bsp_path = folder / f"{map_path.stem}.bsp"
    for rad in (map_path.parent / "lights.rad", map_path.with_suffix(".rad")):
        if rad.is_file():  # light finds them beside the level, as it would beside the map
            shutil.copyfile(rad, folder / rad.name)
    bsp_opts = replace(opts.bsp, output=bsp_path, noclip=opts.bsp.noclip or not full,
                       onepass=opts.bsp.onepass or not full)
    _named(reporter, "bsp")
    result = compile_map(map_path, reporter=reporter, options=bsp_opts)
    if not result.leaked:
        _named(reporter, "vis")
        vis_bsp(bsp_path, fast=not full, threads=opts.threads, reporter=reporter,
                resume=False)
    _named(reporter, "light")
    light_bsp(bsp_path, bounce=(opts.bounce if full else 0), extra=opts.extra and full,
              threads=opts.threads, reporter=reporter)
    _named(reporter, "watch")
    # the level's files, the .bsp last: a viewer watching it sees a whole level
    for suffix in (".prt", ".pts", ".lit", ".bsp"):
        made = bsp_path.with_suffix(suffix)
        target = map_path.with_suffix(suffix)
        if made.exists():
            os.replace(made, target)
        elif suffix == ".pts" and target.exists():
            target.unlink()  # an old leak trail would mislead
    return result.leaked


def watch(map_path: Path, opts: WatchOptions, reporter: Reporter, *,
          stop: Callable[[], bool] = lambda: False,
          on_compiled: Callable[[Compiled], None] | None = None) -> None:
    """Compile on each save until `stop()` says so; `on_compiled` hears of each result."""
    seen = None
    changed_at = time.perf_counter()
    full_pending = False
    while not stop():
        now = stamp(map_path)
        if now is not None and now != seen:
            saved_at = time.perf_counter()
            time.sleep(POLL)  # an editor may write in pieces: wait until it has finished
            if stamp(map_path) != now:
                continue
            seen = now
            changed_at = saved_at
            full_pending = _run(map_path, opts, reporter, saved_at, False,
                                on_compiled) == "done"
            continue
        if full_pending and time.perf_counter() - changed_at >= opts.quiet_time:
            with _CancelOnSave(map_path, seen, reporter):
                status = _run(map_path, opts, reporter, time.perf_counter(), True, on_compiled)
            full_pending = status == "stopped"
            continue
        time.sleep(POLL)


def _run(map_path, opts, reporter, saved_at, full, on_compiled) -> str:
    """One compile and what became of it: "done", "failed" or "stopped"."""
    kind = "full compile" if full else "quick compile"
    t0 = time.perf_counter()
    try:
        leaked = compile_once(map_path, opts, reporter, full=full)
    except Cancelled:
        _named(reporter, "watch")
        reporter.info(f"{kind} stopped: the map was saved again")
        return "stopped"
    except BrushworkError as exc:
        _named(reporter, "watch")
        print(str(exc), file=sys.stderr)
        reporter.info(f"{kind} failed; waiting for the next save")
        return "failed"
    seconds = time.perf_counter() - t0
    what = "clip hulls, full vis, bounces" if full else \
        "one tree build, no clip hulls, fast vis, no bounces"
    leak = ": the level leaks" if leaked else ""
    reporter.info(f"{kind} ({what}) {seconds:.2f} s{leak}; waiting for a save")
    if on_compiled is not None:
        on_compiled(Compiled(full=full, saved_at=saved_at, seconds=seconds, leaked=leaked))
    return "done"


def _named(reporter: Reporter, name: str) -> None:
    """Lines from here on name `name` as their stage (on reporters that name stages)."""
    if hasattr(reporter, "stage"):
        reporter.stage = name


# command line ----------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("map", type=Path, help="the .map to watch (the .map may be left out)")
    add_options(parser)
    parser.add_argument("-view", "--view", action="store_true",
                        help="open the viewer on the level; it reloads after each compile")
    parser.add_argument("--quiet-time", type=float, default=5.0, metavar="S",
                        help="seconds without a save before the full compile (default 5)")
    parser.add_argument("-bounce", "--bounce", type=int, default=None, metavar="N",
                        help="the full compile's bounces (default: worldspawn _bounce, else 1)")
    parser.add_argument("-extra", "--extra", action="store_true",
                        help="the full compile takes four samples a luxel")
    parser.add_argument("-threads", "--threads", type=int, default=None, metavar="N",
                        help="cores for vis and light (default: all)")


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    from brushwork.cli import find_input

    map_path = find_input(args.map, ".map")
    if not map_path.is_file():
        raise missing_file(map_path)
    if args.quiet_time < 0:
        raise BrushworkError("--quiet-time must be 0 or more")
    args.output = None
    opts = WatchOptions(bsp=options_from(args), quiet_time=args.quiet_time,
                        bounce=args.bounce, extra=args.extra, threads=args.threads)
    viewer: list[subprocess.Popen] = []

    def compiled(result: Compiled) -> None:
        if args.view and not viewer:
            viewer.append(subprocess.Popen([sys.executable, "-m", "brushwork", "view",
                                            str(map_path.with_suffix(".bsp"))]))

    reporter.info(f"watching {map_path}: each save compiles it (Ctrl+C stops)")

    try:   # Ctrl+C or SIGTERM (the command takes it as Ctrl+C) ends the watch: the viewer too
        watch(map_path, opts, reporter, on_compiled=compiled,
              stop=lambda: bool(viewer) and viewer[0].poll() is not None)
    except KeyboardInterrupt:
        pass
    finally:
        shutil.rmtree(map_path.parent / f".{map_path.stem}.watch", ignore_errors=True)
        for proc in viewer:
            if proc.poll() is None:
                proc.terminate()
    return 0
