"""Smoothed normals for `_phong` faces: a pillar of flat sides lit as if it were round.

ericw-tools' light calls it phong shading. Which faces are smoothed comes from the bsp
stage's side file (formats/texinfoflags: `_phong` on func_group and func_detail, whose
entities are merged away) and, as the reference also reads them, from the `_phong` and
`_phong_angle` keys of brush-model entities and worldspawn's `_phong_angle`; worldspawn
`_phong 0` turns smoothing off for the whole level.

A smoothed face takes as its neighbours the smoothed faces that share a vertex with it, of
the same `_phong_group` and the same special flag, whose normal is at most the smaller of
the two faces' angles away (`_phong_angle_concave` instead where the neighbour's middle is
in front of the face: a concave joint). The normal at each of its vertices is the sum of
the normals of the face and those neighbours that hold the vertex, each weighted by its
area and its corner's angle there, made unit length. A sample's normal is interpolated
across the face's fan of triangles from its first vertex (not made unit length again, as
the reference leaves it); a sample just off the face takes the nearest point's normal.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import Bsp
from brushwork.formats.contents import TEX_SPECIAL
from brushwork.formats.texinfoflags import DEFAULT_PHONG_ANGLE, read_flags
from brushwork.light.lights import number
from brushwork.light.surfaces import FaceGeometry
from brushwork.progress import Reporter

CONCAVE_EPSILON = 0.1    # units a neighbour's middle must be in front of the face


@dataclass
class Smoothing:
    """The smoothed faces of a level and their vertex normals."""

    curved: np.ndarray               # (nf,) bool: samples take interpolated normals
    vertex_normals: dict[int, np.ndarray]   # face -> (numedges, 3), in the face's order


def _lenient(ent, key: str, reporter: Reporter) -> float:
    """A smoothing key as a number; text that is none reads as 0 (as the reference reads
    it), with a warning."""
    try:
        return number(ent, key, 0.0)
    except BrushworkError as e:
        reporter.warning(f"{str(e).replace('error: ', '', 1)}; taken as 0")
        return 0.0


def face_settings(bsp: Bsp, bsp_path: str | os.PathLike, ents: list[dict[str, str]],
                  geo: FaceGeometry, reporter: Reporter):
    """Per face: (angle, concave angle, group) in degrees, and whether smoothing is on."""
    flags = read_flags(bsp_path, len(bsp.texinfo))
    nf = len(bsp.faces)
    # per texinfo, then gathered for the faces (a Python pass over texinfos, not faces)
    ti = geo.f_texinfo
    angle = np.array([p.angle for p in flags], np.float64)[ti].reshape(nf)
    concave = np.array([p.angle_concave for p in flags], np.float64)[ti].reshape(nf)
    group = np.array([p.group for p in flags], np.int64)[ti].reshape(nf)
    world = ents[0] if ents else {}
    by_model = {0: world}
    for ent in ents[1:]:
        m = ent.get("model", "")
        if m.startswith("*") and m[1:].isdigit() and 0 < int(m[1:]) < len(bsp.models):
            by_model[int(m[1:])] = ent
    for i, ent in by_model.items():
        resolved = _lenient(ent, "_phong_angle", reporter)
        if i > 0 and resolved == 0 and _lenient(ent, "_phong", reporter) > 0:
            resolved = DEFAULT_PHONG_ANGLE
        if resolved:
            m = bsp.models[i]
            first, count = int(m["firstface"]), int(m["numfaces"])
            angle[first:first + count] = min(max(round(resolved), 0), 255)
    allowed = _lenient(world, "_phong", reporter) != 0 if world.get("_phong", "").strip() \
        else True
    return angle, concave, group, allowed


def _face_vertex_ids(geo: FaceGeometry, f: int) -> np.ndarray:
    first, n = int(geo.f_firstedge[f]), int(geo.f_numedges[f])
    se = geo.surfedges[first:first + n]
    return np.where(se >= 0, geo.edge_v[np.abs(se), 0], geo.edge_v[np.abs(se), 1])


def _corner_angles(pts: np.ndarray) -> np.ndarray:
    """The polygon's angle at each vertex (radians; 0 where an edge has no length)."""
    prev = np.roll(pts, 1, axis=0) - pts
    nxt = np.roll(pts, -1, axis=0) - pts
    lp = np.linalg.norm(prev, axis=1)
    ln = np.linalg.norm(nxt, axis=1)
    prod = lp * ln
    cos = np.where(prod > 0, (prev * nxt).sum(axis=1) / np.where(prod > 0, prod, 1), 1.0)
    return np.where(prod > 0, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)


def smoothing(bsp: Bsp, bsp_path: str | os.PathLike, ents: list[dict[str, str]],
              geo: FaceGeometry, reporter: Reporter) -> Smoothing:
    """Which faces are smoothed, and the normals at their vertices."""
    nf = len(bsp.faces)
    angle, concave, group, allowed = face_settings(bsp, bsp_path, ents, geo, reporter)
    # `_phong_group` alone smooths at the default angle
    angle_eff = np.where((angle == 0) & (group != 0), DEFAULT_PHONG_ANGLE, angle)
    concave_eff = np.where(concave == 0, angle_eff, concave)
    wants = ((angle_eff != 0) | (concave_eff != 0)) & (geo.f_numedges >= 3)
    curved = (angle_eff != 0) & (geo.f_numedges >= 3) & allowed
    out = Smoothing(curved=curved, vertex_normals={})
    if not curved.any():
        return out
    special = (bsp.texinfo["flags"][geo.f_texinfo] & TEX_SPECIAL) != 0 if nf else \
        np.zeros(0, bool)
    candidates = np.flatnonzero(wants)
    verts_of = {int(f): _face_vertex_ids(geo, int(f)) for f in candidates}
    faces_at: dict[int, list[int]] = {}
    for f in candidates:
        for v in verts_of[int(f)]:
            faces_at.setdefault(int(v), []).append(int(f))
    corner = {f: _corner_angles(geo.verts[vs]) for f, vs in verts_of.items()}
    for f in np.flatnonzero(curved):
        f = int(f)
        n_f = geo.normal[f]
        near = {g for v in verts_of[f] for g in faces_at[int(v)] if g != f}
        members = [f]
        for g in sorted(near):
            if special[g] != special[f] or group[g] != group[f]:
                continue
            cave = float(n_f @ geo.centroid[g]) - float(geo.dist[f]) > CONCAVE_EPSILON
            limit = min(concave_eff[f], concave_eff[g]) if cave else \
                min(angle_eff[f], angle_eff[g])
            if float(n_f @ geo.normal[g]) >= math.cos(math.radians(limit)):
                members.append(g)
        sums = {int(v): np.zeros(3) for v in verts_of[f]}
        for g in members:
            weight = geo.area[g] * corner[g]
            for k, v in enumerate(verts_of[g]):
                acc = sums.get(int(v))
                if acc is not None and np.isfinite(weight[k]):
                    acc += geo.normal[g] * weight[k]
        normals = np.empty((len(verts_of[f]), 3))
        for k, v in enumerate(verts_of[f]):
            s = sums[int(v)]
            length = float(np.linalg.norm(s))
            normals[k] = s / length if length > 0 else n_f
        out.vertex_normals[f] = normals
    return out


def interpolate(pts: np.ndarray, normals: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Normals at points on (or just off) a convex polygon, from its vertex normals, over
    the fan of triangles from its first vertex; a point in no triangle takes the normal of
    the nearest point of the triangle it is least outside."""
    n = len(pts)
    a = pts[0]
    best = np.full(len(pos), -np.inf)
    out = np.repeat(normals[:1], len(pos), axis=0)
    for i in range(2, n):
        v0 = pts[i - 1] - a
        v1 = pts[i] - a
        d00 = v0 @ v0
        d01 = v0 @ v1
        d11 = v1 @ v1
        den = d00 * d11 - d01 * d01
        if den <= 1e-9 * max(d00 * d11, 1e-30):
            continue   # a triangle of no area
        v2 = pos - a
        d20 = v2 @ v0
        d21 = v2 @ v1
        b1 = (d11 * d20 - d01 * d21) / den
        b2 = (d00 * d21 - d01 * d20) / den
        b0 = 1.0 - b1 - b2
        bary = np.stack([b0, b1, b2], axis=1)
        worst = bary.min(axis=1)
        take = worst > best + 1e-9
        if not take.any():
            continue
        best = np.where(take, worst, best)
        clamped = np.maximum(bary[take], 0.0)
        clamped /= clamped.sum(axis=1, keepdims=True)
        out[take] = clamped @ np.stack([normals[0], normals[i - 1], normals[i]])
    return out


def point_normals(sm_faces: np.ndarray, first: np.ndarray, count: np.ndarray,
                  pos: np.ndarray, geo: FaceGeometry, smooth: Smoothing,
                  unit: bool = False) -> np.ndarray:
    """The normal of every point of every group (face): the face's, or interpolated on a
    smoothed face (made unit length with `unit`, as ambient occlusion wants)."""
    out = np.repeat(geo.normal[sm_faces], count, axis=0) if len(sm_faces) else \
        np.zeros((0, 3))
    if not smooth.vertex_normals:   # no face is smoothed: every point has its face's
        return np.ascontiguousarray(out)
    for j, f in enumerate(sm_faces):
        vn = smooth.vertex_normals.get(int(f))
        if vn is None or count[j] == 0:
            continue
        s = slice(int(first[j]), int(first[j] + count[j]))
        pts = geo.verts[_face_vertex_ids(geo, int(f))]
        # onto the face's plane (samples sit a unit in front of it)
        p = pos[s] - (pos[s] @ geo.normal[f] - geo.dist[f])[:, None] * geo.normal[f]
        n = interpolate(pts, vn, p)
        if unit:
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        out[s] = n
    return np.ascontiguousarray(out)
