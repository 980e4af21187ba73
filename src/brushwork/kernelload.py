"""Loading cached kernels without numba's registry refresh: the start-up of every stage.

Before its first cache load numba refreshes its whole typing and lowering registry: it
imports every numba extension (linear algebra, random numbers, typed containers, ...) and
installs their definitions, some 0.4 s of CPU at every start of every stage. A kernel that
comes from the cache needs none of that, only numba's runtime (NRT) and the symbols its
machine code calls; a kernel that has to be compiled still gets the refresh, from numba's
compiler itself. `lean_cache_loads()` makes cache loads take that short way. Of the
modules the refresh imports, only `numba.cpython.hashing` gives machine code a symbol (the
hash secret); it is imported when a cached kernel names it.

`load_in_background(stage, order)` loads a stage's cached kernels in a thread of their own
while the stage reads its input: LLVM's linking runs without the interpreter's lock, and a
kernel loaded for the argument types it is called with is called without numba typing the
arguments in Python first.

numba's own import also imports scipy, only to check its version, and yaml, only to read a
`.numba_config.yaml` where the command runs; `quiet_numba_import()` imports numba without
them when neither is needed (some 20 ms of CPU at every start).
"""

from __future__ import annotations

import os
import sys

HASH_SECRET = b"_numba_hashsecret_"


def quiet_numba_import() -> None:
    """Import numba for a process that runs one stage, hiding scipy (no brushwork kernel
    calls it) and, with no `.numba_config.yaml` here, yaml while it imports. Either stays
    importable afterwards, and one imported already is left as it is."""
    if "numba" in sys.modules:
        return
    hidden = [name for name in ("scipy", "yaml") if name not in sys.modules]
    if "yaml" in hidden and os.path.exists(".numba_config.yaml"):
        hidden.remove("yaml")
    for name in hidden:
        sys.modules[name] = None   # its import fails: numba goes on without it
    try:
        import numba  # noqa: F401
    finally:
        for name in hidden:
            if name in sys.modules and sys.modules[name] is None:
                del sys.modules[name]


def load_in_background(stage: str, order: tuple[str, ...]):
    """Start loading the cached kernels `order` names (in that order: the order the stage
    first calls them) of the table's rows for `stage`; returns the thread, to join once the
    stage is done, or None when there is nothing to load. A kernel not loaded here, or that
    fails to, is loaded or compiled at its first call as before."""
    import threading

    from brushwork.kernelcache import STALE, cached_kernels

    rank = {name: i for i, name in enumerate(order)}
    kernels = sorted(((d, sig) for d, sig in cached_kernels(stage)
                      if d.py_func.__name__ in rank),
                     key=lambda k: rank[k[0].py_func.__name__])
    if not kernels:
        return None

    def load() -> None:
        for disp, sig in kernels:
            try:
                disp.compile(sig)
            except STALE:
                continue

    thread = threading.Thread(target=load, name="kernel loads", daemon=True)
    thread.start()
    return thread


def _mentions(obj, needle: bytes, depth: int = 3) -> bool:
    """Whether any bytes inside these nested tuples hold `needle`."""
    if isinstance(obj, (bytes, bytearray)):
        return needle in obj
    if depth and isinstance(obj, (tuple, list)):
        return any(_mentions(x, needle, depth - 1) for x in obj)
    return False


def lean_cache_loads() -> bool:
    """Make numba's cache loads skip the registry refresh (for the command line, whose
    process runs one stage). Returns False, leaving numba as it is, when its cache is not
    built the way this expects."""
    quiet_numba_import()
    from numba.core import caching
    from numba.core.runtime import rtsys

    cache = caching.Cache
    if getattr(cache.load_overload, "lean", False):
        return True
    if not all(hasattr(cache, n) for n in ("_load_overload", "_index_key",
                                           "_guard_against_spurious_io_errors")):
        return False

    def load_overload(self, sig, target_context):
        if not self._enabled:
            return None
        rtsys.initialize(target_context)
        with self._guard_against_spurious_io_errors():
            data = self._cache_file.load(self._index_key(sig, target_context.codegen()))
            if data is None:
                return None
            if _mentions(data, HASH_SECRET):
                import numba.cpython.hashing  # noqa: F401  (puts the secret's symbol in place)
            return self._impl.rebuild(target_context, data)
        return None  # an I/O error the guard swallowed: numba compiles instead

    load_overload.lean = True
    cache.load_overload = load_overload
    return True
