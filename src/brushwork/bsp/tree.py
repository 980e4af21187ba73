"""The tree stage: a binary space partition of the brushes (a brush BSP, as Quake 2's qbsp3
and ericw-tools build it).

Each node picks one of its brushes' side planes, brushes that straddle it are cut in two, and
each half goes to its side. When every side of every brush piece in a node has been used as
a splitter, the node is a convex leaf that lies wholly inside the pieces it holds, so its
contents are theirs: solid, sky, liquid, or empty when it holds none. Doing the CSG this way
needs no separate step, and hidden faces fall out later from the portals.
"""

from __future__ import annotations

import sys
from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np

from brushwork.bsp.brushes import Brush, PlaneTable
from brushwork.formats import contents as C
from brushwork.geometry.winding import base_winding, clip_winding, split_winding
from brushwork.progress import Reporter

SPLIT_EPSILON = 0.01    # a brush piece this close to a plane is on it, not split by it
WINDING_EPSILON = 0.001
MAX_NODE_SIZE = 1024.0  # larger nodes are split at an axial plane near their middle
MAX_CANDIDATES = 256    # planes scored at one node


class Fragment:
    """A convex piece of a brush: the sides left after the splits above it."""

    __slots__ = ("brush", "maxs", "mins", "onnode", "planes", "sides", "verts", "windings")

    def __init__(self, brush: Brush, planes: list[int], windings: list[np.ndarray],
                 sides: list[int], onnode: list[bool], verts: np.ndarray | None = None) -> None:
        self.brush = brush
        self.planes = planes
        self.windings = windings
        self.sides = sides          # index into brush.sides, or -1 for a cut made by a split
        self.onnode = onnode        # this side's plane is already a node above
        self.verts = np.concatenate(windings) if verts is None else verts
        self.mins = self.verts.min(axis=0)
        self.maxs = self.verts.max(axis=0)

    @classmethod
    def from_brush(cls, brush: Brush) -> Fragment:
        # only the hint sides of a hint brush split; its other sides count as used
        onnode = [brush.hint and s.kind != "hint" for s in brush.sides]
        return cls(brush, [s.planenum for s in brush.sides], [s.winding for s in brush.sides],
                   list(range(len(brush.sides))), onnode)

    def marked(self, pair: int) -> Fragment:
        """This piece with its sides on the plane pair counted as used."""
        if not any((p >> 1) == pair and not o for p, o in zip(self.planes, self.onnode)):
            return self
        onnode = [o or (p >> 1) == pair for p, o in zip(self.planes, self.onnode)]
        return Fragment(self.brush, self.planes, self.windings, self.sides, onnode, self.verts)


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
        self.mins = np.zeros(3)
        self.maxs = np.zeros(3)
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


def split_fragment(frag: Fragment, pn: int, planes: PlaneTable,
                   dv: np.ndarray | None = None) -> tuple[Fragment | None, Fragment | None]:
    """Cut a brush piece by plane `pn`: (front piece, back piece), either may be None."""
    n = planes.normal(pn)
    d = planes.dist(pn)
    if dv is None:
        dv = frag.verts @ n - d
    dmax = float(dv.max())
    dmin = float(dv.min())
    pair = pn >> 1
    if dmax < SPLIT_EPSILON:
        return None, frag.marked(pair)
    if dmin > -SPLIT_EPSILON:
        return frag.marked(pair), None
    # the new side where the plane cuts through the piece
    mid = base_winding(n, d)
    for p in frag.planes:
        mid = clip_winding(mid, planes.normal(p), planes.dist(p), 0.0)
        if mid.shape[0] < 3:
            break
    if mid.shape[0] < 3:
        # the plane only grazes the piece: it belongs to the side it mostly lies on
        return (frag.marked(pair), None) if dmax > -dmin else (None, frag.marked(pair))
    fp: list[int] = []
    fw: list[np.ndarray] = []
    fs: list[int] = []
    fo: list[bool] = []
    bp: list[int] = []
    bw: list[np.ndarray] = []
    bs: list[int] = []
    bo: list[bool] = []
    for p, w, s, o in zip(frag.planes, frag.windings, frag.sides, frag.onnode):
        f, b = split_winding(w, n, d, WINDING_EPSILON)
        if f.shape[0] >= 3:
            fp.append(p)
            fw.append(f)
            fs.append(s)
            fo.append(o or (p >> 1) == pair)
        if b.shape[0] >= 3:
            bp.append(p)
            bw.append(b)
            bs.append(s)
            bo.append(o or (p >> 1) == pair)
    # Thin pieces are kept: a sliver of solid dropped here would leave a sheet of empty
    # space between two brushes, and the flood would find a leak through it.
    if len(fw) < 3:
        return None, frag.marked(pair)
    if len(bw) < 3:
        return frag.marked(pair), None
    # the cut: the back piece's new side faces along the plane, the front piece's against it
    fp.append(pn ^ 1)
    fw.append(mid[::-1].copy())
    fs.append(-1)
    fo.append(True)
    bp.append(pn)
    bw.append(mid)
    bs.append(-1)
    bo.append(True)
    return Fragment(frag.brush, fp, fw, fs, fo), Fragment(frag.brush, bp, bw, bs, bo)


class TreeBuilder:
    """Builds the tree of one model's brushes."""

    def __init__(self, planes: PlaneTable, reporter: Reporter,
                 exposed: Collection[tuple[int, int, int]] = ()) -> None:
        self.planes = planes
        self.reporter = reporter
        self.exposed = exposed
        self._work = 0.0      # share of the step's total done (see `build`)
        self._shown = 0
        self.node_count = 0
        self.splits = 0
        self.leaves: list[Node] = []
        self.chose_detail = False

    # candidate planes ------------------------------------------------------------------------
    def choose_plane(self, frags: list[Fragment]) -> int:
        """The splitting plane for a node, or -1 when every side has been used (a leaf)."""
        seen = self.exposed
        hint: dict[int, int] = {}
        exposed: dict[int, int] = {}
        structural: dict[int, int] = {}
        detail: dict[int, int] = {}
        for f in frags:
            b = f.brush
            if all(f.onnode) and b.contents == C.SOLID and not b.detail:
                # the node lies wholly inside a solid brush: splitting it further, on the
                # sides of brushes buried in this one, could only make more solid leaves
                return -1
        for f in frags:
            b = f.brush
            target = hint if b.hint else (detail if b.detail else structural)
            for p, o, s in zip(f.planes, f.onnode, f.sides):
                if not o:
                    if (s >= 0 and seen and target is structural
                            and (b.entity, b.number, s) in seen):
                        exposed[p] = exposed.get(p, 0) + 1
                    target[p] = target.get(p, 0) + 1
        # hints first; then the sides that faces were made from in a first pass, whose
        # planes divide rooms from walls; then the rest of the structure; detail last
        for cand in (hint, exposed, structural, detail):
            if cand:
                self.chose_detail = cand is detail
                if len(frags) == 1:
                    return next(iter(cand))  # nothing else to split: any side will do
                return self._best(frags, cand)
        return -1

    def _best(self, frags: list[Fragment], cand: dict[int, int]) -> int:
        planes = self.planes
        # the facing count is over both orientations of a plane
        facing: dict[int, int] = {}
        orient: dict[int, int] = {}
        for p, c in cand.items():
            facing[p >> 1] = facing.get(p >> 1, 0) + c
            orient.setdefault(p >> 1, p)
        keys = sorted(facing)
        mins = np.array([f.mins for f in frags])
        maxs = np.array([f.maxs for f in frags])
        size = maxs.max(axis=0) - mins.min(axis=0)
        axis = int(np.argmax(size))
        if size[axis] > MAX_NODE_SIZE:
            axial = [k for k in keys if planes.types[2 * k] == axis]
            if axial:
                return self._best_axial(frags, axial, orient, mins, maxs, axis)
        if len(keys) > MAX_CANDIDATES:
            # keep the planes that the most sides lie on; a few splits more are cheap
            keys = sorted(keys, key=lambda k: (-facing[k], k))[:MAX_CANDIDATES]
            keys.sort()
        pn = np.array([2 * k for k in keys])
        normals = planes.normal_array[pn]
        dists = planes.dist_array[pn]
        counts = np.array([len(f.verts) for f in frags])
        starts = np.zeros(len(frags), dtype=np.int64)
        np.cumsum(counts[:-1], out=starts[1:])
        verts = np.concatenate([f.verts for f in frags])
        dv = verts @ normals.T - dists
        dmin = np.minimum.reduceat(dv, starts, axis=0)
        dmax = np.maximum.reduceat(dv, starts, axis=0)
        front = (dmin > -SPLIT_EPSILON).sum(axis=0)
        back = (dmax < SPLIT_EPSILON).sum(axis=0)
        split = len(frags) - front - back
        face = np.array([facing[k] for k in keys])
        value = 5 * face - 5 * split - np.abs(front - back)
        axial_bonus = np.array([planes.types[2 * k] < 3 for k in keys])
        value = value + 5 * axial_bonus
        best = int(np.argmax(value))
        return orient[keys[best]]

    def _best_axial(self, frags, keys, orient, mins, maxs, axis) -> int:
        planes = self.planes
        d = np.array([planes.dists[2 * k] for k in keys])
        lo = np.sort(mins[:, axis])
        hi = np.sort(maxs[:, axis])
        back = np.searchsorted(hi, d + SPLIT_EPSILON, side="left")
        front = len(frags) - np.searchsorted(lo, d - SPLIT_EPSILON, side="right")
        split = len(frags) - front - back
        value = -5 * split - np.abs(front - back)
        best = int(np.argmax(value))
        return orient[keys[best]]

    # building --------------------------------------------------------------------------------
    def build(self, frags: list[Fragment]) -> Node:
        """The tree over `frags`. Progress: the step's total (the pieces' sides) is shared
        out down the tree, each node's share split between its children by their sides, and
        a leaf reports its share; so the count ends at the total and never passes it."""
        head = Node()
        self.node_count += 1
        stack = [(head, frags, float(sum(len(f.planes) for f in frags)))]
        while stack:
            node, frags, share = stack.pop()
            pn = self.choose_plane(frags)
            if pn < 0:
                self._make_leaf(node, frags)
                self._progress(share)
                continue
            node.planenum = pn
            node.detail_split = self.chose_detail
            n = self.planes.normal(pn)
            d = self.planes.dist(pn)
            front: list[Fragment] = []
            back: list[Fragment] = []
            if frags:
                verts = np.concatenate([f.verts for f in frags])
                dv_all = verts @ n - d
                pos = 0
                for f in frags:
                    k = len(f.verts)
                    dv = dv_all[pos:pos + k]
                    pos += k
                    fr, bk = split_fragment(f, pn, self.planes, dv)
                    if fr is not None and bk is not None:
                        self.splits += 1
                    if fr is not None:
                        front.append(fr)
                    if bk is not None:
                        back.append(bk)
            children = [Node(), Node()]
            self.node_count += 2
            for c in children:
                c.parent = node
            node.children = children
            node.fragments = []
            nf = sum(len(f.planes) for f in front)
            nb = sum(len(f.planes) for f in back)
            front_share = share * nf / (nf + nb) if nf + nb else share / 2
            stack.append((children[1], back, share - front_share))
            stack.append((children[0], front, front_share))
        return head

    def _progress(self, share: float) -> None:
        self._work += share
        whole = int(self._work + 1e-6)
        if self.reporter is not None and whole > self._shown:
            self.reporter.advance(whole - self._shown)
            self._shown = whole

    def _make_leaf(self, node: Node, frags: list[Fragment]) -> None:
        node.planenum = -1
        node.fragments = frags
        best = C.EMPTY
        structural_solid = False
        for f in frags:
            c = f.brush.contents
            if C.PRIORITY[c] > C.PRIORITY[best]:
                best = c
            if c in (C.SOLID, C.SKY) and not f.brush.detail:
                structural_solid = True
        node.contents = best
        node.detail = best == C.SOLID and not structural_solid
        self.leaves.append(node)


def build_tree(brushes: list[Brush], planes: PlaneTable, reporter: Reporter,
               step: str = "tree", include_clip: bool = False,
               exposed: Collection[tuple[int, int, int]] = ()) -> Tree:
    """The brush BSP of one model. Leaves keep the brush pieces they lie inside.

    Clip brushes only stop movement: they are left out unless `include_clip` (the hulls).
    `exposed` names the brush sides (entity, brush number, side) that a first pass made
    faces from (`FaceSet.exposed`): their planes are split on first."""
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10000))
    frags = [Fragment.from_brush(b) for b in brushes if include_clip or not b.clip]
    total = sum(len(f.planes) for f in frags)
    reporter.begin(step, total)
    builder = TreeBuilder(planes, reporter, exposed)
    head = builder.build(frags)
    reporter.end()
    if frags:
        mins = np.min([f.mins for f in frags], axis=0)
        maxs = np.max([f.maxs for f in frags], axis=0)
    else:
        mins = np.zeros(3)
        maxs = np.zeros(3)
    return Tree(head=head, planes=planes, mins=mins, maxs=maxs, leaves=builder.leaves,
                node_count=builder.node_count, splits=builder.splits)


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
