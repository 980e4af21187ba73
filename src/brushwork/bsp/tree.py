"""The tree stage: a binary space partition of the brushes (a brush BSP, as Quake 2's qbsp3
and ericw-tools build it).

Each node picks one of its brushes' side planes, brushes that straddle it are cut in two, and
each half goes to its side. When every side of every brush piece in a node has been used as
a splitter, the node is a convex leaf that lies wholly inside the pieces it holds, so its
contents are theirs: solid, sky, liquid, or empty when it holds none. Doing the CSG this way
needs no separate step, and hidden faces fall out later from the portals.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np

from brushwork.bsp.brushes import Brush, PlaneTable
from brushwork.formats import contents as C
from brushwork.geometry.winding import base_winding, clip_winding, split_winding
from brushwork.jit import njit
from brushwork.progress import Reporter

SPLIT_EPSILON = 0.01    # a brush piece this close to a plane is on it, not split by it
WINDING_EPSILON = 0.001
MAX_NODE_SIZE = 1024.0  # larger nodes are split at an axial plane near their middle
MAX_CANDIDATES = 256    # planes scored at one node

# The tree is grown by one kernel over flat tables, as per-node Python cost most of the
# stage's time. A brush piece is a row of `frags` (brush, first side, side count) whose
# sides are rows of `sides`:
_PLANE, _SIDE, _ON, _EXP, _START, _COUNT = range(6)
# plane, index into brush.sides (-1 for a cut made by a split), already a node above,
# exposed in a first pass, and the side's polygon as rows of `pts`. A node is a row of
# `nodes`: plane (-1 for a leaf), front child, back child, split on a detail plane, then
# for a leaf its pieces (a range of the piece lists), contents and detail flag.
_N_PLANE, _N_FRONT, _N_BACK, _N_DETAIL_SPLIT, _N_FIRST, _N_COUNT, _N_CONTENTS, _N_DETAIL = range(8)
# brush attributes: candidate class (0 hint, 2 structural, 3 detail; 1 is "exposed"),
# structural solid, contents priority, contents, structural solid or sky
_B_CLASS, _B_SOLID, _B_PRIORITY, _B_CONTENTS, _B_SEALS = range(5)
_HINT, _EXPOSED, _STRUCTURAL, _DETAIL = range(4)


class Fragment:
    """A convex piece of a brush that a leaf lies inside: the planes of its sides, and for
    each the index into brush.sides (-1 for a cut made by a split)."""

    __slots__ = ("brush", "planes", "sides")

    def __init__(self, brush: Brush, planes: list[int], sides: list[int]) -> None:
        self.brush = brush
        self.planes = planes
        self.sides = sides


_NO_BOX = np.zeros(3)
_NO_BOX.flags.writeable = False   # shared by every new node: replaced, never written


class Node:
    """A node of the tree, or a leaf when `planenum` is -1."""

    __slots__ = (
        "children",
        "contents",
        "detail",
        "detail_split",
        "entity",
        "fragments",
        "index",
        "is_outside_node",
        "maxs",
        "mins",
        "outside",
        "parent",
        "planenum",
        "portals",
    )

    def __init__(self) -> None:
        self.planenum = -1
        self.children: list[Node] = []
        self.parent: Node | None = None
        self.fragments: list[Fragment] = []
        self.contents = C.EMPTY
        self.detail = False          # solid only because of detail brushes: does not seal
        self.detail_split = False    # split on a detail brush's plane: below it one cluster
        self.portals: dict = {}      # ordered set of Portal
        self.mins = _NO_BOX          # the portal stage gives each node its box
        self.maxs = _NO_BOX
        self.outside = False
        self.index = -1
        self.is_outside_node = False
        self.entity = -1             # entity that occupies it

    @property
    def is_leaf(self) -> bool:
        return self.planenum == -1

    @property
    def opaque(self) -> bool:
        """Blocks the flood that finds leaks: solid structure and sky do, detail does not."""
        return (self.contents == C.SOLID and not self.detail) or self.contents == C.SKY


@dataclass
class Tree:
    head: Node
    planes: PlaneTable
    mins: np.ndarray
    maxs: np.ndarray
    leaves: list[Node] = field(default_factory=list)
    node_count: int = 0
    splits: int = 0
    # the nodes in the kernel's numbering and its node table (plane, front, back first),
    # for the portal kernel
    nodes: list[Node] = field(default_factory=list)
    node_rows: np.ndarray | None = None


# the kernel -----------------------------------------------------------------------------------
# (Slice assignment and copies of array views cost numba seconds to compile: the kernels
# copy with loops.)
@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _more_f(a: np.ndarray, need: int) -> np.ndarray:
    """`a`, or a copy with room for `need` rows."""
    if need <= a.shape[0]:
        return a
    out = np.empty((max(need, 2 * a.shape[0]), a.shape[1]))
    for i in range(a.shape[0]):
        for c in range(a.shape[1]):
            out[i, c] = a[i, c]
    return out


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _more_i(a: np.ndarray, need: int) -> np.ndarray:
    """`a`, or a copy with room for `need` rows."""
    if need <= a.shape[0]:
        return a
    out = np.empty((max(need, 2 * a.shape[0]), a.shape[1]), np.int64)
    for i in range(a.shape[0]):
        for c in range(a.shape[1]):
            out[i, c] = a[i, c]
    return out


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _more_1(a: np.ndarray, n: int, need: int) -> np.ndarray:
    """`a`, or a copy of its first `n` values with room for `need`."""
    if need <= a.shape[0]:
        return a
    out = np.empty(max(need, 2 * a.shape[0]), np.int64)
    for i in range(n):
        out[i] = a[i]
    return out


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _head(a: np.ndarray, n: int, k: int) -> np.ndarray:
    """A copy of the first `n` rows and `k` columns."""
    out = np.empty((n, k), np.int64)
    for i in range(n):
        for c in range(k):
            out[i, c] = a[i, c]
    return out


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _head_1(a: np.ndarray, n: int) -> np.ndarray:
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = a[i]
    return out


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _minus_ones(n: int) -> np.ndarray:
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = -1
    return out


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _columns(planes: np.ndarray):
    """(normals, dists) of plane rows (nx, ny, nz, dist), each contiguous."""
    normals = np.empty((planes.shape[0], 3))
    dists = np.empty(planes.shape[0])
    for i in range(planes.shape[0]):
        for c in range(3):
            normals[i, c] = planes[i, c]
        dists[i] = planes[i, 3]
    return normals, dists


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _piece_box(f: int, frags, sides, pts, box) -> None:
    for c in range(3):
        box[f, c] = np.inf
        box[f, 3 + c] = -np.inf
    for s in range(frags[f, 1], frags[f, 1] + frags[f, 2]):
        for q in range(sides[s, _START], sides[s, _START] + sides[s, _COUNT]):
            for c in range(3):
                box[f, c] = min(box[f, c], pts[q, c])
                box[f, 3 + c] = max(box[f, 3 + c], pts[q, c])


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _piece_range(f: int, frags, sides, pts, nx: float, ny: float, nz: float, d: float):
    """(lowest, highest) distance of the piece's points from a plane."""
    lo = np.inf
    hi = -np.inf
    for s in range(frags[f, 1], frags[f, 1] + frags[f, 2]):
        for q in range(sides[s, _START], sides[s, _START] + sides[s, _COUNT]):
            v = pts[q, 0] * nx + pts[q, 1] * ny + pts[q, 2] * nz - d
            lo = min(lo, v)
            hi = max(hi, v)
    return lo, hi


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _marked(f: int, pair: int, frags, sides, ns: int, box, nf: int):
    """The piece with its sides on the plane pair counted as used: (piece, ns, nf). The
    piece itself when none of them was unused; a new piece sharing its polygons if not."""
    s0 = frags[f, 1]
    sc = frags[f, 2]
    change = False
    for s in range(s0, s0 + sc):
        if sides[s, _ON] == 0 and (sides[s, _PLANE] >> 1) == pair:
            change = True
    if not change:
        return f, ns, nf
    for k in range(sc):
        for c in range(6):
            sides[ns + k, c] = sides[s0 + k, c]
        if (sides[ns + k, _PLANE] >> 1) == pair:
            sides[ns + k, _ON] = 1
    frags[nf, 0] = frags[f, 0]
    frags[nf, 1] = ns
    frags[nf, 2] = sc
    for c in range(6):
        box[nf, c] = box[f, c]
    return nf, ns + sc, nf + 1


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _put_points(w: np.ndarray, pts, npts: int) -> int:
    """Copy the polygon into the point table from row `npts`; returns the next free row.
    (Counters handed to helpers start as np.int64(0): numba compiles a helper once more
    for each literal type it sees.)"""
    for i in range(w.shape[0]):
        for c in range(3):
            pts[npts + i, c] = w[i, c]
    return npts + w.shape[0]


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _put_reversed(w: np.ndarray, pts, npts: int) -> int:
    m = w.shape[0]
    for i in range(m):
        for c in range(3):
            pts[npts + i, c] = w[m - 1 - i, c]
    return npts + m


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _live_points(f: int, frags, sides, moved, mark: bool, pts, out, nout: int) -> int:
    """One piece's polygons, each range once: counted (`mark`), or copied into `out` from
    row `nout` with the piece's side rows pointed at the copy. Returns the rows counted so
    far, or the next free row of `out`."""
    for s in range(frags[f, 1], frags[f, 1] + frags[f, 2]):
        a = sides[s, _START]
        k = sides[s, _COUNT]
        if mark:
            if moved[a] == -1:
                moved[a] = -2
                nout += k
        else:
            if moved[a] < 0:
                moved[a] = nout
                for q in range(k):
                    for c in range(3):
                        out[nout + q, c] = pts[a + q, c]
                nout += k
            sides[s, _START] = moved[a]
    return nout


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _pending_rows(d: int, stack, depth: int, extra) -> tuple[int, int]:
    """(first, end) rows of `lists` for the d-th group of pieces still to be split: the
    nodes on the stack (d < depth), then the ranges of `extra`."""
    if d < depth:
        return stack[d, 1], stack[d, 1] + stack[d, 2]
    return extra[d - depth, 0], extra[d - depth, 1]


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _visit_live(mark: bool, pts, out, nout: int, moved, sides, frags, lists, stack,
                depth: int, extra) -> int:
    """`_live_points` of every piece still to be split: the lists of the nodes on the stack
    and the ranges of `extra` (first, end) rows."""
    for d in range(depth + extra.shape[0]):
        a, b = _pending_rows(d, stack, depth, extra)
        for i in range(a, b):
            nout = _live_points(lists[i], frags, sides, moved, mark, pts, out, nout)
    return nout


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _compact_points(pts, npts: int, need: int, sides, frags, lists, stack, depth: int,
                    extra):
    """A point table with room for `need` more rows that holds only the polygons of the
    pieces still to be split (see `_visit_live`): a split piece's polygons are never read
    again, and the tables the kernel returns hold no points. On a large tree most of the
    table is dead by the time it fills (hull 2 of e1m1: the table would grow to 24 MB).
    Returns (table, rows used)."""
    moved = _minus_ones(npts)
    live = _visit_live(True, pts, pts, np.int64(0), moved, sides, frags, lists, stack,
                       depth, extra)
    out = np.empty((max(2 * (live + need), 64), 3))
    n = _visit_live(False, pts, out, np.int64(0), moved, sides, frags, lists, stack, depth,
                    extra)
    return out, n


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _keep_sides(f: int, frags, sides, moved, out, nout: int) -> int:
    """Copy piece f's side rows into `out` from row `nout` (once) and point it there."""
    if moved[f]:
        return nout
    moved[f] = True
    a = frags[f, 1]
    for k in range(frags[f, 2]):
        for c in range(6):
            out[nout + k, c] = sides[a + k, c]
    frags[f, 1] = nout
    return nout + frags[f, 2]


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _compact_sides(sides, ns: int, need: int, frags, nf: int, lists, stack, depth: int,
                   extra, nodes, leaves, nleaves: int):
    """A side table with room for `need` more rows that holds only the sides of the pieces
    that are still wanted: those still to be split (see `_visit_live`) and those of the
    leaves made so far (the tables returned give only the leaves' pieces to Python). A
    split piece's sides are never read again. Returns (table, rows used)."""
    live = np.int64(0)
    for d in range(depth + extra.shape[0]):
        a, b = _pending_rows(d, stack, depth, extra)
        for i in range(a, b):
            live += frags[lists[i], 2]
    for li in range(nleaves):
        a = nodes[leaves[li], _N_FIRST]
        for i in range(a, a + nodes[leaves[li], _N_COUNT]):
            live += frags[lists[i], 2]
    out = np.empty((max(2 * (live + need), 64), 6), np.int64)
    moved = np.zeros(nf, np.bool_)
    n = np.int64(0)
    for li in range(nleaves):
        a = nodes[leaves[li], _N_FIRST]
        for i in range(a, a + nodes[leaves[li], _N_COUNT]):
            n = _keep_sides(lists[i], frags, sides, moved, out, n)
    for d in range(depth + extra.shape[0]):
        a, b = _pending_rows(d, stack, depth, extra)
        for i in range(a, b):
            n = _keep_sides(lists[i], frags, sides, moved, out, n)
    return out, n


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _split_piece(f: int, pn: int, normals, dists, pts, npts: int, sides, ns: int, frags,
                 box, nf: int):
    """Cut a brush piece by plane `pn`: (front piece, back piece, npts, ns, nf), -1 where a
    side gets nothing. The tables must have room for the pieces' new rows."""
    n = normals[pn]
    d = dists[pn]
    lo, hi = _piece_range(f, frags, sides, pts, n[0], n[1], n[2], d)
    pair = pn >> 1
    if hi < SPLIT_EPSILON:
        m, ns, nf = _marked(f, pair, frags, sides, ns, box, nf)
        return -1, m, npts, ns, nf
    if lo > -SPLIT_EPSILON:
        m, ns, nf = _marked(f, pair, frags, sides, ns, box, nf)
        return m, -1, npts, ns, nf
    s0 = frags[f, 1]
    sc = frags[f, 2]
    # the new side where the plane cuts through the piece
    mid = base_winding(n, d)
    for s in range(s0, s0 + sc):
        p = sides[s, _PLANE]
        mid = clip_winding(mid, normals[p], dists[p], 0.0)
        if mid.shape[0] < 3:
            break
    if mid.shape[0] < 3:
        # the plane only grazes the piece: it belongs to the side it mostly lies on
        m, ns, nf = _marked(f, pair, frags, sides, ns, box, nf)
        if hi > -lo:
            return m, -1, npts, ns, nf
        return -1, m, npts, ns, nf
    npts0 = npts
    front0 = ns
    back = np.empty((sc + 1, 6), np.int64)
    nb = 0
    for s in range(s0, s0 + sc):
        a = sides[s, _START]
        k = sides[s, _COUNT]
        fw, bw = split_winding(pts[a:a + k], n, d, WINDING_EPSILON)
        on = 1 if sides[s, _ON] != 0 or (sides[s, _PLANE] >> 1) == pair else 0
        if fw.shape[0] >= 3:
            for c in range(6):
                sides[ns, c] = sides[s, c]
            sides[ns, _ON] = on
            if bw.shape[0] != 0:   # cut: new points; else the whole polygon, shared
                sides[ns, _START] = npts
                sides[ns, _COUNT] = fw.shape[0]
                npts = _put_points(fw, pts, npts)
            ns += 1
        if bw.shape[0] >= 3:
            for c in range(6):
                back[nb, c] = sides[s, c]
            back[nb, _ON] = on
            if fw.shape[0] != 0:
                back[nb, _START] = npts
                back[nb, _COUNT] = bw.shape[0]
                npts = _put_points(bw, pts, npts)
            nb += 1
    # Thin pieces are kept: a sliver of solid dropped here would leave a sheet of empty
    # space between two brushes, and the flood would find a leak through it.
    if ns - front0 < 3 or nb < 3:
        to_front = ns - front0 >= 3
        m, ns, nf = _marked(f, pair, frags, sides, front0, box, nf)
        if to_front:
            return m, -1, npts0, ns, nf
        return -1, m, npts0, ns, nf
    # the cut: the back piece's new side faces along the plane, the front piece's against it
    brush = frags[f, 0]
    back[nb, _PLANE] = pn
    back[nb, _SIDE] = -1
    back[nb, _ON] = 1
    back[nb, _EXP] = 0
    back[nb, _START] = npts
    back[nb, _COUNT] = mid.shape[0]
    npts = _put_points(mid, pts, npts)
    nb += 1
    sides[ns, _PLANE] = pn ^ 1
    sides[ns, _SIDE] = -1
    sides[ns, _ON] = 1
    sides[ns, _EXP] = 0
    sides[ns, _START] = npts
    sides[ns, _COUNT] = mid.shape[0]
    npts = _put_reversed(mid, pts, npts)
    ns += 1
    frags[nf, 0] = brush
    frags[nf, 1] = front0
    frags[nf, 2] = ns - front0
    _piece_box(nf, frags, sides, pts, box)
    for k in range(nb):
        for c in range(6):
            sides[ns + k, c] = back[k, c]
    frags[nf + 1, 0] = brush
    frags[nf + 1, 1] = ns
    frags[nf + 1, 2] = nb
    _piece_box(nf + 1, frags, sides, pts, box)
    return nf, nf + 1, npts, ns + nb, nf + 2


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _sorted(a: np.ndarray) -> np.ndarray:
    """A sorted copy, by Shell's sort (numba's np.sort takes seconds to compile)."""
    n = a.shape[0]
    out = _head_1(a, n)
    gap = 1
    while gap < n // 3:
        gap = 3 * gap + 1
    while gap > 0:
        for i in range(gap, n):
            v = out[i]
            j = i
            while j >= gap and out[j - gap] > v:
                out[j] = out[j - gap]
                j -= gap
            out[j] = v
        gap //= 3
    return out


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _best(keys, facing, lst, frags, sides, pts, box, normals, dists, ptypes) -> int:
    """The pair (of `keys`, sorted) to split on: the one the most sides lie on that cuts the
    fewest pieces and leaves the sides most even, axial planes preferred; in a node wider
    than MAX_NODE_SIZE, the axial plane across its widest extent that does that best."""
    count = lst.shape[0]
    lo = np.empty(3)
    hi = np.empty(3)
    for c in range(3):
        lo[c] = np.inf
        hi[c] = -np.inf
    for j in range(count):
        f = lst[j]
        for c in range(3):
            lo[c] = min(lo[c], box[f, c])
            hi[c] = max(hi[c], box[f, 3 + c])
    axis = 0
    for c in range(1, 3):
        if hi[c] - lo[c] > hi[axis] - lo[axis]:
            axis = c
    best = -1
    best_value = 0
    if hi[axis] - lo[axis] > MAX_NODE_SIZE:
        for k in keys:
            if ptypes[2 * k] != axis:
                continue
            d = dists[2 * k]
            front = 0
            back = 0
            for j in range(count):
                f = lst[j]
                if box[f, 3 + axis] < d + SPLIT_EPSILON:
                    back += 1
                if box[f, axis] > d - SPLIT_EPSILON:
                    front += 1
            value = -5 * (count - front - back) - abs(front - back)
            if best < 0 or value > best_value:
                best = k
                best_value = value
        if best >= 0:
            return best
    if keys.shape[0] > MAX_CANDIDATES:
        # keep the planes that the most sides lie on; a few splits more are cheap
        top = 0
        for k in keys:
            top = max(top, facing[k])
        big = facing.shape[0]
        order = np.empty(keys.shape[0], np.int64)
        for i in range(keys.shape[0]):
            order[i] = (top - facing[keys[i]]) * big + keys[i]
        kept = _sorted(order)[:MAX_CANDIDATES]
        keys = _sorted(kept % big)
    for k in keys:
        p = 2 * k
        nx = normals[p, 0]
        ny = normals[p, 1]
        nz = normals[p, 2]
        d = dists[p]
        front = 0
        back = 0
        for j in range(count):
            dlo, dhi = _piece_range(lst[j], frags, sides, pts, nx, ny, nz, d)
            if dlo > -SPLIT_EPSILON:
                front += 1
            if dhi < SPLIT_EPSILON:
                back += 1
        value = 5 * facing[k] - 5 * (count - front - back) - abs(front - back)
        if ptypes[p] < 3:
            value += 5
        if best < 0 or value > best_value:
            best = k
            best_value = value
    return best


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _choose(lst, frags, sides, pts, box, battr, normals, dists, ptypes, cnt, facing,
            orient):
    """The splitting plane for a node holding pieces `lst` and whether it is a detail
    brush's, or -1 when every side has been used (a leaf)."""
    total = 0
    for f in lst:
        s0 = frags[f, 1]
        sc = frags[f, 2]
        total += sc
        if battr[frags[f, 0], _B_SOLID] != 0:
            used = True
            for s in range(s0, s0 + sc):
                if sides[s, _ON] == 0:
                    used = False
                    break
            if used:
                # the node lies wholly inside a solid brush: splitting it further, on the
                # sides of brushes buried in this one, could only make more solid leaves
                return -1, False
    # each class's unused planes in the order first met, and how many sides lie on each
    order = np.empty((4, max(total, 1)), np.int64)
    found = np.zeros(4, np.int64)
    for f in lst:
        cls = battr[frags[f, 0], _B_CLASS]
        for s in range(frags[f, 1], frags[f, 1] + frags[f, 2]):
            if sides[s, _ON] != 0:
                continue
            p = sides[s, _PLANE]
            if sides[s, _EXP] != 0:
                if cnt[_EXPOSED, p] == 0:
                    order[_EXPOSED, found[_EXPOSED]] = p
                    found[_EXPOSED] += 1
                cnt[_EXPOSED, p] += 1
            if cnt[cls, p] == 0:
                order[cls, found[cls]] = p
                found[cls] += 1
            cnt[cls, p] += 1
    # hints first; then the sides that faces were made from in a first pass, whose
    # planes divide rooms from walls; then the rest of the structure; detail last
    pn = -1
    cls = 0
    while cls < 4 and found[cls] == 0:
        cls += 1
    if cls < 4:
        if lst.shape[0] == 1:
            pn = order[cls, 0]   # nothing else to split: any side will do
        else:
            # the facing count is over both orientations of a plane; the orientation is
            # the one met first
            keys = np.empty(found[cls], np.int64)
            nk = 0
            for i in range(found[cls]):
                p = order[cls, i]
                if orient[p >> 1] < 0:
                    orient[p >> 1] = p
                    keys[nk] = p >> 1
                    nk += 1
                facing[p >> 1] += cnt[cls, p]
            kept = keys[:nk]
            pn = orient[_best(_sorted(kept), facing, lst, frags, sides, pts, box, normals,
                              dists, ptypes)]
            for k in kept:
                orient[k] = -1
                facing[k] = 0
    for c in range(4):
        for i in range(found[c]):
            cnt[c, order[c, i]] = 0
    return pn, cls == _DETAIL


@njit(cache=True, nogil=True)
def grow_tree(planes, ptypes, pts, sides, frags, battr):
    """The tree over brush pieces `frags` (see the tables above): returns (nodes, leaf node
    numbers in the order made, piece lists, pieces, sides, splits)."""
    normals, dists = _columns(planes)
    npts = pts.shape[0]
    ns = sides.shape[0]
    nf = frags.shape[0]
    pts = _more_f(pts, 2 * npts + 64)
    sides = _more_i(sides, 2 * ns + 64)
    frags = _more_i(frags, 2 * nf + 64)
    box = np.empty((frags.shape[0], 6))
    for f in range(nf):
        _piece_box(f, frags, sides, pts, box)
    lists = np.empty(4 * nf + 64, np.int64)   # each node's pieces, one range per node
    for f in range(nf):
        lists[f] = f
    nl = nf
    nodes = np.zeros((64, 8), np.int64)
    nn = np.int64(1)
    stack = np.empty((64, 3), np.int64)        # node, first of its pieces, count
    stack[0, 0] = 0
    stack[0, 1] = 0
    stack[0, 2] = nf
    depth = np.int64(1)
    leaves = np.empty(64, np.int64)
    nleaves = np.int64(0)
    cnt = np.zeros((4, planes.shape[0]), np.int64)
    facing = np.zeros(planes.shape[0] // 2 + 1, np.int64)
    orient = _minus_ones(planes.shape[0] // 2 + 1)
    splits = np.int64(0)
    while depth > 0:
        depth -= 1
        node = stack[depth, 0]
        first = stack[depth, 1]
        count = stack[depth, 2]
        lst = lists[first:first + count]
        pn, on_detail = _choose(lst, frags, sides, pts, box, battr, normals, dists, ptypes,
                                cnt, facing, orient)
        if pn < 0:
            best = C.EMPTY
            best_priority = 0
            seals = False
            for f in lst:
                b = frags[f, 0]
                if battr[b, _B_PRIORITY] > best_priority:
                    best_priority = battr[b, _B_PRIORITY]
                    best = battr[b, _B_CONTENTS]
                if battr[b, _B_SEALS] != 0:
                    seals = True
            nodes[node, _N_PLANE] = -1
            nodes[node, _N_FIRST] = first
            nodes[node, _N_COUNT] = count
            nodes[node, _N_CONTENTS] = best
            nodes[node, _N_DETAIL] = 1 if best == C.SOLID and not seals else 0
            leaves = _more_1(leaves, nleaves, nleaves + 1)
            leaves[nleaves] = node
            nleaves += 1
            continue
        lists = _more_1(lists, nl, nl + 2 * count)
        nodes = _more_i(nodes, nn + 2)
        stack = _more_i(stack, depth + 2)
        nodes[node, _N_PLANE] = pn
        nodes[node, _N_FRONT] = nn
        nodes[node, _N_BACK] = nn + 1
        nodes[node, _N_DETAIL_SPLIT] = 1 if on_detail else 0
        front0 = nl
        back0 = nl + count
        nfront = 0
        nback = 0
        for j in range(count):
            f = lists[first + j]
            sc = frags[f, 2]
            k = 0
            for s in range(frags[f, 1], frags[f, 1] + sc):
                k += sides[s, _COUNT]
            need = 2 * k + 10 * sc + 8
            if npts + need > pts.shape[0] or ns + 3 * sc + 2 > sides.shape[0]:
                # a table is full: first the rows nothing will read again go
                extra = np.empty((3, 2), np.int64)
                extra[0, 0] = first + j
                extra[0, 1] = first + count
                extra[1, 0] = front0
                extra[1, 1] = front0 + nfront
                extra[2, 0] = back0
                extra[2, 1] = back0 + nback
                if npts + need > pts.shape[0]:
                    pts, npts = _compact_points(pts, npts, need, sides, frags, lists, stack,
                                                depth, extra)
                if ns + 3 * sc + 2 > sides.shape[0]:
                    sides, ns = _compact_sides(sides, ns, 3 * sc + 2, frags, nf, lists,
                                               stack, depth, extra, nodes, leaves, nleaves)
            if nf + 2 > frags.shape[0]:
                frags = _more_i(frags, nf + 2)
                box = _more_f(box, frags.shape[0])
            fr, bk, npts, ns, nf = _split_piece(f, pn, normals, dists, pts, npts, sides, ns,
                                                frags, box, nf)
            if fr >= 0 and bk >= 0:
                splits += 1
            if fr >= 0:
                lists[front0 + nfront] = fr
                nfront += 1
            if bk >= 0:
                lists[back0 + nback] = bk
                nback += 1
        nl += 2 * count
        stack[depth, 0] = nn + 1
        stack[depth, 1] = back0
        stack[depth, 2] = nback
        stack[depth + 1, 0] = nn
        stack[depth + 1, 1] = front0
        stack[depth + 1, 2] = nfront
        depth += 2
        nn += 2
    return (_head(nodes, nn, nodes.shape[1]), _head_1(leaves, nleaves), _head_1(lists, nl),
            _head(frags, nf, frags.shape[1]), _head(sides, ns, np.int64(2)), splits)


# building ------------------------------------------------------------------------------------
@dataclass
class Grown:
    """What `grow` returns: the kernel's tables of one model's tree."""

    brushes: list[Brush]     # the brushes it was grown from (the pieces' brush numbers)
    nodes: np.ndarray        # node rows (plane, front, back, detail split, pieces, contents..)
    leaves: np.ndarray       # leaf node numbers, in the order made
    lists: np.ndarray        # the leaves' pieces, one range per leaf
    pieces: np.ndarray       # piece rows (brush, first side, side count)
    sides: np.ndarray        # side rows (plane, index into brush.sides)
    splits: int
    mins: np.ndarray         # the box of the brushes
    maxs: np.ndarray


def grow(brushes: list[Brush], planes: PlaneTable, include_clip: bool = False,
         exposed: Collection[tuple[int, int, int]] = ()) -> Grown:
    """The brush BSP of one model as tables (`build_tree` makes the nodes of them)."""
    used = [b for b in brushes if include_clip or not b.clip]
    battr = np.zeros((len(used), 5), np.int64)
    side_rows: list[tuple[int, int, int, int, int, int]] = []
    frag_rows = []
    windings = []
    npts = 0
    for bi, b in enumerate(used):
        cls = _HINT if b.hint else (_DETAIL if b.detail else _STRUCTURAL)
        battr[bi] = (cls, b.contents == C.SOLID and not b.detail, C.PRIORITY[b.contents],
                     b.contents, b.contents in (C.SOLID, C.SKY) and not b.detail)
        frag_rows.append((bi, len(side_rows), len(b.sides)))
        for si, s in enumerate(b.sides):
            # only the hint sides of a hint brush split; its other sides count as used
            on = b.hint and s.kind != "hint"
            exp = cls == _STRUCTURAL and (b.entity, b.number, si) in exposed
            side_rows.append((s.planenum, si, on, exp, npts, len(s.winding)))
            windings.append(s.winding)
            npts += len(s.winding)
    pts = np.concatenate(windings) if windings else np.zeros((0, 3))
    nodes, leaves, lists, frags, sides, splits = grow_tree(
        planes.rows(), np.array(planes.types, np.int64), np.ascontiguousarray(pts, np.float64),
        np.array(side_rows, np.int64).reshape(-1, 6), np.array(frag_rows, np.int64).reshape(-1, 3),
        battr)
    if len(pts):
        mins = pts.min(axis=0)
        maxs = pts.max(axis=0)
    else:
        mins = np.zeros(3)
        maxs = np.zeros(3)
    return Grown(used, nodes, leaves, lists, frags, sides, int(splits), mins, maxs)


def build_tree(brushes: list[Brush], planes: PlaneTable, reporter: Reporter,
               step: str = "tree", include_clip: bool = False,
               exposed: Collection[tuple[int, int, int]] = ()) -> Tree:
    """The brush BSP of one model. Leaves keep the brush pieces they lie inside.

    Each node splits on one of its pieces' side planes: hints first, then the planes of
    the sides in `exposed`, then the other structural sides, detail last; among those, the
    plane the most sides lie on that cuts the fewest pieces. Clip brushes only stop
    movement: they are left out unless `include_clip` (the hulls). `exposed` names the
    brush sides (entity, brush number, side) that a first pass made faces from
    (`FaceSet.exposed`)."""
    total = sum(len(b.sides) for b in brushes if include_clip or not b.clip)
    reporter.begin(step, total)
    g = grow(brushes, planes, include_clip, exposed)
    reporter.advance(total)
    reporter.end()
    used = g.brushes
    tree_nodes = [Node() for _ in range(len(g.nodes))]
    # the kernel's tables keep every piece it ever made; only the leaves' pieces become
    # Python objects (on e1m1 one side row in six)
    side_planes = g.sides[:, 0]
    side_index = g.sides[:, 1]
    frag_brush = g.pieces[:, 0].tolist()
    frag_first = g.pieces[:, 1].tolist()
    frag_count = g.pieces[:, 2].tolist()
    lists = g.lists.tolist()
    for node, row in zip(tree_nodes, g.nodes.tolist()):
        if row[_N_PLANE] >= 0:
            node.planenum = row[_N_PLANE]
            node.detail_split = bool(row[_N_DETAIL_SPLIT])
            front = tree_nodes[row[_N_FRONT]]
            back = tree_nodes[row[_N_BACK]]
            front.parent = node
            back.parent = node
            node.children = [front, back]
            continue
        node.contents = row[_N_CONTENTS]
        node.detail = bool(row[_N_DETAIL])
        pieces = []
        for f in lists[row[_N_FIRST]:row[_N_FIRST] + row[_N_COUNT]]:
            a = frag_first[f]
            k = frag_count[f]
            pieces.append(Fragment(used[frag_brush[f]], side_planes[a:a + k].tolist(),
                                   side_index[a:a + k].tolist()))
        node.fragments = pieces
    return Tree(head=tree_nodes[0], planes=planes, mins=g.mins, maxs=g.maxs,
                leaves=[tree_nodes[i] for i in g.leaves.tolist()],
                node_count=len(tree_nodes), splits=g.splits, nodes=tree_nodes,
                node_rows=g.nodes)


def point_leaf(node: Node, point: np.ndarray, planes: PlaneTable) -> Node:
    """The leaf that holds a point (points on a plane go to the front)."""
    while not node.is_leaf:
        n = planes.normal(node.planenum)
        d = float(n @ point) - planes.dist(node.planenum)
        node = node.children[0] if d >= 0 else node.children[1]
    return node


def iter_nodes(head: Node):
    """Every node and leaf, parents before children, front before back."""
    stack = [head]
    while stack:
        node = stack.pop()
        yield node
        if not node.is_leaf:
            stack.append(node.children[1])
            stack.append(node.children[0])
