"""Running vis's and light's chunks of work on a Dask cluster instead of the local pool.

`--cluster ADDRESS` names a running Dask scheduler (`tcp://host:8786`) or asks for a local
cluster of N worker processes (`local:N`). The stages stay in charge of what the chunks are
and of putting the results together: this module only ships the level's data to every
worker once (`share`), runs a list of tasks that refer to it (`map`), hands each result back
as it arrives (for the progress bar) and counts the workers that did something.

A task is a plain function of its arguments, so a task whose worker dies is simply run
again on another one: the result does not depend on where or how often it ran. Data that
`share` sent has no recipe Dask could rerun: when the only worker holding it dies (a worker
killed between receiving a scatter and passing it on), the scheduler cancels every task that
needs it. The values sent are therefore kept here while their handles live, sent again under
the same key, and the cancelled tasks resubmitted.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import threading
import time
import uuid
import weakref
from collections.abc import Callable, Iterator
from typing import Any, Self

from brushwork.errors import BrushworkError

# Worker-side objects built from shared data, kept between the tasks of one run.
_CACHE: dict[str, Any] = {}
_CACHE_LOCK = threading.Lock()

# tries of a scatter that a dying worker broke
SHARE_ATTEMPTS = 5
# times one task is resubmitted after the cluster cancelled it for lost shared data
RESUBMITS = 3


def add_argument(parser) -> None:
    """The `--cluster ADDRESS` option of vis, light and compile."""
    parser.add_argument("--cluster", default=None, metavar="ADDRESS",
                        help="run on a Dask cluster: a scheduler (tcp://HOST:8786) or "
                        "local:N for N local worker processes (needs brushwork[cluster])")


def parse_address(address: str) -> tuple[str, int | str]:
    """('local', N) or ('remote', 'tcp://host:port'); anything else is a usage error."""
    text = address.strip()
    if text.startswith("local:"):
        count = text[len("local:"):]
        if not count.isdigit() or int(count) < 1:
            raise BrushworkError(f"--cluster {address}: local:N needs a worker count of "
                                 "at least 1")
        return "local", int(count)
    if "://" in text and text.split("://", 1)[1]:
        return "remote", text
    raise BrushworkError(f"--cluster {address}: expected a scheduler address "
                         "(tcp://HOST:PORT) or local:N")


class Cluster:
    """A connection to a Dask scheduler (started here for `local:N`)."""

    def __init__(self, address: str, timeout: float = 20.0) -> None:
        kind, where = parse_address(address)
        try:
            import distributed
        except ImportError as exc:
            raise BrushworkError("--cluster needs Dask: pip install 'brushwork[cluster]'") \
                from exc
        self.address = address
        self._local = None
        try:
            if kind == "local":
                # one thread a worker (the kernels hold the interpreter lock) and one numba
                # thread, so N workers use N cores
                self._local = distributed.LocalCluster(
                    n_workers=int(where), threads_per_worker=1, processes=True,
                    dashboard_address=None, silence_logs=50,
                    # no dashboard; its health server on a free port, not on 8787
                    scheduler_kwargs={"dashboard": False, "dashboard_address": ":0"},
                    env={"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"})
                self.client = distributed.Client(self._local, timeout=timeout)
            else:
                self.client = distributed.Client(str(where), timeout=timeout)
        except (OSError, TimeoutError) as exc:
            self.close()
            raise BrushworkError(f"--cluster {address}: cannot reach the scheduler: "
                                 f"{exc}") from exc
        if self.workers == 0:
            try:
                self.client.wait_for_workers(1, timeout=timeout)
            except (OSError, TimeoutError) as exc:
                self.close()
                raise BrushworkError(f"--cluster {address}: the scheduler has no "
                                     "workers") from exc
        self.took_part: set[str] = set()
        # key -> (value, broadcast) of what `share` sent, while its handle lives
        self._sent: dict[str, tuple[Any, bool]] = {}

    @property
    def workers(self) -> int:
        try:
            info = self.client.scheduler_info(n_workers=-1)  # all of them, not the first few
        except TypeError:  # Dask before 2025 lists every worker anyway
            info = self.client.scheduler_info()
        return len(info.get("workers", {}))

    def token(self) -> str:
        """A fresh name for worker-side state of one run."""
        return uuid.uuid4().hex

    def share(self, value: Any, broadcast: bool = True):
        """Send `value` to every worker once (or, without `broadcast`, to one, and the others
        fetch it from there when a task needs it); tasks take the returned handle in its
        place.

        A worker that dies while the data is on its way makes the scatter fail with a
        closed connection; the scheduler drops the dead worker within moments, so the
        scatter is tried again, on the workers that are left, a few times before the run
        gives up."""
        handle = self._scatter(value, broadcast)
        # Dask scatters a list's or tuple's items one by one, each under its own key
        pairs = zip(handle, value) if type(value) in (list, tuple) else [(handle, value)]
        for one, item in pairs:
            self._sent[one.key] = (item, broadcast)
            weakref.finalize(one, self._sent.pop, one.key, None)
        return handle

    def _scatter(self, value: Any, broadcast: bool, key: str | None = None):
        """One scatter (under `key` when given), tried again while dying workers break it."""
        attempt = 1
        while True:
            try:
                if key is None:
                    return self.client.scatter(value, broadcast=broadcast, hash=False)
                return self.client.scatter({key: value}, broadcast=broadcast)[key]
            except (OSError, TimeoutError) as exc:  # CommClosedError is an OSError
                if attempt == SHARE_ATTEMPTS:
                    raise BrushworkError(f"--cluster {self.address}: could not send the "
                                         f"level's data to the workers: {exc}") from exc
            time.sleep(0.5 * attempt)
            attempt += 1
            if self.workers == 0:
                self.client.wait_for_workers(1, timeout=20.0)

    def _send_lost(self) -> None:
        """Send again, under their own keys, the shared values the cluster lost; the
        callers' handles then point at live data again."""
        lost = [key for key in list(self._sent)
                if (state := self.client.futures.get(key)) is not None
                and state.status != "finished"]
        for key in lost:
            value, broadcast = self._sent[key]
            self._scatter(value, broadcast, key=key)

    def map(self, fn: Callable, tasks: list[tuple], shared: tuple = ()) -> Iterator[Any]:
        """Run `fn(*shared, *task)` for every task; yield results as they complete.

        A worker that dies has its tasks run again elsewhere (Dask reschedules them); a task
        cancelled because shared data died with a worker is run again once that data is sent
        again; a task that fails for any other reason stops the run with its error."""
        import dask
        import distributed

        if not tasks:
            return
        run = uuid.uuid4().hex
        args = [(fn, *shared, *task) for task in tasks]

        def submit(indices: list[int], attempt: int) -> list:
            with dask.config.set({"distributed.admin.large-graph-warning-threshold": "1GB"}):
                return self.client.map(
                    _run_task, *zip(*(args[i] for i in indices)), pure=False,
                    key=[f"brushwork-{fn.__name__}-{run}-{i}-{attempt}" for i in indices])

        current = submit(list(range(len(tasks))), 0)
        index = {future.key: i for i, future in enumerate(current)}
        tries = [0] * len(tasks)
        pending = distributed.as_completed(current)
        try:
            for future in pending:
                i = index[future.key]
                if future is not current[i]:
                    continue  # an earlier submission of a task that was sent again
                try:
                    worker, result = future.result()
                except distributed.client.FutureCancelledError as exc:
                    if tries[i] == RESUBMITS:
                        raise BrushworkError(f"--cluster {self.address}: the cluster "
                                             "cancelled a task") from exc
                    self._send_lost()
                    again = [j for j, f in enumerate(current)
                             if f.status == "cancelled" and tries[j] < RESUBMITS]
                    for j, new in zip(again, submit(again, tries[i] + 1)):
                        tries[j] += 1
                        current[j] = new
                        index[new.key] = j
                        pending.add(new)
                    continue
                except Exception as exc:
                    if type(exc).__name__ == "KilledWorker":
                        raise BrushworkError(f"--cluster {self.address}: a task killed "
                                             "every worker it ran on") from exc
                    raise
                self.took_part.add(worker)
                yield result
        finally:
            left = [f for f in current if not f.done()]
            if left:
                self.client.cancel(left)

    def forget(self, token: str) -> None:
        """Drop a run's worker-side state."""
        with contextlib.suppress(OSError, TimeoutError):
            self.client.run(_forget, token)

    def close(self) -> None:
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        if self._local is not None:
            self._local.close()
            self._local = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _run_task(fn: Callable, *args) -> tuple[str, Any]:
    """Worker side: run one task and say where it ran."""
    try:
        from distributed import get_worker
        where = get_worker().address
    except (ImportError, ValueError):
        where = f"pid {os.getpid()}"
    return where, fn(*args)


def cached(token: str, build: Callable[[], Any]) -> Any:
    """Worker side: the object of run `token`, built on first use. Older runs are dropped."""
    with _CACHE_LOCK:
        obj = _CACHE.get(token)
        if obj is None:
            for old in list(itertools.islice(_CACHE, max(0, len(_CACHE) - 1))):
                del _CACHE[old]
            obj = build()
            _CACHE[token] = obj
        return obj


def _forget(token: str) -> None:
    with _CACHE_LOCK:
        _CACHE.pop(token, None)


def open_cluster(cluster: str | Cluster | None) -> tuple[Cluster | None, bool]:
    """(the cluster, whether the caller opened it and so must close it)."""
    if cluster is None or isinstance(cluster, Cluster):
        return cluster, False
    return Cluster(cluster), True
