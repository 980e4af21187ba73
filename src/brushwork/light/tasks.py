"""light's per-face kernels, run here or on a Dask cluster through `brushwork.cluster`.

A pass calls a kernel over chunks of face groups. Its arguments are given with their roles
(`group(a)`: one entry per group, `sample(a)`: one per sample, `same(a)`: whole, `out_slots`,
`out_samples`, `rays`: what the kernel writes), so the same call runs locally on a chunk or,
on a cluster, on a chunk cut out of the arrays: the task gets its groups' entries and
samples (renumbered from 0) and the current values of its outputs, runs the kernel exactly
as the local run does (each face's sums in the same order, from the same values) and hands
the outputs back. So the lightmaps are the same bytes for any number of workers. Whole
arrays (the tree, the light table) go to every worker once per run.
"""

from __future__ import annotations

import hashlib

import numpy as np

from brushwork.cluster import Cluster

TASKS_PER_WORKER = 4   # per pass: the chunks are shuffled, so a few each even out

ORDER = ("order",)     # the chunk of groups to do
FIRST = ("first",)     # each group's first sample
COUNT = ("count",)     # each group's sample count


def group(a):
    return ("group", a)


def sample(a):
    return ("sample", a)


def same(a):
    return ("same", a)


def out_slots(a):
    """An output of shape (slots, samples, ...)."""
    return ("out1", a)


def out_samples(a):
    """An output of shape (samples, ...)."""
    return ("out0", a)


def rays(a):
    """A per-group count the kernel adds to."""
    return ("rays", a)


def local_args(part: np.ndarray, first: np.ndarray, count: np.ndarray, args: list) -> list:
    """The arguments of a local call on chunk `part`: the arrays themselves."""
    fixed = {"order": part, "first": first, "count": count}
    return [fixed[a[0]] if a[0] in fixed else a[1] for a in args]


def sample_index(first: np.ndarray, count: np.ndarray, part: np.ndarray) -> np.ndarray:
    """The samples of the groups in `part`, group after group."""
    c = count[part]
    if len(c) == 0 or c.sum() == 0:
        return np.zeros(0, np.int64)
    starts = np.repeat(first[part] - np.concatenate([[0], np.cumsum(c)[:-1]]), c)
    return (starts + np.arange(int(c.sum()))).astype(np.int64)


class RemoteLight:
    """The client side of one light run on a cluster."""

    def __init__(self, cluster: Cluster) -> None:
        self.cluster = cluster
        self.chunks = TASKS_PER_WORKER * max(1, cluster.workers)
        self.tasks = 0
        self._shared: dict[int, tuple] = {}

    def _share(self, value):
        """Whole arrays (and tuples of them) go to the workers once; scalars ride along."""
        if not isinstance(value, (np.ndarray, tuple)):
            return value
        stamp = _fingerprint(value)   # an array changed in place since is sent again
        held = self._shared.get(id(value))
        if held is None or held[0] is not value or held[1] != stamp:
            held = (value, stamp, self.cluster.share(value))  # value: keeps the id from reuse
            self._shared[id(value)] = held
        return held[2]

    def run(self, reporter, step: str, kernel, parts: list[np.ndarray], first: np.ndarray,
            count: np.ndarray, args: list) -> None:
        """`kernel(*args)` over `parts`, writing the outputs back as each task ends."""
        reporter.begin(step, total=len(parts))
        try:
            if not parts:
                return
            # whole arrays once; sample arrays too (a task takes its samples out on the worker)
            common = [("v", self._share(a[1])) if a[0] == "same" else
                      ("take", self._share(a[1])) if a[0] == "sample" and len(a[1]) else None
                      for a in args]
            tasks = []
            for part in parts:
                sel = sample_index(first, count, part)
                spec = []
                for role, held in zip(args, common):
                    spec.append(held if held is not None else _cut(role, part, sel, first,
                                                                   count))
                tasks.append((part, sel, spec))
            # the current values ride inside the tasks (the scheduler keeps them, so a task
            # whose worker died can be run again elsewhere)
            self.tasks += len(tasks)
            for part, sel, outputs in self.cluster.map(_kernel_task, tasks, (kernel.__name__,)):
                for i, value in outputs:
                    kind, target = args[i]
                    if kind == "out1":
                        target[:, sel] = value
                    elif kind == "out0":
                        target[sel] = value
                    else:
                        target[part] += value
                reporter.advance(1)
        finally:
            reporter.end()


def _cut(role: tuple, part: np.ndarray, sel: np.ndarray, first: np.ndarray,
         count: np.ndarray) -> tuple:
    kind = role[0]
    if kind == "order":
        return ("v", np.arange(len(part), dtype=np.int64))
    if kind == "count":
        return ("v", np.ascontiguousarray(count[part]))
    if kind == "first":
        c = count[part]
        return ("v", np.concatenate([[0], np.cumsum(c)[:-1]]).astype(np.int64))
    a = role[1]
    if kind == "group":
        return ("v", np.ascontiguousarray(a[part]))
    if kind == "sample":
        return ("v", np.ascontiguousarray(a[sel]) if len(a) else a)
    if kind in ("out1", "out0"):
        cut = np.ascontiguousarray(a[:, sel] if kind == "out1" else a[sel])
        if not cut.any():  # a pass into zeros (the first one) sends no values out
            return ("zeros", (cut.shape, cut.dtype.str))
        return ("out", cut)
    if kind == "rays":
        return ("out", np.zeros(len(part), a.dtype))
    raise ValueError(f"unknown argument role {kind}")


def _fingerprint(value) -> str:
    h = hashlib.blake2b(digest_size=16)
    for a in (value if isinstance(value, tuple) else (value,)):
        if isinstance(a, np.ndarray):
            h.update(str((a.shape, a.dtype.str)).encode())
            h.update(np.ascontiguousarray(a).view(np.uint8).reshape(-1).data)
        else:
            h.update(repr(a).encode())
    return h.hexdigest()


def _writable(value):
    """Arrays as the kernels were compiled for (received buffers can be read-only)."""
    if isinstance(value, np.ndarray):
        return value if value.flags.writeable else value.copy()
    if isinstance(value, tuple):
        return tuple(_writable(v) for v in value)
    return value


# ---------------------------------------------------------------------------------------
# worker side
def _kernel_task(name: str, part: np.ndarray, sel: np.ndarray, spec: list):
    from brushwork.light import kernels as K

    values = []
    for kind, v in spec:
        if kind == "take":
            values.append(np.ascontiguousarray(v[sel]))
        elif kind == "zeros":
            values.append(np.zeros(v[0], np.dtype(v[1])))
        else:
            values.append(_writable(v))
    getattr(K, name)(*values)
    outputs = [(i, values[i]) for i, (kind, _) in enumerate(spec) if kind in ("out", "zeros")]
    return part, sel, outputs
