"""Windings: convex polygons as (n, 3) float64 arrays, and the kernels that cut them.

A winding's points run clockwise seen from the front of its plane, so its normal is
cross(p0 - p1, p2 - p1), as in the Quake tools. Every stage that cuts polygons (brush sides,
tree splits, portals, faces) goes through `split_winding` and `clip_winding`, compiled with
numba because they run hundreds of thousands of times on a large level.
"""

from __future__ import annotations

import numpy as np

from brushwork.jit import njit

WORLD_SIZE = 65536.0  # half-size of the square a base winding starts from


@njit(cache=True, nogil=True)
def base_winding(normal: np.ndarray, dist: float) -> np.ndarray:
    """A square on the plane, large enough to cover any level."""
    ax = 0
    best = -1.0
    for i in range(3):
        a = abs(normal[i])
        if a > best:
            best = a
            ax = i
    # scalar arithmetic, not array expressions: the same sums, a fraction of the compile
    ux = 1.0 if ax == 2 else 0.0
    uy = 0.0
    uz = 0.0 if ax == 2 else 1.0
    d = ux * normal[0] + uy * normal[1] + uz * normal[2]
    ux = ux - d * normal[0]
    uy = uy - d * normal[1]
    uz = uz - d * normal[2]
    length = np.sqrt(ux * ux + uy * uy + uz * uz)
    ux = ux / length
    uy = uy / length
    uz = uz / length
    rx = (uy * normal[2] - uz * normal[1]) * WORLD_SIZE
    ry = (uz * normal[0] - ux * normal[2]) * WORLD_SIZE
    rz = (ux * normal[1] - uy * normal[0]) * WORLD_SIZE
    up = (ux * WORLD_SIZE, uy * WORLD_SIZE, uz * WORLD_SIZE)
    right = (rx, ry, rz)
    w = np.empty((4, 3))
    for k in range(3):
        org = normal[k] * dist
        w[0, k] = org - right[k] + up[k]
        w[1, k] = org + right[k] + up[k]
        w[2, k] = org + right[k] - up[k]
        w[3, k] = org - right[k] - up[k]
    return w


@njit(cache=True, nogil=True)
def split_winding(w: np.ndarray, normal: np.ndarray, dist: float, eps: float):
    """Cut a winding by a plane: (front part, back part); either may have no points.

    Points within `eps` of the plane go to both parts; a winding lying on the plane goes
    to neither (the caller decides where coplanar polygons belong).
    """
    n = w.shape[0]
    dists = np.empty(n + 1)
    sides = np.empty(n + 1, dtype=np.int8)
    nf = 0
    nb = 0
    for i in range(n):
        d = w[i, 0] * normal[0] + w[i, 1] * normal[1] + w[i, 2] * normal[2] - dist
        dists[i] = d
        if d > eps:
            sides[i] = 0
            nf += 1
        elif d < -eps:
            sides[i] = 1
            nb += 1
        else:
            sides[i] = 2
    if n == 0:
        return w[:0].copy(), w[:0].copy()
    dists[n] = dists[0]
    sides[n] = sides[0]
    if nf == 0 and nb == 0:
        return w[:0].copy(), w[:0].copy()
    if nf == 0:
        return w[:0].copy(), w.copy()
    if nb == 0:
        return w.copy(), w[:0].copy()
    front = np.empty((n + 4, 3))
    back = np.empty((n + 4, 3))
    fi = 0
    bi = 0
    for i in range(n):
        if sides[i] == 2:
            for k in range(3):
                front[fi, k] = w[i, k]
                back[bi, k] = w[i, k]
            fi += 1
            bi += 1
            continue
        if sides[i] == 0:
            for k in range(3):
                front[fi, k] = w[i, k]
            fi += 1
        else:
            for k in range(3):
                back[bi, k] = w[i, k]
            bi += 1
        if sides[i + 1] == 2 or sides[i + 1] == sides[i]:
            continue
        j = i + 1 if i + 1 < n else 0
        t = dists[i] / (dists[i] - dists[i + 1])
        for k in range(3):
            # exact values on axial planes avoid creeping round-off
            if normal[k] == 1.0:
                v = dist
            elif normal[k] == -1.0:
                v = -dist
            else:
                v = w[i, k] + t * (w[j, k] - w[i, k])
            front[fi, k] = v
            back[bi, k] = v
        fi += 1
        bi += 1
    return front[:fi].copy(), back[:bi].copy()


@njit(cache=True, nogil=True)
def clip_winding(w: np.ndarray, normal: np.ndarray, dist: float, eps: float) -> np.ndarray:
    """The part of a winding behind the plane (a winding on the plane is kept whole)."""
    n = w.shape[0]
    allon = True
    for i in range(n):
        d = w[i, 0] * normal[0] + w[i, 1] * normal[1] + w[i, 2] * normal[2] - dist
        if d > eps or d < -eps:
            allon = False
            break
    if allon:
        return w.copy()
    _front, back = split_winding(w, normal, dist, eps)
    return back


@njit(cache=True, nogil=True)
def brush_windings(normals: np.ndarray, dists: np.ndarray, eps: float):
    """The polygon of every side of a convex brush (the intersection of back half-spaces).

    Returns the points of all sides one after another and the count of each side; a side
    that the others clip away entirely has a count of zero.
    """
    m = normals.shape[0]
    counts = np.zeros(m, dtype=np.int64)
    out = np.empty((m * 16, 3))
    total = 0
    for i in range(m):
        w = base_winding(normals[i], dists[i])
        for j in range(m):
            if j == i or w.shape[0] == 0:
                continue
            # two sides on the same plane: keep the first, drop the other
            if (abs(normals[i, 0] - normals[j, 0]) < 1e-6 and
                    abs(normals[i, 1] - normals[j, 1]) < 1e-6 and
                    abs(normals[i, 2] - normals[j, 2]) < 1e-6 and
                    abs(dists[i] - dists[j]) < 1e-3):
                if j < i:
                    w = w[:0]
                continue
            _front, back = split_winding(w, normals[j], dists[j], eps)
            w = back
        if w.shape[0] < 3:
            continue
        if total + w.shape[0] > out.shape[0]:
            bigger = np.empty((out.shape[0] * 2 + w.shape[0], 3))
            for k in range(total):
                for c in range(3):
                    bigger[k, c] = out[k, c]
            out = bigger
        for k in range(w.shape[0]):
            for c in range(3):
                out[total + k, c] = w[k, c]
        counts[i] = w.shape[0]
        total += w.shape[0]
    return out[:total].copy(), counts


def split_sides(points: np.ndarray, counts: np.ndarray) -> list[np.ndarray]:
    """The per-side polygons from `brush_windings`' flat output (empty where clipped away)."""
    out = []
    start = 0
    for cnt in counts:
        cnt = int(cnt)
        out.append(points[start:start + cnt])
        start += cnt
    return out


@njit(cache=True, nogil=True)
def winding_area(w: np.ndarray) -> float:
    area = 0.0
    for i in range(2, w.shape[0]):
        a = w[i - 1] - w[0]
        b = w[i] - w[0]
        cx = a[1] * b[2] - a[2] * b[1]
        cy = a[2] * b[0] - a[0] * b[2]
        cz = a[0] * b[1] - a[1] * b[0]
        area += 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
    return area


def winding_plane(w: np.ndarray) -> tuple[np.ndarray, float]:
    """The plane a winding lies on, from its first three points (Quake's convention)."""
    (ax, ay, az), (bx, by, bz), (cx, cy, cz) = w[0].tolist(), w[1].tolist(), w[2].tolist()
    ux, uy, uz = ax - bx, ay - by, az - bz
    vx, vy, vz = cx - bx, cy - by, cz - bz
    # np.cross's products and differences, on floats (numpy's call costs more than the sums)
    n = np.array([uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx])
    n = n / np.linalg.norm(n)
    return n, float(n @ w[1])


@njit(cache=True, nogil=True)
def is_tiny(w: np.ndarray, edge: float = 0.2) -> bool:
    """Fewer than three edges longer than `edge`: too small to keep."""
    n = w.shape[0]
    if n < 3:
        return True
    edges = 0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        d = 0.0
        for k in range(3):
            t = w[j, k] - w[i, k]
            d += t * t
        if d > edge * edge:
            edges += 1
            if edges == 3:
                return False
    return True
