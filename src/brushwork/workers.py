"""Worker processes that end with the process that started them, however it ends.

A pool's workers wait on a pipe that they themselves hold open, and a hull worker may be deep
in a kernel: neither notices when its parent is killed (SIGKILL runs no clean-up), and both
would go on using a core. Every worker therefore calls `die_with_parent` first. On Linux the
kernel sends the worker SIGKILL when its parent goes (PR_SET_PDEATHSIG; that works even while a
compiled kernel holds the interpreter). Elsewhere a thread polls for the parent twice a second.

PR_SET_PDEATHSIG fires when the *thread* that started the worker ends, so a pool must be
created, used and closed by one thread, as every stage does.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

_PR_SET_PDEATHSIG = 1
POLL_SECONDS = 0.5


def _arm_death_signal() -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def _watch(parent: int) -> None:
    while True:
        time.sleep(POLL_SECONDS)
        if os.getppid() != parent:
            os._exit(1)


def die_with_parent(parent: int) -> None:
    """Make this worker end when process `parent` (its starter's os.getpid()) ends. Ctrl+C
    and SIGTERM are the parent's to answer: it ends its pool and cleans up, where a worker's
    own handler (a forked worker inherits the command's) would only print a traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    armed = _arm_death_signal()
    if os.getppid() != parent:  # it ended before the signal was armed
        os._exit(1)
    if not armed:
        threading.Thread(target=_watch, args=(parent,), name="parent-watch",
                         daemon=True).start()
