"""Clip hulls: the trees Quake engines move boxes through (hull 1 for the player, hull 2 for
large monsters).

A box of half-size `h` touches a brush exactly when its centre is inside the brush grown
by the box. Growing a convex brush by a box is moving each of its planes out by the box's
reach along the normal, after adding *bevel* planes: the axial planes at the brush's bounds
and the planes through each edge that lean along an axis. Without the bevels a grown
wedge would stick out past its corners and boxes would snag on air. The grown brushes then
go through the same tree, portal and flood stages as the drawing hull, with every leaf
solid or empty.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, wait
from dataclasses import dataclass

import numpy as np

from brushwork.bsp.brushes import Brush, PlaneTable, Side
from brushwork.bsp.outside import ON_PLANE, occupant_points
from brushwork.bsp.portals import portal_tables
from brushwork.bsp.tree import (
    _N_BACK,
    _N_CONTENTS,
    _N_DETAIL,
    _N_FRONT,
    _N_PLANE,
    _minus_ones,
    grow,
)
from brushwork.formats import contents as C
from brushwork.geometry.winding import brush_windings, split_sides
from brushwork.jit import njit
from brushwork.progress import Reporter
from brushwork.workers import die_with_parent

HULLS = {
    1: (np.array([-16.0, -16.0, -24.0]), np.array([16.0, 16.0, 32.0])),
    2: (np.array([-32.0, -32.0, -24.0]), np.array([32.0, 32.0, 64.0])),
}
BEVEL_EPSILON = 0.1


def _blocks(brush: Brush) -> bool:
    """Solid, sky and clip brushes stop a moving box; liquids and hints do not."""
    return brush.contents in (C.SOLID, C.SKY) and not brush.hint


def bevel_planes(brush: Brush, planes: PlaneTable) -> tuple[np.ndarray, np.ndarray]:
    """The brush's planes plus the bevels that make its growth by a box exact:
    (normals (k, 3), dists (k,))."""
    normals = [planes.normal(s.planenum) for s in brush.sides]
    dists = [planes.dist(s.planenum) for s in brush.sides]
    have = np.array(normals)
    # axial planes at the bounds
    for axis in range(3):
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            if (np.abs(have - n).max(axis=1) < 1e-6).any():
                continue
            normals.append(n)
            dists.append(float(brush.maxs[axis]) if sign > 0 else -float(brush.mins[axis]))
    # edge bevels: planes through an edge, along an axis, with the whole brush behind them
    starts = np.concatenate([s.winding for s in brush.sides])
    ends = np.concatenate([w for s in brush.sides for w in (s.winding[1:], s.winding[:1])])
    edge = ends - starts
    length = np.linalg.norm(edge, axis=1)
    keep = length >= 0.5
    starts, edge = starts[keep], edge[keep] / length[keep, None]
    keep = np.abs(edge).max(axis=1) <= 1 - 1e-6   # axial edges: the axial planes do it
    starts, edge = starts[keep], edge[keep]
    if len(edge):
        axes = np.concatenate([np.eye(3), -np.eye(3)])
        cand = np.cross(edge[:, None, :], axes[None, :, :]).reshape(-1, 3)
        points = np.repeat(starts, 6, axis=0)
        ln = np.linalg.norm(cand, axis=1)
        ok = ln >= 0.5
        cand, points = cand[ok] / ln[ok, None], points[ok]
        d = (cand * points).sum(axis=1)
        allv = np.concatenate([s.winding for s in brush.sides])
        behind = (allv @ cand.T - d).max(axis=0) <= BEVEL_EPSILON
        cand, d = cand[behind], d[behind]
        for n, dist in zip(cand, d):
            known = np.array(normals)
            if (np.abs(known - n).max(axis=1) < 1e-4).any():
                continue
            normals.append(n)
            dists.append(float(dist))
    return np.array(normals), np.array(dists)


def expand_brush(brush: Brush, planes: PlaneTable, mins: np.ndarray,
                 maxs: np.ndarray) -> Brush | None:
    """The brush grown by the box (mins, maxs): the space where the box's origin touches it."""
    normals, dists = bevel_planes(brush, planes)
    # the box's origin touches the plane when the box's lowest corner along the normal does
    reach = -np.where(normals > 0, normals * mins, normals * maxs).sum(axis=1)
    dists = dists + reach
    points, counts = brush_windings(normals, dists, 0.01)
    if (counts >= 3).sum() < 4:
        return None
    sides = [Side(planenum=planes.find(n, d), texinfo=0, winding=w, kind="solid",
                  visible=False)
             for n, d, w in zip(normals, dists, split_sides(points, counts)) if len(w) >= 3]
    return Brush(sides=sides, contents=C.SOLID, mins=points.min(axis=0),
                 maxs=points.max(axis=0), entity=brush.entity, number=brush.number)


@dataclass
class HullData:
    """A clip hull as plain arrays: node k splits on the plane (normals[k], dists[k]);
    children[k] are node numbers (>= 0) or contents (< 0: solid or empty)."""

    normals: np.ndarray
    dists: np.ndarray
    children: np.ndarray


def build_hull(brushes: list[Brush], planes: PlaneTable, hull: int, entities=None,
               reporter: Reporter | None = None) -> HullData:
    """Hull `hull` (1 or 2) of one model's brushes.

    With `entities` (the world), the hull is flooded from the point entities and the
    outside filled, as for the drawing hull; a leak there only costs clip nodes. Nothing
    but the tree's shape reaches the file, so it all runs on the kernels' tables.
    """
    reporter = reporter or Reporter()
    mins, maxs = HULLS[hull]
    grown = [g for b in brushes if _blocks(b)
             for g in [expand_brush(b, planes, mins, maxs)] if g is not None]
    total = sum(len(b.sides) for b in grown)
    reporter.begin(f"hull {hull}", total)
    tree = grow(grown, planes, include_clip=True)
    reporter.advance(total)
    reporter.end()
    # only the node rows and the box are used from here: the grown brushes and the other
    # tables go before the portal kernel makes its own
    rows, tree_mins, tree_maxs = tree.nodes, tree.mins, tree.maxs
    any_grown = bool(grown)
    tree = grown = None
    ends = np.zeros((0, 2), np.int64)
    occupied: list[int] = []
    if entities is not None and any_grown:
        reporter.begin(f"hull {hull} portals", len(rows))
        ports = portal_tables(planes, rows, tree_mins, tree_maxs)[0]
        ends = np.ascontiguousarray(ports[:, 1:3])
        reporter.advance(len(rows))
        reporter.end()
        occupied = [_occupant_leaf(rows, 0, origin, planes)
                    for _ei, origin in occupant_points(entities)]
        occupied = [k for k in occupied if not _opaque(rows[k])]
    pn, children = seal_hull(rows, ends, np.array(occupied, np.int64), bool(occupied))
    if not len(pn):
        c = C.SOLID if rows[0, _N_CONTENTS] in (C.SOLID, C.SKY) else C.EMPTY
        return HullData(np.array([[0.0, 0.0, 1.0]]), np.zeros(1), np.array([[c, c]]))
    return HullData(planes.normal_array[pn], np.array(planes.dists)[pn], children)


def _opaque(row) -> bool:
    """Node.opaque, for a row of the tree kernel's node table."""
    c = row[_N_CONTENTS]
    return bool(row[_N_PLANE] < 0 and ((c == C.SOLID and not row[_N_DETAIL]) or c == C.SKY))


def _occupant_leaf(rows, node: int, point: np.ndarray, planes: PlaneTable) -> int:
    """outside.occupant_leaf on the node table, a point on a plane taking the open side
    (a player start on a hull's floor)."""
    while rows[node, _N_PLANE] >= 0:
        pn = int(rows[node, _N_PLANE])
        d = float(planes.normal(pn) @ point) - planes.dist(pn)
        if d > ON_PLANE:
            node = int(rows[node, _N_FRONT])
        elif d < -ON_PLANE:
            node = int(rows[node, _N_BACK])
        else:
            front = _occupant_leaf(rows, int(rows[node, _N_FRONT]), point, planes)
            back = _occupant_leaf(rows, int(rows[node, _N_BACK]), point, planes)
            return back if _opaque(rows[front]) else front
    return node


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _flood(first, links, opaque, seen, queue, tail: int) -> None:
    """Mark `seen` every node the first `tail` entries of `queue` reach across the
    portal graph (`links[first[u]:first[u + 1]]` are u's neighbours) without entering an
    opaque one."""
    head = 0
    while head < tail:
        u = queue[head]
        head += 1
        for k in range(first[u], first[u + 1]):
            v = links[k]
            if not seen[v] and not opaque[v]:
                seen[v] = True
                queue[tail] = v
                tail += 1


@njit(cache=True, nogil=True)
def seal_hull(rows, ends, occupied, flood: bool):
    """Flood, fill and prune a hull's tree (node rows of the tree kernel; `ends` the
    portals' front and back nodes, len(rows) being the outside), as flood_outside and
    prune_tree do for the drawing hull. Returns the planes of the nodes left, in the
    order the file keeps them, and their children: node numbers, or contents (< 0)."""
    nn = rows.shape[0]
    contents = np.empty(nn, np.int64)
    detail = np.empty(nn, np.int64)
    leaf = np.zeros(nn, np.bool_)
    for i in range(nn):
        contents[i] = rows[i, _N_CONTENTS]
        detail[i] = rows[i, _N_DETAIL]
        leaf[i] = rows[i, _N_PLANE] < 0
    if flood:
        opaque = np.zeros(nn + 1, np.bool_)
        for i in range(nn):
            opaque[i] = leaf[i] and ((contents[i] == C.SOLID and detail[i] == 0)
                                     or contents[i] == C.SKY)
        first = np.zeros(nn + 2, np.int64)
        for k in range(ends.shape[0]):
            first[ends[k, 0] + 1] += 1
            first[ends[k, 1] + 1] += 1
        for i in range(nn + 1):
            first[i + 1] += first[i]
        fill = np.empty(nn + 2, np.int64)
        for i in range(nn + 2):
            fill[i] = first[i]
        links = np.empty(2 * ends.shape[0], np.int64)
        for k in range(ends.shape[0]):
            a = ends[k, 0]
            b = ends[k, 1]
            links[fill[a]] = b
            fill[a] += 1
            links[fill[b]] = a
            fill[b] += 1
        # from the void: a leak when it reaches an occupied leaf
        seen = np.zeros(nn + 1, np.bool_)
        queue = np.empty(nn + 1, np.int64)
        seen[nn] = True
        queue[0] = nn
        _flood(first, links, opaque, seen, queue, 1)
        leaked = False
        for o in occupied:
            if seen[o]:
                leaked = True
        if not leaked:
            # from the entities: what they do not reach is outside, and filled
            for i in range(nn + 1):
                seen[i] = False
            tail = 0
            for o in occupied:
                if not seen[o]:
                    seen[o] = True
                    queue[tail] = o
                    tail += 1
            opaque[nn] = True   # this flood does not pass through the void
            _flood(first, links, opaque, seen, queue, tail)
            for i in range(nn):
                if leaf[i] and not seen[i] and not opaque[i]:
                    contents[i] = C.SOLID
                    detail[i] = 0
    # parents before children, front first
    order = np.empty(nn, np.int64)
    k = 0
    stack = np.empty(nn + 1, np.int64)
    stack[0] = 0
    depth = 1
    while depth > 0:
        depth -= 1
        node = stack[depth]
        order[k] = node
        k += 1
        if not leaf[node]:
            stack[depth] = rows[node, _N_BACK]
            stack[depth + 1] = rows[node, _N_FRONT]
            depth += 2
    # join sibling leaves of the same contents, children before parents
    for i in range(k - 1, -1, -1):
        node = order[i]
        if leaf[node]:
            continue
        a = rows[node, _N_FRONT]
        b = rows[node, _N_BACK]
        if leaf[a] and leaf[b] and contents[a] == contents[b] and detail[a] == detail[b]:
            leaf[node] = True
            contents[node] = contents[a]
            detail[node] = detail[a]
    # the nodes left, numbered parents first, front first (as iter_nodes walks them)
    number = _minus_ones(nn)
    kept = 0
    stack[0] = 0
    depth = 1
    while depth > 0:
        depth -= 1
        node = stack[depth]
        if leaf[node]:
            continue
        number[node] = kept
        kept += 1
        stack[depth] = rows[node, _N_BACK]
        stack[depth + 1] = rows[node, _N_FRONT]
        depth += 2
    pn = np.empty(kept, np.int64)
    children = np.empty((kept, 2), np.int64)
    for node in range(nn):
        i = number[node]
        if i < 0:
            continue
        pn[i] = rows[node, _N_PLANE]
        for side in range(2):
            c = rows[node, _N_FRONT + side]
            if leaf[c]:
                solid = contents[c] == C.SOLID or contents[c] == C.SKY
                children[i, side] = C.SOLID if solid else C.EMPTY
            else:
                children[i, side] = number[c]
    return pn, children


# Hulls are built in worker processes (forked, so they share the brushes without copying)
# while the main process builds the drawing hull.
_JOB: tuple | None = None
# The pieces of work (hull, world or sub-models), run in this order in one process: the
# grown brushes add their planes to that process's plane table, so the order is part of
# the output. The pieces make the steps of the "hulls" bar.
PIECES = ((1, True), (1, False), (2, True), (2, False))


def _hull_job(hull: int, world: bool, reporter: Reporter | None = None) -> list[HullData]:
    """Hull `hull` of the world (`world`) or of every sub-model."""
    brushset, entities = _JOB
    models = range(1) if world else range(1, len(brushset.models))
    out = []
    for mi in models:
        out.append(build_hull(brushset.models[mi], brushset.planes, hull,
                              entities if mi == 0 else None, reporter))
    return out


class HullBuilder:
    """Builds hulls 1 and 2 of every model in one worker process (the main process keeps
    the other core for the drawing hull) when the platform can fork, else in this process
    when `result()` is asked for."""

    def __init__(self, brushset, entities) -> None:
        global _JOB
        _JOB = (brushset, entities)
        self._futures = None
        self._pool = None
        try:
            ctx = multiprocessing.get_context("fork")
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=ctx,
                                             initializer=die_with_parent,
                                             initargs=(os.getpid(),))
            self._futures = [self._pool.submit(_hull_job, h, w) for h, w in PIECES]
        except (ValueError, OSError):
            self._pool = None

    def result(self, reporter: Reporter) -> list[tuple[HullData, HullData]]:
        """(hull 1, hull 2) of each model, as step "hulls" of `reporter` (one unit a piece;
        a cancel stops the wait)."""
        global _JOB
        reporter.begin("hulls", len(PIECES))
        done = False
        try:
            if self._futures is not None:
                pending = set(self._futures)
                while pending:
                    finished, pending = wait(pending, timeout=0.1)
                    for _ in finished:
                        reporter.advance()
                    reporter.check_cancel()
                pieces = [f.result() for f in self._futures]
            else:
                pieces = []
                for h, w in PIECES:
                    pieces.append(_hull_job(h, w, reporter.part()))
                    reporter.advance()
            done = True
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=done, cancel_futures=not done)
            _JOB = None
        reporter.end()
        h1 = pieces[0] + pieces[1]
        h2 = pieces[2] + pieces[3]
        return list(zip(h1, h2))

    def cancel(self) -> None:
        """Stop the worker at once (the compile ended early: a leak, an error, a cancel).

        The worker is ended and waited for here: left running, it would still be writing
        to its result pipe while this process exits, and the pool's thread would print an
        error about a closed file after the compile's own last line."""
        if self._pool is None:
            return
        # no future is cancelled first: the pool marks every unfinished one broken when its
        # worker ends, and a cancelled one would make that mark fail in its thread
        workers = list((getattr(self._pool, "_processes", None) or {}).values())
        for proc in workers:
            if proc.is_alive():
                proc.terminate()
        for proc in workers:
            proc.join(timeout=5)
        self._pool.shutdown(wait=True)
        self._pool = None
