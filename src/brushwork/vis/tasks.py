"""vis on a Dask cluster: the same might-see and flow kernels, fed through `brushwork.cluster`.

The portal graph and the might-see rows go to every worker once. The full vis runs in the
same waves as the local pool (see `compile.waves`): a flow in wave k is bounded by the rows of
waves before k - 1 and by nothing else, so each task is a function of its arguments alone and
a task rerun after a worker died gives the same rows. When a wave is complete its rows are
shared with the workers (once per wave, not per task) for the waves after it.
"""

from __future__ import annotations

import threading

import numpy as np

from brushwork.cluster import Cluster, cached

# tasks per worker in a pass (or a wave): enough to even out the tail, few enough that the
# scheduler's cost per task (a few milliseconds) stays small
TASKS_PER_WORKER = 2


class RemoteFlow:
    """The client side of one vis run on a cluster."""

    def __init__(self, cluster: Cluster, g, level: int, deep_after: int) -> None:
        self.cluster = cluster
        self.token = cluster.token()
        self.level = level
        self.deep_after = deep_after
        self.g = cluster.share(g)
        self.mightsee = None
        self.waves: list = []          # shared (portals, rows) of each finished wave
        self.tasks = 0
        self.workers = max(1, cluster.workers)

    def _split(self, todo: np.ndarray) -> list[np.ndarray]:
        """Strided chunks: todo is sorted by cost, so each chunk gets a fair mix."""
        n = max(1, min(len(todo), TASKS_PER_WORKER * self.workers))
        return [todo[i::n] for i in range(n)]

    def base(self, order: np.ndarray, mightsee: np.ndarray):
        """Fill the might-see rows of `order`; yield the count of each finished task."""
        parts = self._split(order)
        self.tasks += len(parts)
        for part, rows in self.cluster.map(_base_task, [(p,) for p in parts],
                                           (self.token, self.g)):
            mightsee[part] = rows
            yield len(part)

    def set_mightsee(self, mightsee: np.ndarray) -> None:
        self.mightsee = self.cluster.share(np.ascontiguousarray(mightsee))

    def flow(self, todo: np.ndarray, visbits: np.ndarray, status: np.ndarray,
             bound: np.ndarray, upto: int):
        """Flow the portals of one wave into `visbits` (marking `status`, which the state
        file saves), each from its row of `bound`, bounded by the rows of the waves before
        `upto`; yield (portals done, portals over the step budget) per task."""
        n = max(1, min(len(todo), TASKS_PER_WORKER * self.workers))
        parts = [(todo[i::n], bound[i::n]) for i in range(n)]
        waves = list(self.waves[:max(upto, 0)])
        assert len(waves) == max(upto, 0), "a wave that bounds this one is not done"
        return self._flow(parts, waves, visbits, status)

    def _flow(self, parts: list, waves: list, visbits: np.ndarray, status: np.ndarray):
        self.tasks += len(parts)
        for part, rows, over in self.cluster.map(
                _flow_task, parts,
                (self.token, self.g, self.mightsee, self.level, self.deep_after, waves)):
            visbits[part] = rows
            status[part] = 1
            yield len(part), over

    def wave_done(self, portals: np.ndarray, rows: np.ndarray) -> None:
        # to every worker: a copy on one only would be lost with it, and no task can remake it
        self.waves.append(self.cluster.share((len(self.waves), np.array(portals),
                                              np.array(rows))))

    def close(self) -> None:
        self.cluster.forget(self.token)
        self.cluster.forget(self.token + "-base")


# ---------------------------------------------------------------------------------------
# worker side
class _State:
    def __init__(self, g, mightsee: np.ndarray, level: int, deep_after: int) -> None:
        from brushwork.vis.compile import _Flow

        P, W = g.num_portals, g.nwords
        self.final = np.zeros((1, max(P, 1)), np.uint8)
        self.flow = _Flow(g, mightsee, mightsee.copy(), np.zeros((max(P, 1), W), np.uint64),
                          np.zeros(max(P, 1), np.uint8), self.final, level, deep_after)
        self.applied: set[int] = set()
        self.lock = threading.Lock()


def _base_task(token: str, g, portals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from brushwork.vis import kernels as K

    portals = np.array(portals, np.int64)  # writable, as the kernel was compiled for
    buf, lock = cached(token + "-base", lambda: (
        np.zeros((max(g.num_portals, 1), g.nwords), np.uint64), threading.Lock()))
    with lock:
        K.base_vis(portals, g.normals, g.dists, g.origins, g.radii, g.pleaf, g.wpts, g.wstart,
                   g.wcount, g.leaf_first, g.leaf_portals, buf)
        return portals, buf[portals].copy()


def _flow_task(token: str, g, mightsee: np.ndarray, level: int, deep_after: int, waves: list,
               portals: np.ndarray, bound: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    portals = np.array(portals, np.int64)
    state = cached(token, lambda: _State(g, mightsee, level, deep_after))
    with state.lock:
        f = state.flow
        for index, done, rows in waves:
            if index not in state.applied:
                f.visbits[done] = rows
                state.applied.add(index)
        # exactly the waves this task was given bound its chains
        state.final[:] = 0
        for _, done, _ in waves:
            state.final[0, done] = 1
        f.bound[portals] = bound
        over = 0
        for p in portals:
            over += f.flow(int(p)) < 0
        return portals, f.visbits[portals].copy(), over
