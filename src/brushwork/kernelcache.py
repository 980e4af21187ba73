"""Compiling the numba kernels ahead of a cold run, on every core, with a word to the user.

numba compiles a kernel at its first call and keeps the machine code in its disk cache; with
an empty cache the first compile of a level spends most of its time in LLVM, one kernel
after another, on one core, in silence. `Compiling` looks up the kernels a run will call
(the table in `data/kernel_signatures.tsv`: stage, kernel, compile cost, argument types),
and when some are not in the cache yet it says so and compiles them up front, in this
process and in worker processes at once: the first stage's kernels first, so that stage
can start while the workers go on with the later stages' kernels. Each worker's results
reach this process through the disk cache, as any later run's would.

The table is written by `python -m brushwork.kernelcache record` (it runs the example level
through every stage and notes each kernel's argument types); a kernel missing from it
still works, it is only compiled at its first call as before.
"""

from __future__ import annotations

import functools
import importlib
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

TABLE = Path(__file__).with_name("data") / "kernel_signatures.tsv"


@dataclass(frozen=True)
class Entry:
    stages: frozenset[str]
    kernel: str       # "package.module:function"
    cost: float       # CPU seconds its compile took when the table was written
    signature: str    # repr of the numba argument types


def load_table(path: Path = TABLE) -> list[Entry]:
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        if not line or line.startswith("#"):
            continue
        stages, kernel, cost, sig = line.split("\t")
        out.append(Entry(frozenset(stages.split(",")), kernel, float(cost), sig))
    return out


def _stale_errors() -> tuple[type[BaseException], ...]:
    from numba.core.errors import NumbaError

    return (ImportError, AttributeError, NameError, SyntaxError, TypeError, ValueError,
            NumbaError)


STALE = _stale_errors()


@functools.cache
def _types_namespace() -> dict:
    from numba.core import types

    ns = {k: getattr(types, k) for k in dir(types) if not k.startswith("_")}
    ns["bool"] = types.boolean
    ns["omitted"] = lambda default: types.Omitted(default)
    return ns


def _dispatcher(kernel: str):
    module, name = kernel.split(":")
    return getattr(importlib.import_module(module), name)


_SIGNATURES: dict[str, tuple] = {}


def _signature(sig: str, ns: dict) -> tuple:
    """The numba types a row's text names (kept: the tiers, the compile check and the
    kernels' loading read the same rows in one run)."""
    if sig not in _SIGNATURES:
        _SIGNATURES[sig] = tuple(eval(sig, ns))
    return _SIGNATURES[sig]


_FOUND: set[tuple] = set()


def _is_cached(disp, sig: tuple) -> bool:
    """Whether numba's disk cache holds this kernel for these argument types (a kernel found
    is taken as there for the rest of the process: a stage asks three times)."""
    if (disp, sig) in _FOUND:
        return True
    cache = disp._cache
    key = cache._index_key(sig, disp.targetctx.codegen())
    found = key in cache._cache_file._load_index()
    if found:
        _FOUND.add((disp, sig))
    return found


def missing(stages) -> list[Entry]:
    """The table's kernels for these stages that the disk cache lacks (costliest first)."""
    stages = set(stages)
    ns = None
    out = []
    for e in load_table():
        if not (e.stages & stages):
            continue
        ns = ns or _types_namespace()
        try:
            disp = _dispatcher(e.kernel)
            sig = _signature(e.signature, ns)
            # a row whose kernel has since changed its arguments would compile for nothing
            cached = len(sig) != disp.py_func.__code__.co_argcount or _is_cached(disp, sig)
        except STALE:
            cached = True  # a stale row (kernel renamed, types changed): compiled on call
        if not cached:
            out.append(e)
    out.sort(key=lambda e: -e.cost)
    return out


# Whether `cached_kernels` lists anything: `record` lists only what a stage calls itself.
PRELOAD = True


def cached_kernels(stage: str, names=None) -> list[tuple]:
    """(dispatcher, argument types) of every kernel of the table that `stage` calls and the
    disk cache holds (of those whose function `names` holds, when given), for a stage that
    loads its kernels up front (see `resident`)."""
    if not PRELOAD or "numba" not in sys.modules:
        return []   # recording, or the kernels run as plain Python in this process
    ns = _types_namespace()
    out = []
    for e in load_table():
        if stage not in e.stages or (names is not None
                                     and e.kernel.split(":")[1] not in names):
            continue
        try:
            disp = _dispatcher(e.kernel)
            sig = _signature(e.signature, ns)
            if len(sig) == disp.py_func.__code__.co_argcount and _is_cached(disp, sig):
                out.append((disp, sig))
        except STALE:
            continue
    return out


def _compile(e: Entry, ns: dict) -> str | None:
    """Compile one row; a row that no longer fits the kernel is left to its first call."""
    try:
        _dispatcher(e.kernel).compile(_signature(e.signature, ns))
    except STALE as exc:
        return f"{e.kernel}: {exc}"
    return None


def _take(next_index, lock) -> int:
    with lock:
        i = next_index.value
        next_index.value += 1
    return i


def _worker(entries: list[Entry], next_index, lock, done, parent: int) -> None:
    from brushwork.workers import die_with_parent

    die_with_parent(parent)
    ns = _types_namespace()
    while (i := _take(next_index, lock)) < len(entries):
        _compile(entries[i], ns)
        done[i] = 1


def _warm_compiler() -> None:
    """Load numba's registries and run its pipeline once (half a second the first compile
    of a process pays), so that forked workers start with it done."""
    import numpy as np
    from numba import njit

    njit(lambda a: a[0] + 1.0)(np.zeros(1))


def _start_method() -> str:
    import multiprocessing

    if threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods():
        return "fork"
    return "spawn"


STEP = "compiling kernels"


class Compiling:
    """The up-front compile of one run, stage by stage.

    The kernels go in one shared list, the first stage's first and each stage's costliest
    first; this process and the worker processes take them in turn. `wait(stage)` returns
    once that stage's kernels are compiled, this process helping with the list meanwhile,
    so the first stage starts while the workers go on with the later stages' kernels.
    """

    def __init__(self, stages, reporter=None, threads: int | None = None) -> None:
        self.stages = list(stages)
        self.reporter = reporter
        rank = {s: i for i, s in enumerate(self.stages)}
        todo = missing(self.stages)
        todo.sort(key=lambda e: (min(rank[s] for s in e.stages if s in rank), -e.cost))
        self.todo = todo
        self.procs: list = []
        self._ns = None
        self._waited = False
        if not todo:
            return
        procs_wanted = threads if threads is not None else (os.cpu_count() or 1)
        workers = max(0, min(procs_wanted - 1, len(todo) - 1))
        self._say(f"{STEP} (first run only): {len(todo)} kernel{'s' if len(todo) > 1 else ''} in "
                  f"{workers + 1} process{'es' if workers else ''}...")
        method = _start_method()
        if method == "fork" and workers:
            _warm_compiler()  # once here, inherited by every worker instead of paid in each
        import multiprocessing  # here: a run whose kernels are all cached never needs it

        ctx = multiprocessing.get_context(method)
        self.next_index = ctx.Value("i", 0, lock=False)
        self.lock = ctx.Lock()
        self.done = ctx.Array("b", len(todo), lock=False)
        self.procs = [ctx.Process(target=_worker, daemon=True,
                                  args=(todo, self.next_index, self.lock, self.done,
                                        os.getpid()))
                      for _ in range(workers)]
        for p in self.procs:
            p.start()

    def _say(self, msg: str) -> None:
        if self.reporter is None:
            print(msg, file=sys.stderr)
        else:
            self.reporter.info(msg)

    def wait(self, stage: str) -> None:
        """Return once this stage's kernels are compiled (here or by a worker)."""
        mine = [i for i, e in enumerate(self.todo) if stage in e.stages]
        if not mine or all(self.done[i] for i in mine):
            return
        if self._waited:
            self._say(f"{STEP} (first run only): {sum(not self.done[i] for i in mine)} more "
                      f"for {stage}...")
        self._waited = True
        rep = self.reporter
        if rep is not None:
            rep.begin(STEP, total=len(mine))
        shown = 0
        try:
            while True:
                ready = sum(1 for i in mine if self.done[i])
                if rep is not None and ready > shown:
                    rep.advance(ready - shown)
                    shown = ready
                if ready == len(mine):
                    break
                if self.next_index.value < len(self.todo):
                    # help with the list rather than wait: the next kernel is this stage's
                    # while any of them is left, and a later stage's needs compiling anyway
                    i = _take(self.next_index, self.lock)
                    if i < len(self.todo):
                        self._ns = self._ns or _types_namespace()
                        _compile(self.todo[i], self._ns)
                        self.done[i] = 1
                    continue
                if not any(p.is_alive() for p in self.procs):
                    break  # a worker died: its kernel compiles at its first call
                time.sleep(0.01)
        finally:
            if rep is not None:
                rep.end()
                # a one-off wait, not a step of the stage: keep it out of the stage's times
                rep.step_times.pop(STEP, None)

    def close(self, finished: bool = True) -> None:
        """Stop the workers: after their kernel when the run went through, at once when it
        failed (numba writes a cache entry to a temporary file first, so a stopped compile
        leaves no half-written entry)."""
        if not self.procs:
            return
        with self.lock:
            self.next_index.value = len(self.todo)
        for p in self.procs:
            if not finished:
                p.terminate()
            p.join()
        self.procs = []

    def __enter__(self) -> Compiling:
        return self

    def __exit__(self, kind, exc, tb) -> None:
        self.close(finished=kind is None)


def ensure_compiled(stages, reporter=None, threads: int | None = None) -> int:
    """Compile up front the kernels these stages will call that the cache lacks.

    Kernels are taken costliest first from one shared list by this process and by worker
    processes (one per other core, or `threads` - 1). Returns how many were missing.
    """
    with Compiling(stages, reporter, threads) as run:
        for stage in run.stages:
            run.wait(stage)
    return len(run.todo)


# ---------------------------------------------------------------------------------------
# `brushwork kernels`: compile them now

def add_arguments(parser) -> None:
    parser.add_argument("--check", action="store_true",
                        help="only say how many kernels are not compiled yet")
    parser.add_argument("-threads", "--threads", type=int, default=None, metavar="N",
                        help="processes to compile in (default: one a core)")


def run(args, reporter) -> int:
    """Compile every stage's kernels into numba's cache, so that every level runs them
    compiled from now on (a small level would otherwise run them as Python)."""
    from brushwork.pipeline import STAGES

    rows = load_table()
    todo = missing(STAGES)
    if args.check:
        reporter.info(f"{len(rows) - len(todo)} of {len(rows)} kernels compiled"
                      + (f"; `brushwork kernels` compiles the other {len(todo)}" if todo
                         else ""))
        return 0
    if not todo:
        reporter.info(f"all {len(rows)} kernels are compiled already")
        return 0
    t0 = time.perf_counter()
    ensure_compiled(STAGES, reporter, args.threads)
    left = missing(STAGES)
    reporter.info(f"compiled {len(todo) - len(left)} kernels in "
                  f"{time.perf_counter() - t0:.1f} s; every level runs them compiled now")
    return 0 if not left else 1


# ---------------------------------------------------------------------------------------
# writing the table

STAGE_COMMANDS = {"bsp": ("bsp", ".map"), "vis": ("vis", ".bsp"), "light": ("light", ".bsp")}


def _used_signatures() -> dict[str, list[str]]:
    """Every brushwork kernel compiled or loaded in this process, with its argument types."""
    from numba.core.registry import CPUDispatcher

    out: dict[str, list[str]] = {}
    for modname, mod in list(sys.modules.items()):
        if not modname.startswith("brushwork"):
            continue
        for name, value in vars(mod).items():
            if isinstance(value, CPUDispatcher) and value.py_func.__module__ == modname:
                for sig in value.signatures:
                    out.setdefault(f"{modname}:{name}", []).append(repr(tuple(sig)))
    return out


def _run_stage_and_list(stage: str, path: str) -> None:
    """Run one stage in this process (hull workers kept in-process) and print its kernels."""
    from brushwork.bsp import hulls
    from brushwork.cli import main

    global PRELOAD
    hulls.multiprocessing = _NoFork()
    PRELOAD = False
    main([stage, path, *(["--threads", "1"] if stage != "bsp" else [])])
    for kernel, sigs in _used_signatures().items():
        for sig in sigs:
            print(f"KERNEL\t{kernel}\t{sig}")


class _NoFork:
    """Stands in for the multiprocessing module where a stage would fork workers."""

    def get_context(self, method=None):
        raise ValueError("in-process for recording")


def _compile_costs(rows: list[tuple[str, str]]) -> None:
    """Compile each (kernel, signature) in turn (empty cache) and print its CPU time."""
    ns = _types_namespace()
    for kernel, sig in rows:
        t0 = time.process_time()
        _dispatcher(kernel).compile(_signature(sig, ns))
        print(f"COST\t{kernel}\t{sig}\t{time.process_time() - t0:.2f}")


def record(level: Path, out: Path = TABLE) -> None:
    """Write the table: the kernels each stage calls on `level`, and their compile costs."""
    import shutil
    import subprocess
    import tempfile

    env = dict(os.environ, BRUSHWORK_KERNELS="compiled")  # as Python, no kernel would show
    env["PYTHONPATH"] = str(Path(__file__).parents[1]) + os.pathsep + env.get("PYTHONPATH", "")
    stages: dict[tuple[str, str], set[str]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for f in level.parent.glob(level.stem + ".*"):
            shutil.copy(f, tmp)
        base = Path(tmp) / level.stem
        for stage, (command, ext) in STAGE_COMMANDS.items():
            # twice: the second run loads every kernel from the cache, so only the kernels
            # called from Python are listed (a fresh compile lists nested helpers too)
            subprocess.run([sys.executable, "-m", "brushwork", command,
                            str(base.with_suffix(ext))], env=env, capture_output=True,
                           check=False)
            res = subprocess.run([sys.executable, "-m", "brushwork.kernelcache", "_list",
                                  command, str(base.with_suffix(ext))], env=env,
                                 capture_output=True, text=True, check=False)
            if res.returncode != 0:
                raise SystemExit(res.stderr)
            for line in res.stdout.splitlines():
                if line.startswith("KERNEL\t"):
                    _, kernel, sig = line.split("\t")
                    stages.setdefault((kernel, sig), set()).add(stage)
        env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba-cache")
        res = subprocess.run([sys.executable, "-m", "brushwork.kernelcache", "_costs"],
                             input="\n".join(f"{k}\t{s}" for k, s in stages), env=env,
                             capture_output=True, text=True, check=False)
        if res.returncode != 0:
            raise SystemExit(res.stderr)
    costs = {}
    for line in res.stdout.splitlines():
        if line.startswith("COST\t"):
            _, kernel, sig, cost = line.split("\t")
            costs[(kernel, sig)] = float(cost)
    lines = [("# stages\tkernel\tcompile CPU seconds\targument types "
              "(written by: python -m brushwork.kernelcache record)")]
    for (kernel, sig), st in sorted(stages.items()):
        order = [s for s in STAGE_COMMANDS if s in st]
        lines.append(f"{','.join(order)}\t{kernel}\t{costs.get((kernel, sig), 0.0):.2f}\t{sig}")
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    if sys.argv[1] == "_list":
        _run_stage_and_list(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "_costs":
        _compile_costs([tuple(line.split("\t")) for line in sys.stdin.read().splitlines()])
    elif sys.argv[1] == "record":
        record(Path(sys.argv[2] if len(sys.argv) > 2 else "examples/example.map"))
