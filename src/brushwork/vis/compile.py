"""The vis stage: each leaf's potentially visible set, from the portals the bsp stage wrote.

`brushwork vis LEVEL.bsp` reads LEVEL.prt beside it and fills the BSP's visibility lump.

1. Every portal of the .prt file gives two one-way portals, one out of each leaf it joins.
2. Fast vis ("might see"): from each one-way portal, flood through the portals that lie at
   least partly in front of it (with it behind them). With `--fast` that is the answer; it
   also bounds the full vis.
3. Full vis: from each portal, flow along every chain of portals beyond it, clipping each
   next portal by the planes that separate the source portal from the current pass portal
   (the antipenumbra), in both directions; a chain stops when nothing of it is left.
   Portals with the fewest "might see" leaves go first: a finished portal's set then bounds
   every chain that passes through it. (Level 4, which also clips the source by those
   planes, is tried on a portal whose chains run over a step budget; past it too, the
   portal keeps its "might see" set: still conservative, and reported.)
4. A leaf sees itself and the union of what its portals see. Rows are compressed as Quake
   engines read them (a zero byte is followed by a count of zero bytes) and identical rows
   share storage.

The flow runs in a pool of worker processes that share the portal rows through memory-mapped
files. They are forked when this process runs a single thread (quick: the compiled kernels
come along), else spawned (a fork copies no other thread, so forking from, say, a GUI's
worker thread could inherit a lock some other thread holds); a stopped run leaves a state file
beside the level (LEVEL.visstate) that the next run resumes from.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import multiprocessing
import os
import re
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from brushwork.cluster import add_argument as add_cluster_argument
from brushwork.cluster import parse_address
from brushwork.errors import BrushworkError, missing_file
from brushwork.formats.bspfile import Bsp, atomic_write, write_bsp
from brushwork.formats.prtfile import PortalFile, read_prt
from brushwork.geometry.bsputil import decode_row
from brushwork.geometry.check import Part, check_prt, load_checked
from brushwork.progress import Reporter, Summary
from brushwork.vis import kernels as K
from brushwork.vis.ambient import KINDS, ambient_levels
from brushwork.workers import die_with_parent

# A pool only pays off past this many one-way portals (its workers take a moment to start).
POOL_MIN_PORTALS = 600
STATE_VERSION = 1
SAVE_EVERY = 10.0  # seconds between state-file saves during the full vis
DEFAULT_LEVEL = 2
# Clipping the source by the separating planes too (level 3) costs more per test than it
# saves on most portals, but prunes the long chains of a few by far: on lq_e1m8 the 40
# dearest portals took 35 s at level 3 against 89 s at level 2, while the rest were cheaper
# at level 2. So by default a portal's flow starts at level 2 and turns to level 3 after
# this many steps (a function of the portal's own flow: the same at any thread count).
DEEP_AFTER = 30_000
NEVER = 1 << 62
# Steps (portals passed) one portal's flow may take before it falls back on its might-see
# row: about a second's work. Only lattices of tiny leaves (detail brushes compiled as
# structure) come near it.
STEP_BUDGET = 1_000_000
# Target checks (see kernels.portal_flow): at most this many per neighbour test. With
# level 2 turning to 3 (instructions in the kernels on a fixed sample of portals, against
# 1.5): lq_e3m6 2.5 -11.7 %, 3.5 -17.5 %; lq_e1m8 3.5 -10.8 %; lq_e3m4 3.5 +1.2 %. Earlier,
# at level 3, 0.5 (the C++ tool's default) had cost a fifth more than 1.5.
TARGET_RATIO = 3.5
# The full vis runs in waves over its order: the chains of wave x are bounded by the
# finished rows of waves before x - 1 only, never by rows that happen to be done at the
# time, so every thread or worker count (and a resumed run) gives the same rows; and wave x
# may start while wave x - 1 still runs, so no worker waits at the end of a wave (with one
# wave in flight those waits were 3-4 % of the wall time on lq_e1m8 and lq_e0m2). Short
# waves let more finished rows bound each flow (on lq_e3m4, waves of 64 portals instead of
# 8 waves in all took 3.8 M chain steps instead of 5.4 M), long ones give a slow portal in
# wave x - 1 more of wave x's work to run beside it: at 24, lqdm3 and lq_e0m2 take 0.4 %
# more steps than with 64 and one wave in flight.
WAVE_SIZE = 24


# ---------------------------------------------------------------------------------------
# the portal graph
@dataclass
class PortalGraph:
    """One-way portals as flat arrays (what the kernels take)."""

    num_nodes: int              # leaves, or clusters for a PRT2 file
    normals: np.ndarray         # (P, 3) plane normal, pointing into pleaf
    dists: np.ndarray           # (P,)
    pleaf: np.ndarray           # (P,) the leaf a portal leads into
    owner: np.ndarray           # (P,) the leaf a portal leads out of
    wpts: np.ndarray            # (sum of points, 3)
    wstart: np.ndarray          # (P,)
    wcount: np.ndarray          # (P,)
    origins: np.ndarray         # (P, 3) winding centres
    radii: np.ndarray           # (P,) bounding sphere radius around the centre
    leaf_first: np.ndarray      # (num_nodes + 1,) CSR over leaf_portals
    leaf_portals: np.ndarray    # one-way portals leading out of each leaf
    skipped: int = 0            # degenerate portals left out

    @property
    def num_portals(self) -> int:
        return int(self.normals.shape[0])

    @property
    def nwords(self) -> int:
        return max(1, (self.num_nodes + 63) // 64)


def build_graph(prt: PortalFile) -> PortalGraph:
    """Turn the file's two-sided portals into one-way portals with planes and bounds."""
    nodes = prt.num_nodes
    normals, dists, pleaf, owner, windings = [], [], [], [], []
    skipped = 0
    for a, b, w in prt.portals:
        w = np.asarray(w, dtype=np.float64)
        if a == b or len(w) < 3:
            skipped += 1
            continue
        if len(w) > K.MAXP - 4:
            raise BrushworkError(f"a portal between leaves {a} and {b} has {len(w)} points; "
                                 f"vis takes at most {K.MAXP - 4}")
        # Newell's normal: robust for nearly collinear first points; same orientation as
        # cross(p0 - p1, p2 - p1) for a convex winding.
        nxt = np.concatenate((w[1:], w[:1]))
        n = np.array([np.sum((w[:, 1] - nxt[:, 1]) * (w[:, 2] + nxt[:, 2])),
                      np.sum((w[:, 2] - nxt[:, 2]) * (w[:, 0] + nxt[:, 0])),
                      np.sum((w[:, 0] - nxt[:, 0]) * (w[:, 1] + nxt[:, 1]))])
        length = float(np.linalg.norm(n))
        if length < 1e-6:
            skipped += 1
            continue
        n = -n / length  # Newell's sum runs the other way round
        # cross(p0 - p1, p2 - p1) spelled out: np.cross costs more than the rest of the loop
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = w[0].tolist(), w[1].tolist(), w[2].tolist()
        ux, uy, uz = ax - bx, ay - by, az - bz
        vx, vy, vz = cx - bx, cy - by, cz - bz
        ref = np.array([uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx])
        if np.dot(ref, n) < 0 and np.linalg.norm(ref) > 1e-3:
            n = -n
        d = float(np.mean(w @ n))
        # in a's list, leading into b: the plane turned to face b
        normals.append(-n)
        dists.append(-d)
        pleaf.append(b)
        owner.append(a)
        windings.append(w)
        # in b's list, leading into a
        normals.append(n)
        dists.append(d)
        pleaf.append(a)
        owner.append(b)
        windings.append(w[::-1].copy())
    count = len(normals)
    wcount = np.array([len(w) for w in windings], dtype=np.int64)
    wstart = np.zeros(count, dtype=np.int64)
    if count:
        wstart[1:] = np.cumsum(wcount)[:-1]
    wpts = np.concatenate(windings) if windings else np.zeros((0, 3))
    origins = np.array([w.mean(axis=0) for w in windings]).reshape(-1, 3)
    radii = np.array([np.sqrt(((w - o) ** 2).sum(axis=1).max()) for w, o in
                      zip(windings, origins)], dtype=np.float64)
    owner_arr = np.array(owner, dtype=np.int64)
    order = np.argsort(owner_arr, kind="stable")
    leaf_first = np.zeros(nodes + 1, dtype=np.int64)
    np.add.at(leaf_first, owner_arr + 1, 1)
    leaf_first = np.cumsum(leaf_first)
    return PortalGraph(
        num_nodes=nodes,
        normals=np.array(normals, dtype=np.float64).reshape(-1, 3),
        dists=np.array(dists, dtype=np.float64),
        pleaf=np.array(pleaf, dtype=np.int64), owner=owner_arr,
        wpts=np.ascontiguousarray(wpts, dtype=np.float64), wstart=wstart, wcount=wcount,
        origins=origins, radii=radii, leaf_first=leaf_first,
        leaf_portals=order.astype(np.int64), skipped=skipped)


# ---------------------------------------------------------------------------------------
# computing the portal rows (in this process or in a worker)
class _Flow:
    """A process's view of the graph and the shared rows, plus its flow workspace."""

    def __init__(self, g: PortalGraph, mightsee: np.ndarray, bound: np.ndarray,
                 visbits: np.ndarray, status: np.ndarray, final: np.ndarray,
                 level: int, deep_after: int = NEVER) -> None:
        self.g = g
        self.mightsee = mightsee
        self.bound = bound      # the row that bounds a portal's own flow (see narrow)
        self.visbits = visbits
        self.status = status
        # final[x % 2]: the portals whose rows bound wave x's chains (waves before x - 1)
        self.final = final
        self.level = level
        self.deep_after = deep_after
        self.onstack = np.zeros(g.num_nodes + 1, np.uint8)
        self.vis = np.zeros(g.nwords, np.uint64)
        self.depth = 64
        self.ws = K.make_workspace(self.depth, g.nwords, g.pleaf, g.num_nodes)
        self.stats = np.zeros(8, np.int64)
        self.budget = STEP_BUDGET
        self.ratio = TARGET_RATIO

    def base(self, todo: np.ndarray) -> None:
        g = self.g
        K.base_vis(todo, g.normals, g.dists, g.origins, g.radii, g.pleaf, g.wpts, g.wstart,
                   g.wcount, g.leaf_first, g.leaf_portals, self.mightsee)

    def flow(self, p: int, parity: int = 0) -> int:
        """Fill portal p's row (and mark it done), bounded by the rows `final[parity]`
        marks; returns its leaf count, or -1 when it exceeded the step budget and got its
        might-see row instead."""
        g = self.g
        done = self.final[parity]  # changes only while no flow of this parity runs
        level = self.level
        while True:
            count = K.portal_flow(p, g.normals, g.dists, g.origins, g.radii, g.pleaf, g.wpts,
                                  g.wstart, g.wcount, g.leaf_first, g.leaf_portals,
                                  self.mightsee, self.bound, self.visbits, done, level,
                                  self.budget, self.deep_after, self.ratio, self.onstack,
                                  self.vis, *self.ws, self.stats)
            if count == -1:
                self.depth *= 2
                self.ws = K.make_workspace(self.depth, g.nwords, g.pleaf, g.num_nodes)
            elif count == -2 and level < 4:
                # too many chains: clipping the source too prunes them harder
                level = 4
            else:
                break
        if count == -2:
            self.visbits[p] = self.bound[p]
        else:
            self.visbits[p] = self.vis
        self.status[p] = 1
        return count if count >= 0 else -1


_WORKER: _Flow | None = None


def _worker_init(g: PortalGraph, folder: str, shape: tuple[int, int], level: int,
                 deep_after: int, parent: int) -> None:
    global _WORKER
    die_with_parent(parent)
    _WORKER = _Flow(g, *_open_shared(folder, shape, "r+"), level, deep_after)


def _worker_base(todo: np.ndarray) -> int:
    assert _WORKER is not None
    _WORKER.base(todo)
    return len(todo)


def _worker_flow(task: tuple[np.ndarray, int]) -> tuple[int, int]:
    assert _WORKER is not None
    todo, parity = task
    over = 0
    for p in todo:
        over += _WORKER.flow(int(p), parity) < 0
    return len(todo), over


SHARED_PREFIX = "brushwork-vis-"


def _shared_folder() -> str:
    """A new folder for the rows the pool's workers share, named for this process. A vis
    killed outright (SIGKILL runs no clean-up) leaves its folder behind, three rows of
    portals by portals, hundreds of MB on a big level; so each run first removes the folders
    of processes that are gone."""
    tmp = tempfile.gettempdir()
    try:
        entries = list(os.scandir(tmp))
    except OSError:
        entries = []
    for entry in entries:
        match = re.fullmatch(re.escape(SHARED_PREFIX) + r"(\d+)-\w+", entry.name)
        if match and entry.is_dir(follow_symlinks=False) and not _alive(int(match[1])):
            shutil.rmtree(entry.path, ignore_errors=True)
    return tempfile.mkdtemp(prefix=f"{SHARED_PREFIX}{os.getpid()}-")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:   # another user's process
        return True
    return True


def _open_shared(folder: str, shape: tuple[int, int], mode: str):
    P, W = shape
    rows = (max(P, 1), W)
    mightsee = np.memmap(os.path.join(folder, "mightsee"), np.uint64, mode, shape=rows)
    bound = np.memmap(os.path.join(folder, "bound"), np.uint64, mode, shape=rows)
    visbits = np.memmap(os.path.join(folder, "visbits"), np.uint64, mode, shape=rows)
    status = np.memmap(os.path.join(folder, "status"), np.uint8, mode, shape=(max(P, 1),))
    final = np.memmap(os.path.join(folder, "final"), np.uint8, mode, shape=(2, max(P, 1)))
    return mightsee, bound, visbits, status, final


def _start_method() -> str:
    """'fork' when nothing but this thread runs (fast, kernels inherited), else 'spawn'."""
    if threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods():
        return "fork"
    return "spawn"


def warm_up() -> None:
    """Compile (or load from the on-disk cache) every kernel on a tiny graph, so that
    pool workers find the cache filled instead of each compiling it."""
    square = np.array([[0, 0, 0], [0, 0, 8], [0, 8, 8], [0, 8, 0]], dtype=np.float64)
    prt = PortalFile(3, [(0, 1, square), (1, 2, square + [8, 0, 0])])
    g = build_graph(prt)
    P = g.num_portals
    rows = (np.zeros((P, g.nwords), np.uint64), np.zeros((P, g.nwords), np.uint64),
            np.zeros((P, g.nwords), np.uint64), np.zeros(P, np.uint8),
            np.zeros((2, P), np.uint8))
    f = _Flow(g, *rows, DEFAULT_LEVEL)
    f.base(np.arange(P, dtype=np.int64))
    f.bound[:] = f.mightsee
    narrow(g, np.arange(P, dtype=np.int64), f.mightsee, f.visbits, f.final[0])
    for p in range(P):
        f.flow(p)
    K.compress_rows(np.zeros((1, 1), np.uint8), np.zeros(4, np.uint8), np.zeros(2, np.int64))
    # a read-only row buffer, as every real caller passes (np.frombuffer of the lump), so
    # the warm-up compiles the signature the runs use
    decode_row(np.frombuffer(bytes(2), np.uint8), 0, np.zeros(1, np.uint8))


# ---------------------------------------------------------------------------------------
# the state file that lets a stopped run resume
def state_path(bsp_path: Path) -> Path:
    return bsp_path.with_suffix(".visstate")


def _state_key(prt_bytes: bytes, fast: bool, level: int, deep_after: int,
               num_leafs: int) -> str:
    h = hashlib.sha1(prt_bytes)
    h.update(f"|{STATE_VERSION}|{int(fast)}|{level}|{deep_after}|{num_leafs}".encode())
    return h.hexdigest()


def _save_state(path: Path, key: str, mightsee: np.ndarray, visbits: np.ndarray,
                status: np.ndarray) -> None:
    status = np.array(status)          # copy the status first: rows marked in it are final
    done = np.flatnonzero(status)
    buf = io.BytesIO()
    np.savez(buf, key=np.array(key), mightsee=np.asarray(mightsee), done=done,
             rows=np.asarray(visbits)[done])
    atomic_write(path, buf.getvalue())


def _load_state(path: Path, key: str, shape: tuple[int, int]):
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            mightsee = z["mightsee"]
            done = z["done"]
            rows = z["rows"]
    except (OSError, ValueError, KeyError):
        return None
    if mightsee.shape != shape or rows.shape != (len(done), shape[1]):
        return None
    return mightsee, done, rows


# ---------------------------------------------------------------------------------------
# result rows, compression
def leaf_rows(g: PortalGraph, portal_rows: np.ndarray) -> np.ndarray:
    """(num_nodes, nwords) rows: each leaf sees itself and whatever its portals see."""
    rows = np.zeros((g.num_nodes, g.nwords), np.uint64)
    if g.num_portals:
        starts = g.leaf_first[:-1]
        has = g.leaf_first[1:] > starts
        rows[has] = np.bitwise_or.reduceat(portal_rows[g.leaf_portals], starts[has], axis=0)
    idx = np.arange(g.num_nodes)
    rows[idx, idx >> 6] |= np.uint64(1) << (idx & 63).astype(np.uint64)
    return rows


def clusters_over_leaves(rows: np.ndarray, leaf_clusters: np.ndarray,
                         num_leafs: int) -> np.ndarray:
    """Cluster rows over the leaves: row c marks every leaf of every cluster c sees (a leaf's
    row is its cluster's). One row per cluster, not per leaf: the leaves of a cluster share
    it, so a (leaves x leaves) table is never built."""
    nc = rows.shape[0]
    bits = np.unpackbits(rows.view(np.uint8), axis=1, bitorder="little")[:, :nc].astype(bool)
    packed = np.packbits(bits[:, leaf_clusters], axis=1, bitorder="little")  # (clusters, leaves)
    nwords = max(1, (num_leafs + 63) // 64)
    out = np.zeros((nc, nwords * 8), np.uint8)
    out[:, :packed.shape[1]] = packed
    return out.view(np.uint64)


def compress_pvs(rows: np.ndarray, num_leafs: int,
                 row_of: np.ndarray | None = None) -> tuple[bytes, np.ndarray]:
    """Compress (n, nwords) bit rows; leaf i's row is rows[row_of[i]] (default: rows[i]), and
    identical rows share storage. Returns the lump and each leaf's offset into it."""
    rowbytes = (num_leafs + 7) // 8
    raw = np.ascontiguousarray(rows.view(np.uint8)[:, :rowbytes])
    if row_of is None:
        row_of = np.arange(len(raw))
    if len(row_of) == 0:
        return b"", np.zeros(0, np.int64)
    out = np.zeros(raw.size * 2 + len(raw) + 16, np.uint8)
    offsets = np.zeros(len(raw) + 1, np.int64)
    K.compress_rows(raw, out, offsets)
    chunks = [out[offsets[i]:offsets[i + 1]].tobytes() for i in range(len(raw))]
    seen: dict[bytes, int] = {}
    lump = bytearray()
    result = np.zeros(len(row_of), np.int64)
    for i, r in enumerate(row_of.tolist()):
        chunk = chunks[r]
        ofs = seen.get(chunk)
        if ofs is None:
            ofs = len(lump)
            seen[chunk] = ofs
            lump += chunk
        result[i] = ofs
    return bytes(lump), result


# ---------------------------------------------------------------------------------------
@dataclass
class VisResult:
    """What a vis run made, with the figures of its summary."""

    bsp_path: Path
    leafs: int
    portals: int
    fast: bool
    average_fast: float             # mean visible leaves per leaf, fast vis
    average_full: float | None      # mean visible leaves per leaf, full vis (None: --fast)
    compressed_bytes: int
    seconds: float
    resumed_portals: int = 0
    over_budget: int = 0
    summary: Summary = field(default_factory=lambda: Summary("vis"))


def narrow(g: PortalGraph, portals: np.ndarray, mightsee: np.ndarray, visbits: np.ndarray,
           final: np.ndarray) -> np.ndarray:
    """The might-see rows of `portals` less the leaves that cannot see back into each
    portal's own leaf, as the rows of the finished waves (`final`) tell: the row each of
    those portals' flows starts from. A function of the finished rows only, so of the wave,
    never of the thread or worker count."""
    out = np.empty((len(portals), g.nwords), np.uint64)
    seen = np.empty((g.num_nodes, g.nwords), np.uint64)
    K.narrow_rows(np.ascontiguousarray(portals, np.int64), g.owner, g.leaf_first,
                  g.leaf_portals, np.ascontiguousarray(mightsee), np.asarray(visbits),
                  np.asarray(final), seen, out)
    return out


def waves(count: int) -> np.ndarray:
    """Bounds of the waves over `count` portals in flow order (a function of the count only)."""
    n = max(1, count // WAVE_SIZE)
    return np.linspace(0, count, n + 1).round().astype(np.int64)


def _chunks(order: np.ndarray, size: int) -> list[np.ndarray]:
    return [order[i:i + size] for i in range(0, len(order), size)]


def _average(rows: np.ndarray, num_leafs: int, row_of: np.ndarray | None = None) -> float:
    if num_leafs == 0:
        return 0.0
    counts = np.bitwise_count(rows).sum(axis=1)
    return float((counts if row_of is None else counts[row_of]).sum()) / num_leafs


def vis_bsp(bsp_path: str | os.PathLike, *, fast: bool = False, threads: int | None = None,
            reporter: Reporter | None = None, resume: bool = True,
            level: int | None = None, ambient_off: frozenset[str] = frozenset(),
            cluster=None) -> VisResult:
    """Compute the PVS of a compiled level from its portal file and write it into the BSP,
    with the leaves' ambient sound levels (the kinds in `ambient_off` left silent; a
    worldspawn `_noambient 1` silences all).

    `cluster`: a Dask scheduler address, `local:N` or an open `brushwork.cluster.Cluster`
    to run the chunks on instead of the local pool."""
    t0 = time.perf_counter()
    if isinstance(cluster, str):
        parse_address(cluster)  # a bad address fails before any work
    reporter = reporter or Reporter()
    bsp_path = Path(bsp_path)
    prt_path = bsp_path.with_suffix(".prt")
    reporter.begin("read", 3)  # the level, its portal file, the portal graph
    bsp, prt_bytes, prt = read_inputs(bsp_path, reporter.warning, reporter.advance)
    visleafs = int(bsp.models[0]["visleafs"])
    try:
        g = build_graph(prt)
    except BrushworkError as exc:   # a portal vis cannot take: say which file holds it
        raise BrushworkError(exc.message, exc.path or str(prt_path)) from None
    reporter.advance()
    reporter.end()
    if g.skipped:
        reporter.warning(f"{g.skipped} degenerate portals left out")

    P, W = g.num_portals, g.nwords
    threads = max(1, threads if threads is not None else (os.cpu_count() or 1))
    use_pool = threads > 1 and P >= POOL_MIN_PORTALS and cluster is None
    deep_after = NEVER   # a level asked for is kept throughout
    if level is None:
        level, deep_after = DEFAULT_LEVEL, DEEP_AFTER
    key = _state_key(prt_bytes, fast, level, deep_after, visleafs)
    spath = state_path(bsp_path)
    saved = None
    if resume and not fast and spath.exists():
        saved = _load_state(spath, key, (P, W))
    elif not resume and spath.exists():
        spath.unlink()

    folder = _shared_folder() if use_pool else None
    pool = None
    resumed = 0
    over_budget = 0
    remote = None
    opened = False
    try:
        if cluster is not None:
            from brushwork.cluster import open_cluster
            from brushwork.vis.tasks import RemoteFlow

            cluster, opened = open_cluster(cluster)
            remote = RemoteFlow(cluster, g, level, deep_after)
        if folder is not None:
            for name, size in (("mightsee", max(P, 1) * W * 8), ("bound", max(P, 1) * W * 8),
                               ("visbits", max(P, 1) * W * 8), ("status", max(P, 1)),
                               ("final", 2 * max(P, 1))):
                with open(os.path.join(folder, name), "wb") as fh:
                    fh.truncate(size)
            mightsee, bound, visbits, status, final = _open_shared(folder, (P, W), "r+")
        else:
            mightsee = np.zeros((P, W), np.uint64)
            bound = np.zeros((P, W), np.uint64)
            visbits = np.zeros((P, W), np.uint64)
            status = np.zeros(P, np.uint8)
            final = np.zeros((2, P), np.uint8)
        local = _Flow(g, mightsee, bound, visbits, status, final, level, deep_after)
        if use_pool:
            warm_up()
            ctx = multiprocessing.get_context(_start_method())
            pool = ctx.Pool(threads, initializer=_worker_init,
                            initargs=(g, folder, (P, W), level, deep_after, os.getpid()))

        # fast vis --------------------------------------------------------------------
        if saved is not None:
            mightsee[:] = saved[0]
        else:
            reporter.begin("might see", P)
            order = np.arange(P, dtype=np.int64)
            size = max(1, min(256, P // (threads * 8) if use_pool else 64))
            if remote is not None:
                for n in remote.base(order, mightsee):
                    reporter.advance(n)
            elif pool is not None:
                for n in pool.imap_unordered(_worker_base, _chunks(order, size)):
                    reporter.advance(n)
            else:
                for chunk in _chunks(order, size):
                    local.base(chunk)
                    reporter.advance(len(chunk))
            reporter.end()
        mightsee_np = np.array(mightsee)
        fast_rows = leaf_rows(g, mightsee_np)
        if remote is not None and not fast:
            remote.set_mightsee(mightsee_np)

        # full vis --------------------------------------------------------------------
        full_rows = None
        if not fast:
            counts = np.bitwise_count(mightsee_np).sum(axis=1)
            order = np.argsort(counts, kind="stable").astype(np.int64)
            if saved is not None:
                done = saved[1]
                visbits[done] = saved[2]
                status[done] = 1
                resumed = len(done)
            reporter.begin("full vis", P)
            if resumed:
                reporter.advance(resumed)
            last_save = time.perf_counter()
            over_budget = 0
            bounds = waves(len(order))
            # a few portals a task: one a task cost the main process 1.4 s of CPU (pickling,
            # the pool's threads waking) on lq_e3m4's 7,014 portals, beside the 2 workers
            size = max(1, WAVE_SIZE // (2 * threads))
            running: dict[int, object] = {}

            def start(w: int) -> None:
                """Wave w's bound rows and flows, once the waves before w - 1 are done."""
                parity = w % 2
                final[parity, order[:bounds[max(w - 1, 0)]]] = 1
                wave = order[bounds[w]:bounds[w + 1]]
                todo = wave[status[wave] == 0]
                if not len(todo):
                    running[w] = ()
                    return
                bound[todo] = narrow(g, todo, mightsee_np, visbits, final[parity])
                if remote is not None:
                    running[w] = remote.flow(todo, visbits, status, bound[todo], w - 1)
                elif pool is not None:
                    running[w] = pool.imap(_worker_flow,
                                           [(c, parity) for c in _chunks(todo, size)])
                else:
                    running[w] = ((1, local.flow(int(p), parity) < 0) for p in todo)

            try:
                count = len(bounds) - 1
                for w in range(count + 2):
                    if w >= 2:  # wave w - 2 finished: wave w may start
                        for n, over in running.pop(w - 2):
                            over_budget += over
                            reporter.advance(n)
                            if time.perf_counter() - last_save > SAVE_EVERY:
                                _save_state(spath, key, mightsee, visbits, status)
                                last_save = time.perf_counter()
                        if remote is not None:
                            wave = order[bounds[w - 2]:bounds[w - 1]]
                            remote.wave_done(wave, visbits[wave])
                    if w < count:
                        start(w)
            except BaseException:
                if pool is not None:
                    pool.terminate()
                    pool.join()
                    pool = None
                if P:
                    _save_state(spath, key, mightsee, visbits, status)
                raise
            reporter.end()
            full_rows = leaf_rows(g, np.array(visbits))
            if over_budget:
                reporter.warning(f"{over_budget} portals had more chains of portals beyond "
                                 "them than the step budget: they keep their rough "
                                 "(might see) sets. Lattices of tiny leaves do that; make "
                                 "such brushes detail.")
    finally:
        if pool is not None:
            pool.close()
            pool.join()
        if remote is not None:
            remote.close()
            workers = len(cluster.took_part)
            if opened:
                cluster.close()
        if folder is not None:
            del local
            mightsee = visbits = status = None
            shutil.rmtree(folder, ignore_errors=True)

    # leaf rows, compression, the BSP ----------------------------------------------------
    reporter.begin("write", 3)  # the rows compressed, the ambient sounds, the file
    final = full_rows if full_rows is not None else fast_rows
    row_of = None
    if prt.num_clusters is not None:
        assert prt.leaf_clusters is not None
        row_of = np.asarray(prt.leaf_clusters, dtype=np.int64)
        fast_leaf = clusters_over_leaves(fast_rows, row_of, visleafs)
        final_leaf = clusters_over_leaves(final, row_of, visleafs)
    else:
        fast_leaf, final_leaf = fast_rows, final
    lump, offsets = compress_pvs(final_leaf, visleafs, row_of)
    _store(bsp, lump, offsets, visleafs)
    reporter.advance()
    ents = bsp.entity_list()
    if ents and ents[0].get("_noambient", "0").strip() == "1":
        ambient_off = frozenset(KINDS)
    leaves = bsp.leaves.copy()
    leaves["ambient"] = ambient_levels(bsp, ambient_off)
    bsp.leaves = leaves
    reporter.advance()
    write_bsp(bsp_path, bsp)
    if spath.exists():
        spath.unlink()
    reporter.advance()
    reporter.end()

    avg_fast = _average(fast_leaf, visleafs, row_of)
    avg_full = _average(final_leaf, visleafs, row_of) if full_rows is not None else None
    seconds = time.perf_counter() - t0
    summary = Summary(f"vis {bsp_path.name}")
    summary.add("leaves", visleafs)
    if prt.num_clusters is not None:
        summary.add("clusters", prt.num_clusters)
    summary.add("portals", len(prt.portals))
    summary.add("visible leaves, fast", _share(avg_fast, visleafs))
    if avg_full is not None:
        summary.add("visible leaves, full", _share(avg_full, visleafs))
    if resumed:
        summary.add("portals resumed", resumed)
    if over_budget:
        summary.add("portals over the step budget", over_budget)
    summary.add("compressed size", f"{len(lump):,} bytes")
    summary.add("leaves with water / sky sound",
                f"{int((leaves['ambient'][:, 0] > 0).sum())} / "
                f"{int((leaves['ambient'][:, 1] > 0).sum())}")
    if remote is not None:
        summary.add("cluster workers", workers)
        summary.add("cluster tasks", remote.tasks)
    else:
        summary.add("threads", threads if use_pool else 1)
    summary.add("time", f"{seconds:.2f} s")
    return VisResult(bsp_path=bsp_path, leafs=visleafs, portals=len(prt.portals), fast=fast,
                     average_fast=avg_fast, average_full=avg_full, compressed_bytes=len(lump),
                     seconds=seconds, resumed_portals=resumed, over_budget=over_budget,
                     summary=summary)


def _share(avg: float, n: int) -> str:
    pct = 100.0 * avg / n if n else 0.0
    return f"{avg:.1f} ({pct:.1f}%)"


def _store(bsp: Bsp, lump: bytes, offsets: np.ndarray, visleafs: int) -> None:
    bsp.visibility = lump
    leaves = bsp.leaves.copy()
    leaves["visofs"][0] = -1
    leaves["visofs"][1:visleafs + 1] = offsets
    bsp.leaves = leaves


# ---------------------------------------------------------------------------------------
# command line
def add_options(parser) -> None:
    """vis's options (also taken by `brushwork compile`), in ericw-tools' spelling too."""
    parser.add_argument("-fast", "--fast", action="store_true",
                        help="only the rough 'might see' sets (quick, larger PVS)")
    parser.add_argument("-level", "--level", type=int, default=None, choices=range(5),
                        metavar="N", help="how hard the full vis tests each chain of "
                        "portals, 0 to 4 (default: 2, turning to 3 for a portal whose "
                        "chains run long)")
    parser.add_argument("-nostate", "--no-resume", dest="no_resume", action="store_true",
                        help="start afresh even when a stopped run left a state file")
    parser.add_argument("-noambient", "--noambient", action="store_true",
                        help="no ambient sounds (water, sky, slime, lava) in the leaves")
    for kind in KINDS:
        parser.add_argument(f"-noambient{kind}", f"--noambient{kind}", action="store_true",
                            help=f"no {kind} ambient sound")


def ambient_off_from(args: argparse.Namespace) -> frozenset[str]:
    """The ambient sounds the options silence."""
    if getattr(args, "noambient", False):
        return frozenset(KINDS)
    return frozenset(k for k in KINDS if getattr(args, f"noambient{k}", False))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bsp", type=Path, help="the compiled level (LEVEL.bsp, with "
                        "LEVEL.prt beside it; the .bsp may be left out)")
    add_options(parser)
    parser.add_argument("-threads", "--threads", type=int, default=None, metavar="N",
                        help="worker processes (default: every core)")
    add_cluster_argument(parser)


def read_inputs(bsp_path: Path, warn=None, done=lambda: None) -> tuple[Bsp, bytes, PortalFile]:
    """The level and its portal file, both validated before anything uses them (the kernels
    trust every index); `done` is called after each of the two."""
    prt_path = bsp_path.with_suffix(".prt")
    bsp = load_checked(bsp_path, ignore=(Part.VISIBILITY,), lit=True, warn=warn)
    done()
    if not prt_path.exists():
        raise missing_file(prt_path, "the bsp stage writes the portal file beside the level; "
                                     "a leaked level has none")
    prt_bytes = prt_path.read_bytes()
    prt = read_prt(prt_path)
    problems = check_prt(prt, bsp)
    if problems:
        raise BrushworkError(str(problems[0]), str(prt_path))
    done()
    return bsp, prt_bytes, prt


def precheck(args: argparse.Namespace) -> None:
    """The level and its portal file checked as `vis_bsp` checks them, before the kernels
    are compiled for it (a bad file's error must not wait for the compile)."""
    read_inputs(Path(args.bsp))


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    if args.threads is not None and args.threads < 1:
        raise BrushworkError("--threads must be at least 1")
    result = vis_bsp(args.bsp, fast=args.fast, threads=args.threads, reporter=reporter,
                     resume=not args.no_resume, level=args.level,
                     ambient_off=ambient_off_from(args), cluster=args.cluster)
    show = getattr(reporter, "summary", None)
    if callable(show):
        show(result.summary)
    reporter.info(f"wrote {result.bsp_path}")
    return 0
