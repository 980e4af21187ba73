"""Face merging and lightmap subdivision.

The tree cuts faces wherever a splitting plane crosses them, so a wall ends up as many
pieces; merging joins coplanar pieces of one texture back into larger convex polygons (fewer
faces, edges and lightmaps), as Quake's qbsp does in TryMerge / MergeFaceToList. Quake
engines then refuse a lightmap wider than 17 luxels (extents over 256 texels), so every lit
face is cut along lines of constant s and t until its lightmap stays within the limit.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, replace

import numpy as np

from brushwork import contents as C
from brushwork.face_kernel import lightmap_widths, subdivide_winding, try_merge, weld_points

POINT_EPSILON = 0.01        # points closer than this are the same point
CONTINUOUS_EPSILON = 0.001  # a corner this close to straight is dropped when merging
LUXEL_TOLERANCE = 0.02      # texels: an end this close to a luxel line counts as past it
SPLIT_EPSILON = 0.001


@dataclass
class Face:
    planenum: int          # PlaneTable index whose normal is the face's front (the side it is seen from)
    texinfo: int
    winding: np.ndarray    # (n,3) float64, clockwise seen from the front
    node: int              # the tree node whose plane the face lies on; faces of different nodes never merge
    leaves: list[int]      # leaves the face is seen from (to build each leaf's marksurfaces); merging unions them (sorted, unique)
    contents: int = 0      # contents on its front side; faces with different contents never merge


def _flatten(faces: list[Face]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    counts = np.fromiter((len(f.winding) for f in faces), dtype=np.int64, count=len(faces))
    starts = np.zeros(len(faces), dtype=np.int64)
    if len(faces) > 1:
        np.cumsum(counts[:-1], out=starts[1:])
    pts = (np.concatenate([np.asarray(f.winding, dtype=np.float64).reshape(-1, 3) for f in faces])
           if faces else np.zeros((0, 3)))
    return pts, starts, counts


def _add(wpts: dict, wids: dict, edge_map: dict, fid: int, p: np.ndarray,
         ids: np.ndarray) -> None:
    """Put a polygon in the group's tables, its directed edges in the edge map."""
    wpts[fid] = p
    wids[fid] = ids
    il = ids.tolist()
    n = len(il)
    for k in range(n):
        edge_map[(il[k], il[(k + 1) % n])].append(fid)


def merge_faces(faces: list[Face], planes) -> list[Face]:
    """Join faces of one node, plane, texture and contents that share an edge, as long as
    the joined polygon stays convex; repeat until nothing more joins.

    The result keeps the input's order: a merged face stands where the earliest of its
    pieces stood, so faces that were grouped by node stay grouped.
    """
    if not faces:
        return []
    pts, starts, counts = _flatten(faces)
    pids, _reps = weld_points(pts, np.zeros(len(pts), dtype=np.int64), POINT_EPSILON)

    groups: dict[tuple, list[int]] = defaultdict(list)
    for i, f in enumerate(faces):
        groups[(f.node, f.planenum, f.texinfo, f.contents)].append(i)

    results: list[tuple[int, Face]] = []  # (rank, face)
    for (_node, planenum, _ti, _c), members in groups.items():
        if len(members) == 1:
            i = members[0]
            results.append((i, faces[i]))
            continue
        normal = np.ascontiguousarray(planes.normal(planenum), dtype=np.float64)
        wpts: dict[int, np.ndarray] = {}
        wids: dict[int, np.ndarray] = {}
        rank: dict[int, int] = {}
        leaves: dict[int, set[int]] = {}
        edge_map: dict[tuple[int, int], list[int]] = defaultdict(list)

        for i in members:
            s, c = starts[i], counts[i]
            _add(wpts, wids, edge_map, i, pts[s:s + c], pids[s:s + c])
            rank[i] = i
            leaves[i] = set(faces[i].leaves)
        next_id = len(faces)
        queue = list(reversed(members))  # used as a stack: merge results first
        while queue:
            f = queue.pop()
            if f not in wpts:
                continue
            il = wids[f].tolist()
            n = len(il)
            merged_into = -1
            for k in range(n):
                a, b = il[k], il[(k + 1) % n]
                cands = edge_map.get((b, a))
                if not cands:
                    continue
                for g in cands:
                    if g == f or g not in wpts:
                        continue
                    mp, mi = try_merge(wpts[f], wids[f], wpts[g], wids[g], normal,
                                       CONTINUOUS_EPSILON)
                    if len(mi) == 0:
                        continue
                    h = next_id
                    next_id += 1
                    rank[h] = min(rank[f], rank[g])
                    leaves[h] = leaves[f] | leaves[g]
                    del wpts[f], wids[f], wpts[g], wids[g]
                    _add(wpts, wids, edge_map, h, mp, mi)
                    merged_into = h
                    break
                if merged_into >= 0:
                    break
            if merged_into >= 0:
                queue.append(merged_into)
        proto = faces[members[0]]
        for fid, p in wpts.items():
            if fid < len(faces):
                results.append((rank[fid], faces[fid]))
            else:
                results.append((rank[fid], replace(proto, winding=np.array(p, dtype=np.float64),
                                                   leaves=sorted(leaves[fid]))))
    results.sort(key=lambda r: r[0])
    return [f for _r, f in results]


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
    nti = len(texinfo.vecs)
    all_vecs = np.array(texinfo.vecs, dtype=np.float64).reshape(nti, 2, 4)
    flags = np.asarray(texinfo.flags, dtype=np.int64)
    tis = np.fromiter((f.texinfo for f in faces), dtype=np.int64, count=len(faces))
    pts, starts, counts = _flatten(faces)
    vecs = np.ascontiguousarray(all_vecs[tis])
    widths = lightmap_widths(pts, starts, counts, vecs, LUXEL_TOLERANCE)
    lit = (flags[tis] & C.TEX_SPECIAL) == 0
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
