"""Walking a compiled level's BSP tree: the leaf of a point, the leaves a segment crosses.

Tests use these to check a PVS against straight lines of sight; the viewer can use
`point_leaf` to find the camera's leaf.
"""

from __future__ import annotations

import numpy as np

from brushwork.formats.bspfile import Bsp

EPSILON = 0.01


def point_leaf(bsp: Bsp, point, model: int = 0) -> int:
    """The index (into bsp.leaves) of the leaf holding `point`, as the engine finds it."""
    planes = bsp.planes
    node = int(bsp.models[model]["headnode"][0])
    x = np.asarray(point, dtype=np.float64)
    while node >= 0:
        nd = bsp.nodes[node]
        pl = planes[int(nd["planenum"])]
        d = float(x @ pl["normal"].astype(np.float64)) - float(pl["dist"])
        node = int(nd["children"][0] if d >= 0 else nd["children"][1])
    return -node - 1


def segment_leaves(bsp: Bsp, p1, p2, model: int = 0, epsilon: float = EPSILON) -> set[int]:
    """Every leaf the segment p1-p2 passes through or grazes (within `epsilon` of a plane
    both sides count), as indices into bsp.leaves."""
    out: set[int] = set()
    planes = bsp.planes
    normals = planes["normal"].astype(np.float64)
    dists = planes["dist"].astype(np.float64)
    children = bsp.nodes["children"]
    planenums = bsp.nodes["planenum"]
    stack = [(int(bsp.models[model]["headnode"][0]), np.asarray(p1, np.float64),
              np.asarray(p2, np.float64))]
    while stack:
        node, a, b = stack.pop()
        if node < 0:
            out.add(-node - 1)
            continue
        pn = int(planenums[node])
        n, dist = normals[pn], dists[pn]
        da = float(a @ n) - dist
        db = float(b @ n) - dist
        front, back = int(children[node][0]), int(children[node][1])
        if da >= epsilon and db >= epsilon:
            stack.append((front, a, b))
        elif da < -epsilon and db < -epsilon:
            stack.append((back, a, b))
        elif abs(da - db) < 1e-12:
            stack.append((front, a, b))
            stack.append((back, a, b))
        else:
            # the part on each side, each reaching `epsilon` past the plane
            t_minus = (da + epsilon) / (da - db)   # where the distance is -epsilon
            t_plus = (da - epsilon) / (da - db)    # where it is +epsilon
            if da > db:
                pieces = ((front, 0.0, t_minus), (back, t_plus, 1.0))
            else:
                pieces = ((front, t_minus, 1.0), (back, 0.0, t_plus))
            for child, lo, hi in pieces:
                lo, hi = max(lo, 0.0), min(hi, 1.0)
                if lo <= hi:
                    stack.append((child, a + (b - a) * lo, a + (b - a) * hi))
    return out
