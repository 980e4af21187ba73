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
from brushwork.bsp.tree import Node, Tree
from brushwork.geometry.winding import base_winding, clip_winding, is_tiny, split_winding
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


def _split(w: np.ndarray, n: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray]:
    front, back = split_winding(w, n, d, PORTAL_EPSILON)
    if front.shape[0] == 0 and back.shape[0] == 0 and w.shape[0] > 0:
        back = w  # lies on the plane: Quake 2 puts it behind
    return front, back


def make_portals(tree: Tree, reporter: Reporter, step: str = "portals") -> Node:
    """Portal every leaf of the tree. Returns the outside node."""
    planes = tree.planes
    outside = Node()
    outside.is_outside_node = True
    outside.contents = 0  # neither solid nor empty: the void
    head = tree.head
    mins = tree.mins - BOX_MARGIN
    maxs = tree.maxs + BOX_MARGIN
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
            p = Portal(pn, w, None)
            p.add(head, outside)
    count = tree.node_count
    reporter.begin(step, count)
    stack = [head]
    while stack:
        node = stack.pop()
        reporter.advance()
        _bounds_from_portals(node)
        if node.is_leaf:
            continue
        _make_node_portal(node, planes, mins, maxs)
        _split_node_portals(node, planes)
        stack.append(node.children[1])
        stack.append(node.children[0])
    _nest_boxes(head)
    reporter.end()
    return outside


def _nest_boxes(head: Node) -> None:
    """Grow each node's box to hold its children's. A node's box comes from its portals,
    and where the tiny pieces of a sliver's boundary were dropped those fall short of the
    node's region, while a child's polygon reaches its true edge. A node or leaf that had
    no portals (its box is all zeros) adds nothing, and takes its parent's box instead."""
    order = []
    stack = [head]
    while stack:
        node = stack.pop()
        if not node.is_leaf:
            order.append(node)
            stack.extend(node.children)
    for node in reversed(order):
        boxes = [(c.mins, c.maxs) for c in (node, *node.children)
                 if c.mins.any() or c.maxs.any()]  # all zeros: it had no portals
        if len(boxes) > 1:
            node.mins = np.min([b[0] for b in boxes], axis=0)
            node.maxs = np.max([b[1] for b in boxes], axis=0)
    for node in order:  # parents first: what had no box takes its parent's
        for c in node.children:
            if not (c.mins.any() or c.maxs.any()):
                c.mins, c.maxs = node.mins.copy(), node.maxs.copy()


def _make_node_portal(node: Node, planes: PlaneTable, mins: np.ndarray,
                      maxs: np.ndarray) -> None:
    if not node.portals:
        # Every tiny piece of the node's boundary was dropped: it is a sliver cut off from
        # the rest, and an unclipped polygon here would span the whole world.
        return
    pn = node.planenum
    w = base_winding(planes.normal(pn), planes.dist(pn))
    for p in node.portals:
        n = planes.normal(p.planenum)
        d = planes.dist(p.planenum)
        if p.nodes[0] is node:
            # keep the part in front of the portal's plane, where this node is
            w = clip_winding(w, -n, -d, PORTAL_EPSILON)
        else:
            w = clip_winding(w, n, d, PORTAL_EPSILON)
        if w.shape[0] < 3:
            return
    if (w < mins - 1.0).any() or (w > maxs + 1.0).any():
        # The node's portals do not close around it (pieces too small to keep were
        # dropped from a sliver): bound the polygon by the planes above the node instead,
        # which is the node's own region, so it cannot reach out across the world.
        w = _clip_by_ancestors(w, node, planes)
        if w.shape[0] < 3:
            return
    if is_tiny(w, 0.2):
        return
    np_ = Portal(pn, w, node)
    np_.add(node.children[0], node.children[1])


def _clip_by_ancestors(w: np.ndarray, node: Node, planes: PlaneTable) -> np.ndarray:
    child, parent = node, node.parent
    while parent is not None and w.shape[0] >= 3:
        n = planes.normal(parent.planenum)
        d = planes.dist(parent.planenum)
        if parent.children[0] is child:
            w = clip_winding(w, -n, -d, PORTAL_EPSILON)  # keep the front
        else:
            w = clip_winding(w, n, d, PORTAL_EPSILON)
        child, parent = parent, parent.parent
    return w


def _split_node_portals(node: Node, planes: PlaneTable) -> None:
    n = planes.normal(node.planenum)
    d = planes.dist(node.planenum)
    front_child, back_child = node.children
    for p in list(node.portals):
        side = 0 if p.nodes[0] is node else 1
        other = p.nodes[1 - side]
        p.remove()
        fw, bw = _split(p.winding, n, d)
        if fw.shape[0] >= 3 and is_tiny(fw, 0.2):
            fw = fw[:0]
        if bw.shape[0] >= 3 and is_tiny(bw, 0.2):
            bw = bw[:0]
        if fw.shape[0] < 3 and bw.shape[0] < 3:
            continue
        if fw.shape[0] < 3:
            _attach(p, side, back_child, other)
            continue
        if bw.shape[0] < 3:
            _attach(p, side, front_child, other)
            continue
        q = Portal(p.planenum, fw, p.onnode)
        p.winding = bw
        _attach(q, side, front_child, other)
        _attach(p, side, back_child, other)


def _attach(p: Portal, side: int, child: Node, other: Node) -> None:
    if side == 0:
        p.add(child, other)
    else:
        p.add(other, child)


def _bounds_from_portals(node: Node) -> None:
    if not node.portals:
        node.mins = np.zeros(3)
        node.maxs = np.zeros(3)
        return
    pts = np.concatenate([p.winding for p in node.portals])
    node.mins = pts.min(axis=0)
    node.maxs = pts.max(axis=0)


def all_portals(leaves) -> list[Portal]:
    """Every portal once, in the order of the leaves that hold them."""
    seen: dict[Portal, None] = {}
    for leaf in leaves:
        for p in leaf.portals:
            seen.setdefault(p, None)
    return list(seen)
