"""Face merging and lightmap subdivision.

The tree cuts faces wherever a splitting plane crosses them, so a wall ends up as many
pieces; merging joins coplanar pieces of one texture back into larger convex polygons (fewer
faces, edges and lightmaps), as Quake's qbsp does in TryMerge / MergeFaceToList. Quake
engines then refuse a lightmap wider than 17 luxels (extents over 256 texels), so every lit
face is cut along lines of constant s and t until its lightmap is at most 16 luxels a side
(one to spare for the engine's float32 round-off).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from brushwork.bsp.kernels import lightmap_widths, merge_all, subdivide_winding, weld_points
from brushwork.formats import contents as C

POINT_EPSILON = 0.01        # points closer than this are the same point
CONTINUOUS_EPSILON = 0.001  # a corner this close to straight is dropped when merging
LUXEL_TOLERANCE = 0.02      # texels: an end this close to a luxel line counts as past it
SPLIT_EPSILON = 0.001


@dataclass
class Face:
    planenum: int          # PlaneTable index whose normal is the face's front (seen from there)
    texinfo: int
    winding: np.ndarray    # (n,3) float64, clockwise seen from the front
    node: int              # tree node whose plane the face lies on; faces of two nodes never merge
    leaves: list[int]      # leaves it is seen from (each leaf's marksurfaces); merging unions them
                           # (sorted, unique)
    contents: int = 0      # contents on its front side; faces with different contents never merge


def _flatten(windings: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    counts = np.fromiter((len(w) for w in windings), dtype=np.int64, count=len(windings))
    starts = np.zeros(len(windings), dtype=np.int64)
    if len(windings) > 1:
        np.cumsum(counts[:-1], out=starts[1:])
    pts = (np.concatenate(windings).astype(np.float64, copy=False)
           if windings else np.zeros((0, 3)))
    return pts, starts, counts


def plane_normals(planes, pnums: np.ndarray) -> np.ndarray:
    """The front normal of each face's plane, as one (F, 3) array."""
    arr = getattr(planes, "normal_array", None)
    if arr is not None:
        return np.ascontiguousarray(np.asarray(arr, dtype=np.float64)[pnums])
    uniq, inv = np.unique(pnums, return_inverse=True)
    table = np.array([planes.normal(int(i)) for i in uniq], dtype=np.float64).reshape(-1, 3)
    return np.ascontiguousarray(table[inv])


@dataclass
class Merged:
    """One polygon out of `merge_windings`: the input pieces it is made of (in input order;
    a piece that joined nothing is alone) and its winding (that piece's own array then)."""

    pieces: list[int]
    winding: np.ndarray


def merge_windings(windings: list[np.ndarray], group: np.ndarray,
                   normals: np.ndarray) -> list[Merged]:
    """Join polygons of one group (same plane, whose front normal is the piece's row of
    `normals`) that share an edge, as long as the joined polygon stays convex; repeat until
    nothing more joins. The result is in input order: a merged polygon stands where the
    earliest of its pieces stood."""
    n = len(windings)
    if n == 0:
        return []
    pts, starts, counts = _flatten(windings)
    pids, _reps = weld_points(pts, np.zeros(len(pts), dtype=np.int64), POINT_EPSILON)
    order = np.argsort(group, kind="stable")
    mpts, mstart, mlen, _alive, parent = merge_all(pts, pids, starts, counts, group, order,
                                                  normals, CONTINUOUS_EPSILON)
    if len(parent) == n:
        return [Merged([i], w) for i, w in enumerate(windings)]
    # the polygon each input piece ended up in
    root = parent.copy()
    while True:
        nxt = root[root]
        if np.array_equal(nxt, root):
            break
        root = nxt
    root = root[:n]
    out: list[Merged] = []
    members: dict[int, list[int]] = {}
    for i in np.flatnonzero(root != np.arange(n)).tolist():
        members.setdefault(int(root[i]), []).append(i)
    for i in np.flatnonzero(root == np.arange(n)).tolist():
        out.append(Merged([i], windings[i]))
    for r, idx in members.items():
        s, c = mstart[r], mlen[r]
        out.append(Merged(idx, mpts[s:s + c].copy()))
    out.sort(key=lambda m: m.pieces[0])
    return out


def merge_faces(faces: list[Face], planes) -> list[Face]:
    """Join faces of one node, plane, texture and contents that share an edge, as long as
    the joined polygon stays convex (`merge_windings`). Faces that merge with nothing are
    returned as they came; a merged face keeps its first piece's fields and the union of
    the pieces' leaves.
    """
    if not faces:
        return []
    nf = len(faces)
    keys: dict[tuple, int] = {}
    group = np.fromiter((keys.setdefault((f.node, f.planenum, f.texinfo, f.contents), len(keys))
                         for f in faces), dtype=np.int64, count=nf)
    pnums = np.fromiter((f.planenum for f in faces), dtype=np.int64, count=nf)
    merged = merge_windings([f.winding for f in faces], group, plane_normals(planes, pnums))
    if len(merged) == nf:
        return list(faces)
    out: list[Face] = []
    for m in merged:
        first = faces[m.pieces[0]]
        if len(m.pieces) == 1:
            out.append(first)
        else:
            leaves = sorted({leaf for i in m.pieces for leaf in faces[i].leaves})
            out.append(replace(first, winding=m.winding, leaves=leaves))
    return out


def subdivide_faces(faces: list[Face], planes, texinfo, max_luxels: int = 16) -> list[Face]:
    """Cut every lit face until its lightmap is at most `max_luxels` luxels a side
    (16 texels a luxel); sky and liquids (TEX_SPECIAL) are left whole.

    Cuts run along lines of constant s (then t), so skewed or scaled projections are cut
    where their own texture coordinates say. Lightmap width here is
    ceil(max_s/16) - floor(min_s/16) + 1, with ends within 0.02 texels of (but not exactly
    on) a luxel line counted as past it, so the engine's float32 sums cannot make a piece
    wider. Cuts fall half a luxel before the last luxel line a piece may reach (not on it),
    for the same reason: each piece covers 14 luxel cells, not 15. Pieces keep
    the face's other fields and stand where the face stood.
    """
    if max_luxels < 3:
        raise ValueError("max_luxels must be at least 3")
    if not faces:
        return []
    tis = np.fromiter((f.texinfo for f in faces), dtype=np.int64, count=len(faces))
    # only the projections these faces use (a model may be a handful of faces of thousands)
    used, inv = np.unique(tis, return_inverse=True)
    used_vecs = np.array([texinfo.vecs[i] for i in used.tolist()],
                         dtype=np.float64).reshape(len(used), 2, 4)
    used_flags = np.array([texinfo.flags[i] for i in used.tolist()], dtype=np.int64)
    pts, starts, counts = _flatten([f.winding for f in faces])
    vecs = np.ascontiguousarray(used_vecs[inv])
    widths = lightmap_widths(pts, starts, counts, vecs, LUXEL_TOLERANCE)
    lit = (used_flags[inv] & C.TEX_SPECIAL) == 0
    need = lit & (widths.max(axis=1) > max_luxels)
    if not need.any():
        return list(faces)
    out: list[Face] = []
    for i, f in enumerate(faces):
        if not need[i]:
            out.append(f)
            continue
        s, c = starts[i], counts[i]
        ppts, pcounts = subdivide_winding(np.ascontiguousarray(pts[s:s + c]), vecs[i],
                                          max_luxels, LUXEL_TOLERANCE, SPLIT_EPSILON)
        o = 0
        for pc in pcounts.tolist():
            out.append(replace(f, winding=ppts[o:o + pc].copy(), leaves=list(f.leaves)))
            o += pc
    return out
