"""Shared vertices and edges for the faces, with T-junctions mended.

Where a large face meets two smaller ones along one edge, the small faces' common corner
lies on the large face's edge but is not one of its corners; the renderer's round-off then
opens a hairline crack there. Inserting that vertex into the large face's outline closes
it. Edges are then shared the way Quake engines expect: an edge is used at most once in
each direction, and only by faces of the same contents and model.

Note: Quake's software renderer draws at most 64 vertices a face; mending can push a face
past that (modern engines do not mind), and such faces are kept as they are.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from brushwork.bsp.kernels import mend_tjunctions, pair_edges, weld_points
from brushwork.bsp.merge import Face

WELD_EPSILON = 0.01     # points closer than this become one vertex
LINE_EPSILON = 0.02     # a vertex this close to an edge's line lies on the edge
END_EPSILON = 0.01      # ... when further than this from both ends
SNAP_EPSILON = 0.001    # coordinates this close to a whole number become that number
GRID_CELL = 64.0        # cell size of the vertex grid used to find vertices near an edge


@dataclass
class EdgeData:
    vertices: np.ndarray     # (V,3) float64, unique (welded within 0.01)
    edges: np.ndarray        # (E,2) int64, edge 0 is a dummy (0,0) as Quake requires
    surfedges: np.ndarray    # (S,) int32: +e means edge e from v[0] to v[1], -e from v[1] to v[0]
    face_first: np.ndarray   # (F,) int64, first surfedge of each face
    face_count: np.ndarray   # (F,) int64, number of surfedges of each face
    tjunctions_fixed: int    # how many vertices were inserted into edges


def build_edges(faces: list[Face], model: Sequence[int] | np.ndarray | None = None) -> EdgeData:
    """Weld the faces' points into vertices, mend T-junctions, and share edges.

    `model` gives each face's model (brush entity); faces of different models never share
    vertices, T-junction vertices or edges (a door must not be stitched to the wall it
    moves away from). Without it all faces count as one model. Each face keeps its point
    order (clockwise seen from the front); face i's outline is surfedges
    face_first[i] : face_first[i] + face_count[i]. A face that welding shrinks below three
    vertices (one with edges shorter than 0.01) gets a count below 3: drop such faces
    before calling (`winding.is_tiny`).
    """
    nf = len(faces)
    if nf == 0:
        return EdgeData(np.zeros((0, 3)), np.zeros((1, 2), dtype=np.int64),
                        np.zeros(0, dtype=np.int32), np.zeros(0, dtype=np.int64),
                        np.zeros(0, dtype=np.int64), 0)
    counts = np.fromiter((len(f.winding) for f in faces), dtype=np.int64, count=nf)
    starts = np.zeros(nf, dtype=np.int64)
    np.cumsum(counts[:-1], out=starts[1:])
    pts = np.concatenate([f.winding for f in faces]).astype(np.float64, copy=False)
    fgroup = (np.zeros(nf, dtype=np.int64) if model is None
              else np.asarray(model, dtype=np.int64).reshape(nf))
    pgroup = np.repeat(fgroup, counts)

    pids, reps = weld_points(pts, pgroup, WELD_EPSILON)
    verts = pts[reps].copy()
    vgroup = pgroup[reps].copy()
    rounded = np.round(verts)
    snap = np.abs(verts - rounded) < SNAP_EPSILON
    verts[snap] = rounded[snap]

    ids, fstart, flen, fixed = mend_tjunctions(verts, vgroup, pids, starts, counts, fgroup,
                                               GRID_CELL, LINE_EPSILON, END_EPSILON)

    # every use of an edge: face f's k-th vertex to its next
    nxt = np.arange(len(ids), dtype=np.int64) + 1
    ends = fstart + flen  # one past each face's last vertex
    has = flen > 0
    nxt[ends[has] - 1] = fstart[has]
    use_a = ids
    use_b = ids[nxt] if len(ids) else ids
    fcontents = np.fromiter((f.contents for f in faces), dtype=np.int64, count=nf)
    ucontents = np.repeat(fcontents, flen)
    lo = np.minimum(use_a, use_b)
    hi = np.maximum(use_a, use_b)
    useno = np.arange(len(ids), dtype=np.int64)
    order = np.lexsort((useno, ucontents, hi, lo))
    same = np.zeros(len(ids), dtype=np.bool_)
    if len(ids) > 1:
        so_lo, so_hi, so_c = lo[order], hi[order], ucontents[order]
        same[1:] = (so_lo[1:] == so_lo[:-1]) & (so_hi[1:] == so_hi[:-1]) & (so_c[1:] == so_c[:-1])
    edges, surf = pair_edges(use_a, use_b, order.astype(np.int64), same)
    return EdgeData(vertices=verts, edges=edges, surfedges=surf, face_first=fstart,
                    face_count=flen, tjunctions_fixed=int(fixed))


def face_points(data: EdgeData, i: int) -> np.ndarray:
    """The outline of face i as the edges give it (what an engine will draw)."""
    s = data.surfedges[data.face_first[i]:data.face_first[i] + data.face_count[i]]
    e = data.edges[np.abs(s)]
    v = np.where(s >= 0, e[:, 0], e[:, 1])
    return data.vertices[v]
