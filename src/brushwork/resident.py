"""What a stage's process keeps resident: LLVM's machine code let go once the kernels are
loaded, and freed large blocks given back to the system.

Loading numba kernels from the disk cache runs LLVM's linker, whose library is some 80 MB of
machine code: the first load maps about 70 MB of it into the process, and every later load
another 10 MB. None of it runs again once the kernels are loaded (a kernel's call goes
straight to its own code), yet the pages stay counted in the process's resident memory for
as long as it lives. `drop_code_pages` unmaps them; they are file pages that the system
keeps in its page cache, so a later need (a kernel that has to compile) maps them again
from there. Only pages that no relocation wrote are dropped: those are identical to the
file. The same goes for OpenSSL's libcrypto, which numba's cache needs only to find the
kernels.

glibc's malloc serves a block of 128 KiB or more as a mapping of its own, unmapped when it
is freed, but it raises that threshold to the largest such block freed so far (up to
32 MiB). The kernels' tables grow by doubling and are freed when a kernel returns, so after
the first ones every later table comes from the heap, whose freed middle is not given back:
the process keeps the largest tables it ever had on top of what it holds.
`large_blocks_returned` keeps the threshold where it starts while a stage runs.
"""

from __future__ import annotations

import ctypes
import sys
from collections.abc import Iterator
from contextlib import contextmanager

MADV_DONTNEED = 4
M_MMAP_THRESHOLD = -3
STAGE_THRESHOLD = 128 * 1024          # glibc's own starting threshold
AFTER_THRESHOLD = 32 * 1024 * 1024    # the most it would have raised it to
# the libraries only kernel loading runs: LLVM's, and OpenSSL's crypto (numba hashes the
# entries of its cache index with it)
LIBRARIES = ("libllvmlite", "libcrypto")
_LOADED: set[str] = set()   # the stages whose kernels this process has loaded


def _clean_mappings(names: tuple[str, ...]) -> list[tuple[int, int]]:
    """(start, end) of this process's read-only mappings of the libraries whose file names
    start with one of `names` that hold no page of their own (no relocated data, nothing
    written)."""
    out = []
    cur = None
    with open("/proc/self/smaps") as f:
        for line in f:
            head, _, rest = line.partition(" ")
            if not head.endswith(":"):
                parts = line.split()
                path = parts[5] if len(parts) > 5 else ""
                cur = None
                if path.rsplit("/", 1)[-1].startswith(names) and "w" not in parts[1]:
                    a, b = (int(x, 16) for x in parts[0].split("-"))
                    cur = [a, b, True]
                    out.append(cur)
            elif cur is not None and head in ("Private_Dirty:", "Shared_Dirty:", "Anonymous:"):
                if int(rest.split()[0]):
                    cur[2] = False
    return [(a, b) for a, b, clean in out if clean]


def drop_code_pages(names: tuple[str, ...] = LIBRARIES) -> int:
    """Unmap the clean pages of the libraries `names` from this process (Linux; elsewhere
    nothing). Returns the bytes of the mappings given back."""
    if not sys.platform.startswith("linux"):
        return 0
    try:
        spans = _clean_mappings(names)
        libc = ctypes.CDLL(None, use_errno=True)
        madvise = libc.madvise
        madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    except (OSError, AttributeError, ValueError):
        return 0
    total = 0
    for a, b in spans:
        if madvise(a, b - a, MADV_DONTNEED) == 0:
            total += b - a
    return total


def load_kernels(stage: str) -> int:
    """Load every cached kernel of `stage` now and give LLVM's code pages back (after the
    first load too, which maps the most). A stage that forks workers calls it first, so the
    workers share the kernels instead of loading their own. Returns how many it loaded."""
    from brushwork.kernelcache import STALE, cached_kernels

    if stage in _LOADED:
        return 0
    _LOADED.add(stage)
    kernels = cached_kernels(stage)
    drop_code_pages()
    for i, (disp, sig) in enumerate(kernels):
        try:
            disp.compile(sig)
        except STALE:
            continue
        if i == 0:
            drop_code_pages()
    if kernels:
        drop_code_pages()
    return len(kernels)


def _mallopt(param: int, value: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        return bool(ctypes.CDLL(None).mallopt(param, value))
    except (OSError, AttributeError):
        return False


@contextmanager
def large_blocks_returned() -> Iterator[None]:
    """While it lasts, freed blocks of 128 KiB or more go back to the system at once (the
    worker processes forked meanwhile keep that too); after, they stay in the heap for
    reuse as glibc would have them by then."""
    changed = _mallopt(M_MMAP_THRESHOLD, STAGE_THRESHOLD)
    try:
        yield
    finally:
        if changed:
            _mallopt(M_MMAP_THRESHOLD, AFTER_THRESHOLD)
