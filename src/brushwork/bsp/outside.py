"""The outside stage: flood from the entities, find leaks, fill the void.

Every point entity marks the leaf it stands in. A flood through the portals that are not
blocked by solid structure (or sky) spreads from those leaves. If it reaches the outside
node the level leaks: the shortest chain of portals from the entity to the void is written
as a point file. Otherwise every leaf the flood did not reach is outside the level and is
filled solid, so no face is made for it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from brushwork.bsp.brushes import origin_brush_center
from brushwork.bsp.tree import Node, Tree, iter_nodes
from brushwork.formats import contents as C
from brushwork.formats.keyvalues import key_number, key_vector
from brushwork.formats.mapfile import MapEntity
from brushwork.progress import Reporter

PTS_SPACING = 4.0  # units between points of the leak trail
ON_PLANE = 1e-6    # an entity origin this close to a node plane lies on it


@dataclass
class Occupant:
    entity: int
    classname: str
    origin: np.ndarray
    leaf: Node


@dataclass
class FloodResult:
    leaked: bool
    leak_entity: Occupant | None = None
    leak_points: np.ndarray | None = None   # the trail, entity first, void last
    filled: int = 0                         # leaves filled as outside
    occupants: int = 0


def entity_origin(ent: MapEntity) -> np.ndarray | None:
    """The entity's origin, None when it has none; a malformed one is an error at it."""
    origin = key_vector(ent.keys, "origin")
    return None if origin is None else np.array(origin)


def _no_fill(ent: MapEntity) -> bool:
    """Entities a mapper may leave in the void on purpose (`_nofill`, light grid hints)."""
    return any(int(key_number(ent.keys, key, 0.0)) for key in ("_nofill", "_lightgrid_hint"))


def occupant_leaf(node: Node, point: np.ndarray, planes, prefer_sealing: bool = True) -> Node:
    """The leaf an entity occupies. A point exactly on a node's plane touches both sides:
    it takes the one that seals when `prefer_sealing` (a light set flush on the outer face
    of a wall is not in the void), else the open one (a player start on a hull's floor)."""
    while not node.is_leaf:
        d = float(planes.normal(node.planenum) @ point) - planes.dist(node.planenum)
        if d > ON_PLANE:
            node = node.children[0]
        elif d < -ON_PLANE:
            node = node.children[1]
        else:
            front = occupant_leaf(node.children[0], point, planes, prefer_sealing)
            back = occupant_leaf(node.children[1], point, planes, prefer_sealing)
            return front if front.opaque == prefer_sealing else back
    return node


def find_occupants(entities: list[MapEntity], tree: Tree,
                   prefer_sealing: bool = True) -> list[Occupant]:
    """Entities and their leaves: info_player_start first, then the rest in file order.

    Every entity with an origin occupies the leaf there, brush entities too (their origin
    key or origin brush), except those at (0 0 0), which is where a brush entity without
    one sits, and those marked `_nofill`. A level with no occupant is not flooded at all.
    """
    found: list[Occupant] = []
    for ei, origin in occupant_points(entities):
        leaf = occupant_leaf(tree.head, origin, tree.planes, prefer_sealing)
        if leaf.opaque:
            continue
        found.append(Occupant(ei, entities[ei].keys.get("classname", ""), origin, leaf))
    found.sort(key=lambda o: (o.classname != "info_player_start", o.entity))
    return found


def occupant_points(entities: list[MapEntity]) -> list[tuple[int, np.ndarray]]:
    """(entity number, origin) of every entity that occupies a leaf (see find_occupants)."""
    out = []
    for ei, ent in enumerate(entities):
        if ei == 0:
            continue
        origin = entity_origin(ent)
        if origin is None and ent.brushes:
            origin = origin_brush_center(ent)
        if origin is None or np.all(np.abs(origin) < 1e-4) or _no_fill(ent):
            continue
        out.append((ei, origin))
    return out


def _passable(a: Node, b: Node) -> bool:
    return not a.opaque and not b.opaque


def flood_outside(tree: Tree, outside: Node, entities: list[MapEntity],
                  reporter: Reporter, fill: bool = True,
                  prefer_sealing: bool = True) -> FloodResult:
    """Flood from the entities; on a leak return the trail, else fill the outside solid."""
    reporter.begin("outside")
    occupants = find_occupants(entities, tree, prefer_sealing)
    result = FloodResult(leaked=False, occupants=len(occupants))
    if not occupants:
        reporter.warning("no entity in empty space: nothing to flood from, so the "
                         "outside is not filled (and no leak can be found)")
        reporter.end()
        return result
    # breadth-first from the void: the first occupied leaf reached is the nearest leak
    parent: dict[Node, tuple[Node, object]] = {outside: (outside, None)}
    queue = deque([outside])
    while queue:
        node = queue.popleft()
        for p in node.portals:
            other = p.other(node)
            if other in parent or other.opaque:
                continue
            if node is not outside and not _passable(node, other):
                continue
            parent[other] = (node, p)
            queue.append(other)
    leaking = [o for o in occupants if o.leaf in parent]
    if leaking:
        occ = leaking[0]
        result.leaked = True
        result.leak_entity = occ
        result.leak_points = _trail(occ, parent, outside, tree)
        reporter.end()
        return result
    # sealed: flood from the occupants, everything else is outside
    inside: set[Node] = set()
    queue = deque()
    for o in occupants:
        if o.leaf not in inside:
            inside.add(o.leaf)
            o.leaf.entity = o.entity
            queue.append(o.leaf)
    while queue:
        node = queue.popleft()
        for p in node.portals:
            other = p.other(node)
            if other in inside or other.is_outside_node or other.opaque:
                continue
            inside.add(other)
            queue.append(other)
    if fill:
        for leaf in tree.leaves:
            leaf.outside = leaf not in inside and not leaf.opaque
            if leaf.outside:
                leaf.contents = C.SOLID
                leaf.detail = False
                result.filled += 1
    reporter.end()
    return result


def _trail(occ: Occupant, parent, outside: Node, tree: Tree) -> np.ndarray:
    """Points from the entity through the portal centres to a point in the void."""
    stops = [occ.origin]
    node = occ.leaf
    last_portal = None
    while node is not outside:
        prev, portal = parent[node]
        stops.append(portal.winding.mean(axis=0))
        last_portal = portal
        node = prev
    # a last point beyond the level's bounds, straight out of the box portal
    if last_portal is not None:
        n = tree.planes.normal(last_portal.planenum)
        stops.append(stops[-1] - n * 32.0)
    pts = [stops[0]]
    for a, b in pairwise(stops):
        length = float(np.linalg.norm(b - a))
        steps = max(1, int(length // PTS_SPACING))
        for i in range(1, steps + 1):
            pts.append(a + (b - a) * (i / steps))
    return np.array(pts)


def prune_tree(head: Node) -> int:
    """Join sibling leaves of the same contents into their parent; returns leaves removed.

    The parent's region is convex, so the joined leaf is a proper leaf; the portal between
    the two goes, the others now lead to the parent. After the outside is filled this
    folds away whole solid subtrees, and it also undoes splits that brush planes made
    through open space, which would only give vis more leaves to work on.
    """
    removed = 0
    # children before parents: walk the nodes in reverse depth-first order
    order = [n for n in iter_nodes(head) if not n.is_leaf]
    for node in reversed(order):
        a, b = node.children
        if not (a.is_leaf and b.is_leaf):
            continue
        if a.contents != b.contents or a.detail != b.detail:
            continue
        portals: dict = {}
        for child in (a, b):
            for p in list(child.portals):
                if p.other(child) is (b if child is a else a):
                    p.remove()
                    continue
                child.portals.pop(p, None)
                p.nodes = [node if n is child else n for n in p.nodes]
                portals[p] = None
        node.portals = portals
        node.planenum = -1
        node.children = []
        node.fragments = a.fragments + b.fragments
        node.contents = a.contents
        node.detail = a.detail
        node.outside = a.outside and b.outside
        node.entity = a.entity if a.entity >= 0 else b.entity
        node.mins = np.minimum(a.mins, b.mins)
        node.maxs = np.maximum(a.maxs, b.maxs)
        removed += 1
    return removed
