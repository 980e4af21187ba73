"""The `brushwork` command: `bsp`, `vis`, `light`, `compile`, `check`, `view`, `gui`.

Each stage module offers `add_arguments(parser)` and `run(args, reporter) -> int`; this file
only wires them up, takes ericw-tools' command lines (see ericw.py), writes LEVEL.log, and
turns a BrushworkError into one line on stderr and its exit status (2, 1 for a leak under
--leaktest).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

from brushwork import __version__
from brushwork.errors import BrushworkError, Cancelled

# command -> (module, one-line help)
COMMANDS = {
    "bsp": ("brushwork.bsp.compile", "compile a .map into a .bsp and a .prt (like qbsp)"),
    "vis": ("brushwork.vis.compile", "compute the potentially visible set of a .bsp (like vis)"),
    "light": ("brushwork.light.compile", "compute lightmaps for a .bsp (like light)"),
    "compile": ("brushwork.pipeline", "run bsp, vis and light in one go"),
    "check": ("brushwork.geometry.check", "validate a .bsp from any tool (like bsputil --check)"),
    "watch": ("brushwork.watch", "compile a .map each time it is saved; the viewer follows"),
    "view": ("brushwork.viewer", "fly through a compiled level"),
    "gui": ("brushwork.gui", "open the compiler window"),
    "kernels": ("brushwork.kernelcache", "compile the numba kernels now (else the first "
                "level too large to run them as Python does)"),
}

# the stages that compile, take ericw's options and write LEVEL.log
STAGES = ("bsp", "vis", "light", "compile")
# the commands whose lines name their stage and that take -q, -v and the other output options
NAMED = (*STAGES, "watch")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="brushwork",
                                     description="Quake level compiler and viewer.")
    parser.add_argument("--version", "-version", action="version",
                        version=f"brushwork {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, description=help_text)
    return parser


def stage_parser(command: str) -> argparse.ArgumentParser:
    """The parser of one command: its errors show its own usage."""
    help_text = COMMANDS[command][1]
    return argparse.ArgumentParser(prog=f"brushwork {command}", description=help_text,
                                   allow_abbrev=False)


def add_output_options(parser: argparse.ArgumentParser) -> None:
    """What every stage prints and logs; ericw's spellings are taken too."""
    g = parser.add_argument_group("output")
    g.add_argument("-q", "--quiet", "-quiet", action="store_true",
                   help="warnings and errors only")
    g.add_argument("-v", "--verbose", "-verbose", action="store_true",
                   help="every step's time, in a terminal too")
    g.add_argument("--nolog", "-nolog", dest="log", action="store_false",
                   help="do not write LEVEL.log beside the level")
    g.add_argument("--log", "-log", dest="log", action="store_true",
                   help="write LEVEL.log beside the level (the default)")
    g.add_argument("--noprogress", "-noprogress", "-nopercent", dest="progress",
                   action="store_false", help="no progress bars")
    g.add_argument("--nocolor", "-nocolor", dest="color", action="store_false",
                   help="no colours")
    g.add_argument("--nostat", "-nostat", dest="stats", action="store_false",
                   help="no summary tables")


def add_kernel_option(parser: argparse.ArgumentParser) -> None:
    """The kernels' tier (see tiers.py): by the cost model, or forced."""
    parser.add_argument("--kernels", choices=("auto", "python", "compiled"), default=None,
                        help="run the numba kernels compiled or as Python (default: "
                             "$BRUSHWORK_KERNELS, else auto: as Python while they are not "
                             "compiled yet and the level is small)")


def find_input(path: Path, suffix: str) -> Path:
    """The file as given, or with `suffix` added when it was left out (as qbsp finds it)."""
    if path.exists() or path.suffix.lower() == suffix:
        return path
    other = path.with_name(path.name + suffix)
    return other if other.exists() else path


def _resolve_paths(command: str, args: argparse.Namespace) -> Path | None:
    """Fill in left-out extensions; returns LEVEL.log's path."""
    if command in ("bsp", "compile"):
        args.map = find_input(args.map, ".map")
        if args.output is not None and not args.output.suffix:
            args.output = args.output.with_name(args.output.name + ".bsp")
        bsp = args.output or args.map.with_suffix(".bsp")
    else:
        args.bsp = find_input(Path(args.bsp), ".bsp")
        bsp = args.bsp
    return bsp.with_suffix(".log")


def _write_log(path: Path, lines: list[str], *, fresh: bool, failed: bool) -> None:
    """A run starts LEVEL.log afresh (bsp, compile) or adds to it (vis, light). A failed run
    writes only into a log that is there already: bad input leaves no new file."""
    if failed and not path.exists():
        return
    try:
        with open(path, "w" if fresh else "a", encoding="utf-8") as fh:
            fh.write("\n".join(lines) + "\n")
    except OSError:
        pass  # the log is a convenience: a read-only folder does not fail the compile


def _skip_blas_probe() -> None:
    """numba looks for a BLAS through scipy when its first kernel loads (0.25 s of CPU and
    about a second on a busy disk, at every start of every stage). No brushwork kernel
    calls one, so the command line tells numba there is none; library users keep numba's
    own probe."""
    if "scipy" not in sys.modules:
        sys.modules.setdefault("scipy.linalg.cython_blas", None)


def _one_blas_thread() -> None:
    """numpy's OpenBLAS starts a thread pool as numpy is imported (some 50 ms of a stage's
    start, wall and CPU). brushwork's matrix products are of 3-vectors and 3 x 3 matrices,
    below any size OpenBLAS splits over threads, so the command asks for one thread unless
    the environment says otherwise; outputs are the same bytes either way."""
    if "numpy" not in sys.modules:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


_GC_HELD = False


def _hold_gc() -> None:
    """No garbage collection while the command starts. Importing numpy, numba and the
    stage's modules makes some 80,000 tracked objects, nearly all kept for good, and the collector
    walks them again and again as they come (30-50 ms of a stage's start, one full
    collection among them); the objects made by then are frozen out of later collections
    (gc.freeze) once the stage is about to run (_resume_gc)."""
    global _GC_HELD
    import gc

    if gc.isenabled():
        gc.disable()
        _GC_HELD = True


def _resume_gc() -> None:
    global _GC_HELD
    if _GC_HELD:
        import gc

        gc.freeze()
        gc.enable()
        _GC_HELD = False


def _bytecode_current(source: str, cached: str) -> bool:
    """Whether Python takes this .pyc for its source: its header names the source's mtime
    and size (an older .pyc can have a newer file time than its source: a copied tree)."""
    import importlib.util

    try:
        st = os.stat(source)
        with open(cached, "rb") as fh:
            head = fh.read(16)
    except OSError:
        return False
    return (len(head) == 16 and head[:4] == importlib.util.MAGIC_NUMBER
            and int.from_bytes(head[4:8], "little") == 0
            and int.from_bytes(head[8:12], "little") == int(st.st_mtime) & 0xFFFFFFFF
            and int.from_bytes(head[12:16], "little") == st.st_size & 0xFFFFFFFF)


def _keep_bytecode() -> None:
    """Write the bytecode of the brushwork modules this run compiled from source.

    With PYTHONDONTWRITEBYTECODE set (as container images often set it) Python compiles
    every module of the package from source at every start: some 0.08 s of CPU for a stage.
    brushwork keeps its numba kernels in its `__pycache__` regardless, so it keeps its own
    bytecode there too, once; Python checks each file against its source as it loads it.
    A folder that cannot be written is left as it is."""
    if not sys.dont_write_bytecode:
        return
    import importlib.util
    import py_compile

    for name, module in list(sys.modules.items()):
        if not name.startswith("brushwork"):
            continue
        source = getattr(module, "__file__", None)
        if not source or not source.endswith(".py"):
            continue
        try:
            cached = importlib.util.cache_from_source(source)
            if _bytecode_current(source, cached):
                continue
        except (NotImplementedError, ValueError):
            continue
        try:
            py_compile.compile(source, cfile=cached, doraise=True,
                               invalidation_mode=py_compile.PycInvalidationMode.TIMESTAMP)
        except (OSError, py_compile.PyCompileError):
            return


def _run_stage(command: str, module, args: argparse.Namespace, source: Path,
               reporter) -> int:
    """One stage, its kernels in the tier the cost model gives it (tiers.py): as Python,
    or compiled up front when the cache lacks some."""
    from brushwork import tiers

    choice = tiers.choose(command, source, want=args.kernels or "auto",
                          extra=getattr(args, "extra", False),
                          extra4=getattr(args, "extra4", False),
                          bounce=getattr(args, "bounce", None))
    if choice.python:
        reporter.hold(tiers.message(choice))   # a bad input's one line comes alone
    elif choice.reason == "paid":
        reporter.info(tiers.message(choice))
    loading = None
    _resume_gc()   # before any compile: numba's makes much garbage, as do its processes
    if not choice.python and choice.compile_s > 0:
        precheck = getattr(module, "precheck", None)
        if precheck is not None:
            precheck(args)   # a bad input says so now, not after a compile of a minute
    if not choice.python:
        from brushwork.kernelcache import ensure_compiled

        ensure_compiled([command], reporter, getattr(args, "threads", None))
        order = getattr(module, "KERNEL_ORDER", ())
        if order:
            from brushwork.kernelload import load_in_background

            loading = load_in_background(command, order)
    try:
        with tiers.running(choice):
            return int(module.run(args, reporter) or 0)
    finally:
        if loading is not None:
            loading.join()


class Terminated(KeyboardInterrupt):
    """SIGTERM, taken as Ctrl+C is: an editor's stop button, `kill` and job schedulers send it."""


def _on_term(signum, frame) -> None:
    raise Terminated


def _stop_on_term() -> None:
    """End on SIGTERM the way Ctrl+C ends a command, through its clean-up: vis keeps its
    resume state and removes its shared rows, a half-made output is dropped, and the command
    says so in one line. By default SIGTERM ends the process on the spot."""
    import signal

    signal.signal(signal.SIGTERM, _on_term)


def _exit_now(code: int) -> None:
    """End the process without the interpreter's teardown, which frees every module and
    object one by one (numba's and LLVM's are many: some 0.15 s of CPU after a stage has
    done its work). The exit handlers still run and the standard streams are flushed; with
    a thread still running this returns, for the ordinary exit to wait for it."""
    import threading

    if any(t is not threading.main_thread() and t.is_alive() and not t.daemon
           for t in threading.enumerate()):
        return
    import atexit

    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            code = code or 120   # as Python exits when it cannot flush stdout
    os._exit(code)


def main(argv: list[str] | None = None) -> int:
    """The command line. Without `argv` (the installed command, `python -m brushwork`) it
    takes sys.argv and ends the process itself once done (see _exit_now); with `argv` it
    returns the exit status."""
    if argv is None:
        _one_blas_thread()
        _hold_gc()
        _stop_on_term()
        try:
            code = _main(sys.argv[1:])
        except SystemExit as exc:   # argparse's --help and usage errors
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        _exit_now(code)
        return code
    return _main(argv)


def _main(argv: list[str]) -> int:
    # Only the chosen command's module is imported, so `brushwork bsp` never loads Qt or GL.
    command = next((a for a in argv if not a.startswith("-")), None)
    if command not in COMMANDS:
        parser = build_parser()   # (only here: its ten parsers cost some 4 ms)
        if command is None and not argv:
            parser.print_help()
            return 0
        parser.parse_args(argv)  # --version, --help, or an error naming the commands
        return 2
    if command in STAGES:
        _skip_blas_probe()
    if command in (*STAGES, "check"):
        from brushwork.kernelload import lean_cache_loads

        lean_cache_loads()
    try:
        module = importlib.import_module(COMMANDS[command][0])
    except ImportError as exc:
        print(f"brushwork {command}: not available: {exc}", file=sys.stderr)
        return 2
    index = argv.index(command)
    rest = argv[:index] + argv[index + 1:]
    sub = stage_parser(command)
    module.add_arguments(sub)
    foreign: list[str] = []
    if command in NAMED:
        add_output_options(sub)
    if command in STAGES:
        add_kernel_option(sub)
    if command in STAGES:
        from brushwork.ericw import translate

        rest = translate(command, rest, foreign.append, known=sub._option_string_actions)
    args = sub.parse_args(rest)
    from brushwork.console import ConsoleReporter

    reporter = ConsoleReporter(quiet=getattr(args, "quiet", False),
                               verbose=getattr(args, "verbose", False),
                               progress=getattr(args, "progress", True),
                               color=getattr(args, "color", True),
                               stats=getattr(args, "stats", True),
                               stage=command if command in (*NAMED, "view") else "")
    log_path = None
    if command in STAGES:
        log_path = _resolve_paths(command, args)
        if not args.log:
            log_path = None
        reporter.log_lines.append(f"{command}: brushwork {__version__} " +
                                  " ".join(argv[index + 1:]))
    for message in foreign:
        reporter.warning(message)
    failed = True
    try:
        source = getattr(args, "map", None) or getattr(args, "bsp", None)
        if command in ("bsp", "vis", "light") and source is not None and Path(source).is_file():
            code = _run_stage(command, module, args, Path(source), reporter)
        elif command == "view":
            from brushwork import tiers

            _resume_gc()
            with tiers.running(tiers.view_choice()):
                code = int(module.run(args, reporter) or 0)
        else:
            _resume_gc()
            code = int(module.run(args, reporter) or 0)
        failed = False
        if command in (*STAGES, "check", "kernels"):
            _keep_bytecode()
        return code
    except BrushworkError as exc:
        reporter.error(str(exc))
        print(str(exc), file=sys.stderr)
        return exc.status
    except Cancelled:
        reporter.error("cancelled")
        print("cancelled", file=sys.stderr)
        return 130
    except KeyboardInterrupt as exc:
        said, code = ("terminated", 143) if isinstance(exc, Terminated) else ("interrupted", 130)
        reporter.error(said)
        print(said, file=sys.stderr)
        return code
    finally:
        if log_path is not None:
            _write_log(log_path, reporter.log_lines, fresh=command in ("bsp", "compile"),
                       failed=failed)


if __name__ == "__main__":
    raise SystemExit(main())
