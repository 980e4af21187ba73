"""The faces stage: the visible faces of the level, taken from the portals.

A face is wherever a portal separates space you can stand in from something you see: solid,
sky, or the surface of a liquid. Its polygon is the portal's, its texture the brush side's
that lies on the portal's plane. Faces buried in solid, or seen only from the filled
outside, never get made: there is no portal for them. The faces are then merged, cut to the
lightmap limit, and given shared vertices and edges (`merge`, `tjunc`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from brushwork.bsp.merge import Face
from brushwork.bsp.portals import Portal
from brushwork.bsp.tree import Node
from brushwork.formats import contents as C
from brushwork.progress import Reporter

# One brush side: (entity, brush number within it, side index): what the second tree pass
# asks of the first (see `FaceSet.exposed` and `bsp.tree.build_tree`).
SideKey = tuple[int, int, int]


@dataclass
class FaceSet:
    """What the faces step makes from a tree's portals."""

    faces: list[Face]
    missing: int = 0   # portals that should make a face but have no brush side on their plane
    exposed: set[SideKey] = field(default_factory=set)   # sides a face was made from (drawn
                                                          # or not): they divide space worth it


def _seen_through(c: int) -> bool:
    return c in (C.EMPTY, C.WATER, C.SLIME, C.LAVA)


def _find_side(leaf: Node, pn: int):
    """The brush side of the leaf's brushes on plane `pn` (facing out of the leaf), as
    (brush, side index).

    Pieces that give the leaf its contents come first; a side the tree cut from a larger
    one still carries the original side's texture. None when no piece has a side there
    (the caller then takes the side facing most nearly the same way).
    """
    for f in leaf.fragments:
        if f.brush.contents != leaf.contents:
            continue
        for p, s in zip(f.planes, f.sides):
            if p == pn and s >= 0:
                return f.brush, s
    for f in leaf.fragments:
        for p, s in zip(f.planes, f.sides):
            if p == pn and s >= 0:
                return f.brush, s
    return None


def _nearest_side(leaf: Node, normal: np.ndarray, planes):
    """(brush, side index) of the side of the leaf's brushes facing most nearly along
    `normal` (within about 8 degrees), or None."""
    best, best_dot = None, 0.99
    for f in leaf.fragments:
        if f.brush.contents != leaf.contents:
            continue
        for si, s in enumerate(f.brush.sides):
            d = float(planes.normal(s.planenum) @ normal)
            if d > best_dot:
                best, best_dot = (f.brush, si), d
    return best


def make_faces(portals: list[Portal], planes, reporter: Reporter,
               outside_is_empty: bool = False, step: str = "faces") -> FaceSet:
    """Faces from portals, with the brush sides they were made from."""
    faces: list[Face] = []
    exposed: set[SideKey] = set()
    missing = 0
    reporter.begin(step, len(portals))
    for p in portals:
        reporter.advance()
        if p.onnode is None or len(p.nodes) != 2:
            continue
        a, b = p.nodes
        if (a.is_outside_node or b.is_outside_node) and not outside_is_empty:
            continue
        ca = C.EMPTY if a.is_outside_node else a.contents
        cb = C.EMPTY if b.is_outside_node else b.contents
        if ca == cb:
            continue
        node_index = p.onnode.index
        # (leaf whose brush side it is, leaf it is seen from, plane facing the viewer,
        #  whether it is also seen from the other side)
        todo = []
        if _seen_through(ca) and not _seen_through(cb):
            todo.append((b, a, p.planenum, False))
        elif _seen_through(cb) and not _seen_through(ca):
            todo.append((a, b, p.planenum ^ 1, False))
        elif _seen_through(ca) and _seen_through(cb):
            # a liquid surface, seen from above and from below: the stronger contents own it
            if C.PRIORITY[ca] > C.PRIORITY[cb]:
                todo.append((a, b, p.planenum ^ 1, True))
            else:
                todo.append((b, a, p.planenum, True))
        # (the owner is never the outside node: that one is empty, so always the viewer)
        for owner, viewer, pn, both in todo:
            found = _find_side(owner, pn) or _nearest_side(owner, planes.normal(pn), planes)
            if found is None:
                missing += 1
                continue
            brush, si = found
            side = brush.sides[si]
            exposed.add((brush.entity, brush.number, si))
            if not side.visible:
                continue
            # the portal's winding faces nodes[0]; a face seen from nodes[1] is turned round
            w = p.winding if pn == p.planenum else p.winding[::-1].copy()
            faces.append(Face(planenum=pn, texinfo=side.texinfo, winding=w, node=node_index,
                              leaves=[viewer.index], contents=viewer.contents))
            if both:
                faces.append(Face(planenum=pn ^ 1, texinfo=side.texinfo, winding=w[::-1].copy(),
                                  node=node_index, leaves=[owner.index],
                                  contents=owner.contents))
    reporter.end()
    return FaceSet(faces=faces, missing=missing, exposed=exposed)
