"""The portals stage: the openings between neighbouring leaves of the tree.

The head node starts inside a box of six portals that lead to a special outside node. At
each node, a polygon on its plane is clipped by the portals that bound the node; it becomes
the portal between the two children, and the node's other portals are cut in two by the
plane and handed down. At the leaves, each portal joins exactly two leaves (Quake 2's
MakeTreePortals, which ericw-tools also uses).
"""

from __future__ import annotations

import numpy as np

from brushwork.bsp.brushes import PlaneTable
from brushwork.bsp.tree import (
    _N_CONTENTS,
    _N_DETAIL,
    _N_PLANE,
    Node,
    Tree,
    _columns,
    _head_1,
    _minus_ones,
    _more_1,
    _more_f,
    _more_i,
    _put_points,
)
from brushwork.formats import contents as C
from brushwork.geometry.winding import base_winding, clip_winding, is_tiny, split_winding
from brushwork.jit import njit
from brushwork.progress import Reporter

PORTAL_EPSILON = 0.001
BOX_MARGIN = 16.0


class Portal:
    """An opening on plane `planenum` between nodes[0] (in front) and nodes[1] (behind)."""

    __slots__ = ("index", "nodes", "onnode", "planenum", "side", "winding")

    def __init__(self, planenum: int, winding: np.ndarray, onnode: Node | None) -> None:
        self.planenum = planenum
        self.winding = winding
        self.nodes: list[Node] = []
        self.onnode = onnode          # the tree node whose plane made it (None for the box)
        self.side = None
        self.index = -1

    def add(self, front: Node, back: Node) -> None:
        self.nodes = [front, back]
        front.portals[self] = None
        back.portals[self] = None

    def remove(self) -> None:
        for n in self.nodes:
            n.portals.pop(self, None)
        self.nodes = []

    def other(self, node: Node) -> Node:
        return self.nodes[1] if self.nodes[0] is node else self.nodes[0]


def portal_tables(planes: PlaneTable, rows: np.ndarray, tree_mins: np.ndarray,
                  tree_maxs: np.ndarray) -> tuple:
    """`portal_tree` of a tree's node rows (plane, front, back), inside a box a margin
    larger than the tree's brushes (its planes are added to the table)."""
    mins = tree_mins - BOX_MARGIN
    maxs = tree_maxs + BOX_MARGIN
    box_planes = []
    box_windings = []
    for axis in range(3):
        for value, sign in ((maxs[axis], 1.0), (mins[axis], -1.0)):
            normal = np.zeros(3)
            normal[axis] = sign
            # the box plane faces inwards: the head node is in front, the void behind
            pn = planes.find(-normal, -value * sign)
            w = base_winding(planes.normal(pn), planes.dist(pn))
            for a2 in range(3):
                if a2 == axis:
                    continue
                for v2, s2 in ((maxs[a2], 1.0), (mins[a2], -1.0)):
                    n2 = np.zeros(3)
                    n2[a2] = s2
                    w = clip_winding(w, n2, v2 * s2, 0.0)
            box_planes.append(pn)
            box_windings.append(w)
    return portal_tree(planes.rows(), np.ascontiguousarray(rows[:, :3]),
                       np.array(box_planes, np.int64), np.concatenate(box_windings),
                       np.array([len(w) for w in box_windings], np.int64), mins, maxs)


def make_portals(tree: Tree, reporter: Reporter, step: str = "portals") -> Node:
    """Portal every leaf of the tree. Returns the outside node."""
    outside = Node()
    outside.is_outside_node = True
    outside.contents = 0  # neither solid nor empty: the void
    count = tree.node_count
    reporter.begin(step, count)
    ports, pts, lists, firsts, counts, boxes = portal_tables(tree.planes, tree.node_rows,
                                                             tree.mins, tree.maxs)
    reporter.advance(count)
    nodes = tree.nodes
    everyone = [*nodes, outside]
    # A portal between two opaque leaves (structural solid, sky) is never crossed by a
    # flood, never makes a face (neither side is seen) and never reaches the .prt: it is
    # not made (on e1m1 about a quarter of them).
    rows = tree.node_rows
    c = rows[:, _N_CONTENTS]
    opaque = (rows[:, _N_PLANE] < 0) & (((c == C.SOLID) & (rows[:, _N_DETAIL] == 0))
                                        | (c == C.SKY))
    opaque = np.append(opaque, False)   # the outside node
    wanted = np.flatnonzero(~(opaque[ports[:, 1]] & opaque[ports[:, 2]]))
    made: list[Portal | None] = [None] * len(ports)
    for i, (plane, front, back, onnode, first, k) in zip(wanted.tolist(),
                                                          ports[wanted].tolist()):
        p = Portal(plane, pts[first:first + k], None if onnode < 0 else nodes[onnode])
        p.nodes = [everyone[front], everyone[back]]
        made[i] = p
    lists = lists.tolist()
    for node, first, k in zip(everyone, firsts.tolist(), counts.tolist()):
        if k:
            node.portals = dict.fromkeys([made[i] for i in lists[first:first + k]
                                          if made[i] is not None])
    for node, row in zip(nodes, boxes):
        node.mins = row[:3]
        node.maxs = row[3:]
    reporter.end()
    return outside


# the kernel -----------------------------------------------------------------------------------
# A portal is a row of `ports`: plane, front node, back node, the node whose plane made it
# (-1 for the box), its polygon (first row of `pts`, count), and the serial number of the
# last time it was put between two nodes. Each node keeps a chain of entries (portal,
# serial) in the order portals reached it; an entry whose portal has since moved is stale,
# so a chain read in order gives the node's portals in the order Quake 2's lists keep.
_P_PLANE, _P_FRONT, _P_BACK, _P_ONNODE, _P_START, _P_COUNT, _P_SERIAL = range(7)


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _node_portals(node: int, head, entries, ports) -> np.ndarray:
    """The node's portals, in order."""
    k = np.int64(0)
    e = head[node]
    while e >= 0:
        k += 1
        e = entries[e, 2]
    out = np.empty(k, np.int64)
    k = np.int64(0)
    e = head[node]
    while e >= 0:
        q = entries[e, 0]
        if (ports[q, _P_SERIAL] == entries[e, 1]
                and (ports[q, _P_FRONT] == node or ports[q, _P_BACK] == node)):
            out[k] = q
            k += 1
        e = entries[e, 2]
    return _head_1(out, k)


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _move(todo, t: int, q: int, side: int, child: int, other: int) -> None:
    """Portal q goes between `child` and `other`, `child` on the portal's side `side`."""
    todo[t, 0] = q
    todo[t, 1] = child if side == 0 else other
    todo[t, 2] = other if side == 0 else child


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _live_entry(e: int, node: int, entries, ports) -> bool:
    """Whether a node's chain entry still stands for one of its portals."""
    q = entries[e, 0]
    return (ports[q, _P_SERIAL] == entries[e, 1]
            and (ports[q, _P_FRONT] == node or ports[q, _P_BACK] == node))


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _compact_entries(entries, head, tail, ports):
    """The nodes' chains without their stale entries, in the same order. Every placement
    of a portal adds two entries and each node's portals are placed again at each level
    below it, so the chains grow with portals x depth (a million entries on hull 1 of
    e1m1), while `_node_portals` reads only the live ones. Returns (table, rows used)."""
    live = np.int64(0)
    for node in range(head.shape[0]):
        e = head[node]
        while e >= 0:
            if _live_entry(e, node, entries, ports):
                live += 1
            e = entries[e, 2]
    out = np.empty((max(2 * live, 256), 3), np.int64)
    n = np.int64(0)
    for node in range(head.shape[0]):
        e = head[node]
        head[node] = -1
        tail[node] = -1
        while e >= 0:
            if _live_entry(e, node, entries, ports):
                out[n, 0] = entries[e, 0]
                out[n, 1] = entries[e, 1]
                out[n, 2] = -1
                if tail[node] >= 0:
                    out[tail[node], 2] = n
                else:
                    head[node] = n
                tail[node] = n
                n += 1
            e = entries[e, 2]
    return out, n


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _compact_ports(pts, npts: int, ports, nport: int):
    """A point table with only the polygons of the portals still between two nodes: a
    portal cut in two gets new polygons and the old ones are never read again (hull 1 of
    e1m1 would fill 24 MB with them). Returns (table, rows used)."""
    moved = _minus_ones(npts)
    live = np.int64(0)
    for q in range(nport):
        if ports[q, _P_SERIAL] >= 0 and moved[ports[q, _P_START]] == -1:
            moved[ports[q, _P_START]] = -2
            live += ports[q, _P_COUNT]
    out = np.empty((max(2 * live, 64), 3))
    n = np.int64(0)
    for q in range(nport):
        if ports[q, _P_SERIAL] < 0:
            continue
        a = ports[q, _P_START]
        if moved[a] < 0:
            moved[a] = n
            for r in range(ports[q, _P_COUNT]):
                for c in range(3):
                    out[n + r, c] = pts[a + r, c]
            n += ports[q, _P_COUNT]
        ports[q, _P_START] = moved[a]
    return out, n


@njit(cache=True, nogil=True)
def portal_tree(planes, rows, box_planes, box_pts, box_counts, mins, maxs):
    """Portals of the tree whose node k splits on plane rows[k, 0] (-1: a leaf) into
    rows[k, 1] (front) and rows[k, 2] (back); node len(rows) is the outside, behind the
    box portals. Returns (portals, their points, the nodes' portal lists as one array,
    each node's first and count in it, each tree node's box (mins, maxs))."""
    normals, dists = _columns(planes)
    nn = rows.shape[0]
    outside = nn
    parent = _minus_ones(nn)
    for i in range(nn):
        if rows[i, 0] >= 0:
            parent[rows[i, 1]] = i
            parent[rows[i, 2]] = i
    pts = np.empty((max(64, 4 * box_pts.shape[0]), 3))
    npts = np.int64(0)
    limit = np.int64(pts.shape[0])   # rows used past which the dead polygons are dropped
    ports = np.empty((64, 7), np.int64)
    nport = np.int64(0)
    entries = np.empty((256, 3), np.int64)   # portal, serial, next entry of the node
    nent = np.int64(0)
    entry_limit = np.int64(4096)
    head = _minus_ones(nn + 1)
    tail = _minus_ones(nn + 1)
    serial = np.int64(0)
    boxes = np.zeros((nn, 6))
    # the box: its portals lead from the head node to the outside
    a = np.int64(0)
    for i in range(box_planes.shape[0]):
        for k in range(box_counts[i]):
            for c in range(3):
                pts[npts + k, c] = box_pts[a + k, c]
        ports[nport, _P_PLANE] = box_planes[i]
        ports[nport, _P_ONNODE] = -1
        ports[nport, _P_START] = npts
        ports[nport, _P_COUNT] = box_counts[i]
        npts += box_counts[i]
        a += box_counts[i]
        nport += 1
    todo = np.empty((nport, 3), np.int64)   # portals to put between nodes: portal, front, back
    for i in range(nport):
        todo[i, 0] = i
        todo[i, 1] = 0
        todo[i, 2] = outside
    ntodo = nport
    stack = np.empty(64, np.int64)
    stack[0] = 0
    depth = np.int64(1)
    flip = np.empty(3)
    while True:
        # put the portals made at the last node between their nodes
        entries = _more_i(entries, nent + 2 * ntodo)
        for t in range(ntodo):
            q = todo[t, 0]
            ports[q, _P_FRONT] = todo[t, 1]
            ports[q, _P_BACK] = todo[t, 2]
            ports[q, _P_SERIAL] = serial
            for side in range(1, 3):
                nd = todo[t, side]
                entries[nent, 0] = q
                entries[nent, 1] = serial
                entries[nent, 2] = -1
                if tail[nd] >= 0:
                    entries[tail[nd], 2] = nent
                else:
                    head[nd] = nent
                tail[nd] = nent
                nent += 1
            serial += 1
        ntodo = np.int64(0)
        if npts > limit:
            # every live portal is between its nodes now (serial >= 0): the rest is dead
            pts, npts = _compact_ports(pts, npts, ports, nport)
            limit = 2 * max(npts, np.int64(1024))
        if nent > entry_limit:
            entries, nent = _compact_entries(entries, head, tail, ports)
            entry_limit = 2 * max(nent, np.int64(4096))
        if depth == 0:
            break
        depth -= 1
        node = stack[depth]
        mine = _node_portals(node, head, entries, ports)
        if mine.shape[0]:
            for c in range(3):
                boxes[node, c] = np.inf
                boxes[node, 3 + c] = -np.inf
            for q in mine:
                for r in range(ports[q, _P_START], ports[q, _P_START] + ports[q, _P_COUNT]):
                    for c in range(3):
                        boxes[node, c] = min(boxes[node, c], pts[r, c])
                        boxes[node, 3 + c] = max(boxes[node, 3 + c], pts[r, c])
        pn = rows[node, 0]
        if pn < 0:
            continue
        front_child = rows[node, 1]
        back_child = rows[node, 2]
        todo = _more_i(todo, 2 * mine.shape[0] + 1)
        ports = _more_i(ports, nport + mine.shape[0] + 1)
        # the portal between the two children: the node's plane cut by its portals
        if mine.shape[0]:
            # (none: every tiny piece of the node's boundary was dropped; it is a sliver
            # cut off from the rest, and an unclipped polygon would span the whole world)
            w = base_winding(normals[pn], dists[pn])
            for q in mine:
                p = ports[q, _P_PLANE]
                if ports[q, _P_FRONT] == node:
                    # keep the part in front of the portal's plane, where this node is
                    for c in range(3):
                        flip[c] = -normals[p, c]
                    w = clip_winding(w, flip, -dists[p], PORTAL_EPSILON)
                else:
                    w = clip_winding(w, normals[p], dists[p], PORTAL_EPSILON)
                if w.shape[0] < 3:
                    break
            if w.shape[0] >= 3:
                loose = False
                for r in range(w.shape[0]):
                    for c in range(3):
                        if w[r, c] < mins[c] - 1.0 or w[r, c] > maxs[c] + 1.0:
                            loose = True
                if loose:
                    # The node's portals do not close around it (pieces too small to keep
                    # were dropped from a sliver): bound the polygon by the planes above
                    # the node instead, which is the node's own region.
                    child = node
                    up = parent[node]
                    while up >= 0 and w.shape[0] >= 3:
                        p = rows[up, 0]
                        if rows[up, 1] == child:
                            for c in range(3):
                                flip[c] = -normals[p, c]
                            w = clip_winding(w, flip, -dists[p], PORTAL_EPSILON)
                        else:
                            w = clip_winding(w, normals[p], dists[p], PORTAL_EPSILON)
                        child = up
                        up = parent[up]
            if w.shape[0] >= 3 and not is_tiny(w, 0.2):
                pts = _more_f(pts, npts + w.shape[0])
                ports[nport, _P_PLANE] = pn
                ports[nport, _P_ONNODE] = node
                ports[nport, _P_START] = npts
                ports[nport, _P_COUNT] = w.shape[0]
                npts = _put_points(w, pts, npts)
                todo[ntodo, 0] = nport
                todo[ntodo, 1] = front_child
                todo[ntodo, 2] = back_child
                ntodo += 1
                nport += 1
        # the node's portals, cut in two by its plane and handed to the children
        n = normals[pn]
        d = dists[pn]
        for q in mine:
            side = 0 if ports[q, _P_FRONT] == node else 1
            other = ports[q, _P_BACK] if side == 0 else ports[q, _P_FRONT]
            ports[q, _P_SERIAL] = -1   # taken off both nodes
            a = ports[q, _P_START]
            pw = pts[a:a + ports[q, _P_COUNT]]
            fw, bw = split_winding(pw, n, d, PORTAL_EPSILON)
            keep_front = fw.shape[0] >= 3 and not is_tiny(fw, 0.2)
            if fw.shape[0] == 0 and bw.shape[0] == 0:
                # lies on the plane: Quake 2 puts it behind
                keep_back = pw.shape[0] >= 3 and not is_tiny(pw, 0.2)
            else:
                keep_back = bw.shape[0] >= 3 and not is_tiny(bw, 0.2)
            if not keep_front and not keep_back:
                continue
            if keep_front and keep_back:
                pts = _more_f(pts, npts + fw.shape[0] + bw.shape[0])
                ports[nport, _P_PLANE] = ports[q, _P_PLANE]
                ports[nport, _P_ONNODE] = ports[q, _P_ONNODE]
                ports[nport, _P_START] = npts
                ports[nport, _P_COUNT] = fw.shape[0]
                npts = _put_points(fw, pts, npts)
                ports[q, _P_START] = npts
                ports[q, _P_COUNT] = bw.shape[0]
                npts = _put_points(bw, pts, npts)
                _move(todo, ntodo, nport, side, front_child, other)
                _move(todo, ntodo + 1, q, side, back_child, other)
                ntodo += 2
                nport += 1
            else:
                _move(todo, ntodo, q, side, front_child if keep_front else back_child, other)
                ntodo += 1
        stack = _more_1(stack, depth, depth + 2)
        stack[depth] = back_child
        stack[depth + 1] = front_child
        depth += 2
    _nest_boxes(rows, boxes)
    # what is left: the portals still between two nodes, and each node's list
    keep = _minus_ones(nport)
    total = np.int64(0)
    kept = np.int64(0)
    for q in range(nport):
        if ports[q, _P_SERIAL] >= 0:
            keep[q] = kept
            kept += 1
            total += ports[q, _P_COUNT]
    out = np.empty((kept, 6), np.int64)
    out_pts = np.empty((total, 3))
    total = np.int64(0)
    for q in range(nport):
        i = keep[q]
        if i < 0:
            continue
        for c in range(4):
            out[i, c] = ports[q, c]
        out[i, 4] = total
        out[i, 5] = ports[q, _P_COUNT]
        a = ports[q, _P_START]
        for r in range(ports[q, _P_COUNT]):
            for c in range(3):
                out_pts[total + r, c] = pts[a + r, c]
        total += ports[q, _P_COUNT]
    lists = np.empty(2 * kept, np.int64)
    firsts = np.zeros(nn + 1, np.int64)
    counts = np.zeros(nn + 1, np.int64)
    k = np.int64(0)
    for node in range(nn + 1):
        mine = _node_portals(node, head, entries, ports)
        firsts[node] = k
        counts[node] = mine.shape[0]
        for q in mine:
            lists[k] = keep[q]
            k += 1
    return out, out_pts, lists, firsts, counts, boxes


@njit(cache=True, nogil=True, no_cpython_wrapper=True)
def _nest_boxes(rows, boxes) -> None:
    """Grow each node's box to hold its children's. A node's box comes from its portals,
    and where the tiny pieces of a sliver's boundary were dropped those fall short of the
    node's region, while a child's polygon reaches its true edge. A node or leaf that had
    no portals (its box is all zeros) adds nothing, and takes its parent's box instead."""
    nn = rows.shape[0]
    order = np.empty(nn, np.int64)   # parents before children
    k = 0
    stack = np.empty(nn + 1, np.int64)
    stack[0] = 0
    depth = 1
    while depth > 0:
        depth -= 1
        node = stack[depth]
        if rows[node, 0] < 0:
            continue
        order[k] = node
        k += 1
        stack[depth] = rows[node, 1]
        stack[depth + 1] = rows[node, 2]
        depth += 2
    for i in range(k - 1, -1, -1):
        node = order[i]
        lo = np.empty(3)
        hi = np.empty(3)
        boxed = 0
        for m in (node, rows[node, 1], rows[node, 2]):
            has = False
            for c in range(6):
                if boxes[m, c] != 0.0:
                    has = True
            if not has:
                continue
            for c in range(3):
                lo[c] = boxes[m, c] if boxed == 0 else min(lo[c], boxes[m, c])
                hi[c] = boxes[m, 3 + c] if boxed == 0 else max(hi[c], boxes[m, 3 + c])
            boxed += 1
        if boxed > 1:
            for c in range(3):
                boxes[node, c] = lo[c]
                boxes[node, 3 + c] = hi[c]
    for i in range(k):
        node = order[i]
        for m in (rows[node, 1], rows[node, 2]):
            has = False
            for c in range(6):
                if boxes[m, c] != 0.0:
                    has = True
            if not has:
                for c in range(6):
                    boxes[m, c] = boxes[node, c]


def all_portals(leaves) -> list[Portal]:
    """Every portal once, in the order of the leaves that hold them."""
    seen: dict[Portal, None] = {}
    for leaf in leaves:
        for p in leaf.portals:
            seen.setdefault(p, None)
    return list(seen)
