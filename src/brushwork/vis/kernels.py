"""Compiled hot loops of the vis stage (numba, cached on disk).

Portals here are one-way: portal `p` leads out of one leaf into `pleaf[p]`, its plane's
normal points into `pleaf[p]`. Leaf sets are rows of uint64 words, bit j of the row = leaf j.
Windings are stored end to end in `wpts` (`wstart[p]`, `wcount[p]` points each).

Nothing here allocates per winding: a flow keeps its chain of portals on an explicit stack of
fixed-size winding slots (`MAXP` points) in one array `W`, and plane sets in one array `PL`.
Helpers take those arrays with a slot index rather than a slice: a slice is a new array
object, and its reference counting cost more than the geometry in the hot loop.
"""

from __future__ import annotations

import numpy as np

from brushwork.jit import njit

ON_EPSILON = 0.1
MAXP = 64     # most points a clipped winding may hold (clipping adds at most one)
CHANGED = MAXP + 1  # slot of the distance buffer where _clip says whether it cut
SLOT = MAXP + 2     # ... and where _clip_by_planes_swap says which slot holds its winding
MAXSEP = MAXP  # separating planes per stack frame and direction (one per edge at most)


# ---------------------------------------------------------------------------------------
# leaf bit rows
@njit(cache=True, error_model="numpy")
def _test(rows, r, i):
    return (rows[r, i >> 6] >> np.uint64(i & 63)) & np.uint64(1)


@njit(cache=True, error_model="numpy")
def _set(rows, r, i):
    rows[r, i >> 6] |= np.uint64(1) << np.uint64(i & 63)


M1 = np.uint64(0x5555555555555555)
M2 = np.uint64(0x3333333333333333)
M4 = np.uint64(0x0F0F0F0F0F0F0F0F)
LOW8 = np.uint64(0xFF)
EIGHT = np.uint64(8)
ONE = np.uint64(1)


@njit(cache=True, error_model="numpy", _nrt=False)
def _row_count(rows, r):
    """Bits set in row r (a popcount by halves: no multiply, so no wrap-around outside
    numba either)."""
    total = 0
    for w in range(rows.shape[1]):
        x = rows[r, w]
        x = x - ((x >> np.uint64(1)) & M1)
        x = (x & M2) + ((x >> np.uint64(2)) & M2)
        x = (x + (x >> np.uint64(4))) & M4
        x = x + (x >> np.uint64(8))
        x = x + (x >> np.uint64(16))
        x = x + (x >> np.uint64(32))
        total += int(x & np.uint64(127))
    return total


# ---------------------------------------------------------------------------------------
# windings: W[slot, i, xyz]; plane sets: PL[set, k, (nx, ny, nz, dist)]
@njit(cache=True, error_model="numpy", _nrt=False)
def _clip(W, si, n, nx, ny, nz, dist, di, d, eps, copy):
    """Keep the part of winding W[si] in front of the plane (points within eps stay), into
    W[di] (di != si).

    Returns the count, 0 when nothing is in front; d[CHANGED] tells whether it was cut
    (`d` also holds the distances). Like the classic vis, a winding lying entirely within
    eps of the plane is dropped (it cannot be looked through). With `copy` an uncut winding
    is copied to W[di] too. (One return and no tuple: numba then keeps reference counting
    out of the loop.)
    """
    nfront = 0
    nback = 0
    for i in range(n):
        v = W[si, i, 0] * nx + W[si, i, 1] * ny + W[si, i, 2] * nz - dist
        d[i] = v
        if v > eps:
            nfront += 1
        elif v < -eps:
            nback += 1
    m = 0
    if nfront == 0:
        d[CHANGED] = 1.0
    elif nback == 0 or n >= MAXP:
        # uncut (or no room to cut: kept whole, which is conservative)
        d[CHANGED] = 0.0
        m = n
        if copy:
            for i in range(n):
                W[di, i, 0] = W[si, i, 0]
                W[di, i, 1] = W[si, i, 1]
                W[di, i, 2] = W[si, i, 2]
    else:
        d[CHANGED] = 1.0
        for i in range(n):
            di_ = d[i]
            si_ = 1 if di_ > eps else (-1 if di_ < -eps else 0)
            if si_ >= 0:
                W[di, m, 0] = W[si, i, 0]
                W[di, m, 1] = W[si, i, 1]
                W[di, m, 2] = W[si, i, 2]
                m += 1
            if si_ == 0:
                continue
            j = i + 1 if i + 1 < n else 0
            dj = d[j]
            sj = 1 if dj > eps else (-1 if dj < -eps else 0)
            if sj == 0 or sj == si_:
                continue
            t = di_ / (di_ - dj)
            for c in range(3):
                W[di, m, c] = W[si, i, c] + t * (W[si, j, c] - W[si, i, c])
            # keep axial planes exact
            if nx == 1.0:
                W[di, m, 0] = dist
            elif nx == -1.0:
                W[di, m, 0] = -dist
            if ny == 1.0:
                W[di, m, 1] = dist
            elif ny == -1.0:
                W[di, m, 1] = -dist
            if nz == 1.0:
                W[di, m, 2] = dist
            elif nz == -1.0:
                W[di, m, 2] = -dist
            m += 1
    return m


@njit(cache=True, error_model="numpy", _nrt=False)
def _clip_inplace(W, wi, n, nx, ny, nz, dist, ti, d, eps):
    """Clip winding W[wi] in place (W[ti] is scratch); returns the new count."""
    m = _clip(W, wi, n, nx, ny, nz, dist, ti, d, eps, False)
    if m > 0 and d[CHANGED] != 0.0:
        for i in range(m):
            W[wi, i, 0] = W[ti, i, 0]
            W[wi, i, 1] = W[ti, i, 1]
            W[wi, i, 2] = W[ti, i, 2]
    return m


@njit(cache=True, error_model="numpy", _nrt=False)
def _edge_separator(W, si, ns, i, pi, npas, flip, PL, k, c, eps, eps2):
    """Into PL[k, c]: the plane through edge i of W[si] (the source) and a vertex of W[pi]
    (the pass) with the source behind and the pass in front, turned round with `flip`.
    Returns 1, or 0 when the edge has none. `eps2`: (eps, a little more) squared."""
    l = i + 1 if i + 1 < ns else 0
    # the first source vertex off the edge (the one the side test below looks at first)
    m0 = 0 if i > 0 and l > 0 else (2 if i == 0 else 1)
    ax, ay, az = W[si, i, 0], W[si, i, 1], W[si, i, 2]
    v1x = W[si, l, 0] - ax
    v1y = W[si, l, 1] - ay
    v1z = W[si, l, 2] - az
    for j in range(npas):
        qx, qy, qz = W[pi, j, 0], W[pi, j, 1], W[pi, j, 2]
        v2x = qx - ax
        v2y = qy - ay
        v2z = qz - az
        nx = v1y * v2z - v1z * v2y
        ny = v1z * v2x - v1x * v2z
        nz = v1x * v2y - v1y * v2x
        length = nx * nx + ny * ny + nz * nz
        if length < ON_EPSILON:
            continue
        # A verdict before normalising: if the source's first vertex off the edge and a
        # neighbour of j lie on the same side of the plane, both past eps with room to
        # spare for rounding, the tests below would turn the plane down too. (Distances
        # from q, the point the tests below measure from: the cross product is not quite
        # square to the edge, so from the edge's end they could be off by more.)
        tol = eps2 * length
        du = (W[si, m0, 0] - qx) * nx + (W[si, m0, 1] - qy) * ny + (W[si, m0, 2] - qz) * nz
        if du * du > tol:
            jn = j + 1 if j + 1 < npas else 0
            dn = (W[pi, jn, 0] - qx) * nx + (W[pi, jn, 1] - qy) * ny + (W[pi, jn, 2] - qz) * nz
            if du * dn > 0.0 and dn * dn > tol:
                continue
            jp = j - 1 if j > 0 else npas - 1
            dn = (W[pi, jp, 0] - qx) * nx + (W[pi, jp, 1] - qy) * ny + (W[pi, jp, 2] - qz) * nz
            if du * dn > 0.0 and dn * dn > tol:
                continue
        length = 1.0 / np.sqrt(length)
        nx *= length
        ny *= length
        nz *= length
        dist = qx * nx + qy * ny + qz * nz
        # which side is the source on?
        side = 0
        for m in range(ns):
            if m == i or m == l:
                continue
            dd = W[si, m, 0] * nx + W[si, m, 1] * ny + W[si, m, 2] * nz - dist
            if dd < -eps:
                side = -1
                break
            if dd > eps:
                side = 1
                break
        if side == 0:
            continue  # the source's own plane
        if side == 1:
            nx = -nx
            ny = -ny
            nz = -nz
            dist = -dist
        # every pass point must be in front (or on), one at least in front. The pass
        # lies inside the cone its edges span at vertex j: if both neighbours of j are in
        # front so is every point, and a plane that fails mostly fails at one of them,
        # so they go first (the verdict does not depend on the order)
        jn = j + 1 if j + 1 < npas else 0
        jp = j - 1 if j > 0 else npas - 1
        dd = W[pi, jn, 0] * nx + W[pi, jn, 1] * ny + W[pi, jn, 2] * nz - dist
        if dd < -eps:
            continue
        nfront = 1 if dd > eps else 0
        dd = W[pi, jp, 0] * nx + W[pi, jp, 1] * ny + W[pi, jp, 2] * nz - dist
        if dd < -eps:
            continue
        if dd > eps:
            nfront += 1
        ok = True
        for m in range(npas):
            if m == j or m == jn or m == jp:
                continue
            dd = W[pi, m, 0] * nx + W[pi, m, 1] * ny + W[pi, m, 2] * nz - dist
            if dd < -eps:
                ok = False
                break
            if dd > eps:
                nfront += 1
        if not ok or nfront == 0:
            continue
        if flip:
            nx = -nx
            ny = -ny
            nz = -nz
            dist = -dist
        PL[k, c, 0] = nx
        PL[k, c, 1] = ny
        PL[k, c, 2] = nz
        PL[k, c, 3] = dist
        return 1  # an edge has one such plane: the first pass vertex that makes it will do
    return 0


@njit(cache=True, error_model="numpy", _nrt=False)
def _separators(W, si, ns, pi, npas, flip, PL, k, eps):
    """Into PL[k]: the planes through an edge of W[si] (the source) and a vertex of W[pi]
    (the pass) with the source behind and the pass in front: the sides of the
    antipenumbra. Whatever is seen from the source through the pass lies in front of all
    of them. With `flip` each plane is turned round (for the pass -> source order).
    Returns the count (at most one plane per source edge)."""
    count = 0
    eps2 = (eps * (1.0 + 1e-6)) ** 2
    for i in range(ns):
        count += _edge_separator(W, si, ns, i, pi, npas, flip, PL, k, count, eps, eps2)
    return count


@njit(cache=True, error_model="numpy", _nrt=False)
def _clip_by_separators(W, si, ns, pi, npas, flip, PL, k, wi, n, cx, cy, cz, r, ti, d, eps):
    """Clip W[wi] (n points, inside the sphere (cx, cy, cz, r)) by the planes `_separators`
    gives for W[si] and W[pi], each as soon as it is found (PL[k] is scratch), in the same
    order: the same winding, but nothing more is built once nothing of it is left."""
    eps2 = (eps * (1.0 + 1e-6)) ** 2
    for i in range(ns):
        if _edge_separator(W, si, ns, i, pi, npas, flip, PL, k, 0, eps, eps2):
            n = _clip_by_plane(W, wi, n, PL, k, 0, cx, cy, cz, r, ti, d, eps)
            if n == 0:
                return 0
    return n


@njit(cache=True, error_model="numpy", _nrt=False)
def _sphere_behind(PL, k, count, cx, cy, cz, r, eps):
    """Is the sphere (cx, cy, cz, r) wholly behind one of the planes of PL[k]?"""
    for c in range(count):
        if cx * PL[k, c, 0] + cy * PL[k, c, 1] + cz * PL[k, c, 2] - PL[k, c, 3] + r <= eps:
            return True
    return False


@njit(cache=True, error_model="numpy", _nrt=False)
def _sphere_side(PL, k, c, cx, cy, cz, r, eps):
    """Where the sphere (cx, cy, cz, r) about a winding lies to plane PL[k, c]: 1 wholly in
    front (or on), -1 wholly behind, 0 cut. It settles most planes without the points."""
    dc = cx * PL[k, c, 0] + cy * PL[k, c, 1] + cz * PL[k, c, 2] - PL[k, c, 3]
    if dc - r >= -eps:
        return 1
    if dc + r <= eps:
        return -1
    return 0


@njit(cache=True, error_model="numpy", _nrt=False)
def _clip_by_plane(W, wi, n, PL, k, c, cx, cy, cz, r, ti, d, eps):
    """Clip W[wi] by plane PL[k, c]; (cx, cy, cz, r) is a sphere around it."""
    side = _sphere_side(PL, k, c, cx, cy, cz, r, eps)
    if side > 0:
        return n
    if side < 0:
        return 0
    return _clip_inplace(W, wi, n, PL[k, c, 0], PL[k, c, 1], PL[k, c, 2], PL[k, c, 3], ti, d,
                         eps)


@njit(cache=True, error_model="numpy", _nrt=False)
def _clip_by_planes_swap(W, wi, n, PL, k, count, cx, cy, cz, r, ti, d, eps):
    """Clip W[wi] by each plane of PL[k] in turn, the sphere (cx, cy, cz, r) settling most of
    them, without copying each cut back: the winding moves between W[wi] and W[ti], and
    d[SLOT] says which holds it at the end (the same points either way)."""
    for c in range(count):
        side = _sphere_side(PL, k, c, cx, cy, cz, r, eps)
        if side > 0:
            continue          # wholly in front (or on)
        if side < 0:
            n = 0             # nothing in front
        else:
            n = _clip(W, wi, n, PL[k, c, 0], PL[k, c, 1], PL[k, c, 2], PL[k, c, 3], ti, d, eps,
                      False)
            if n > 0 and d[CHANGED] != 0.0:
                wi, ti = ti, wi
        if n == 0:
            break
    d[SLOT] = wi
    return n


@njit(cache=True, error_model="numpy")
def _load_winding(W, slot, wpts, wstart, wcount, p):
    """Copy portal p's winding (at most MAXP points) into slot `slot`; returns its count."""
    a = wstart[p]
    n = min(wcount[p], MAXP)
    for i in range(n):
        W[slot, i, 0] = wpts[a + i, 0]
        W[slot, i, 1] = wpts[a + i, 1]
        W[slot, i, 2] = wpts[a + i, 2]
    return n


# ---------------------------------------------------------------------------------------
# fast vis: which portals can each portal possibly see
@njit(cache=True, error_model="numpy")
def _winding_front(wpts, a, n, nx, ny, nz, dist, eps):
    """Does any point of the winding lie in front of the plane by more than eps?"""
    for i in range(a, a + n):
        if wpts[i, 0] * nx + wpts[i, 1] * ny + wpts[i, 2] * nz - dist > eps:
            return True
    return False


@njit(cache=True, error_model="numpy")
def base_vis(todo, normals, dists, origins, radii, pleaf, wpts, wstart, wcount, leaf_first,
             leaf_portals, mightsee):
    """For each portal in `todo`, flood from its leaf through every portal that lies at least
    partly in front of it (and it behind them): the leaves it might see, into `mightsee`."""
    nportals = normals.shape[0]
    nleafs = leaf_first.shape[0] - 1
    front = np.zeros(nportals, np.uint8)
    stack = np.empty(nleafs + 1, np.int64)
    eps = ON_EPSILON
    for t in range(todo.shape[0]):
        p = todo[t]
        nx, ny, nz, pd = normals[p, 0], normals[p, 1], normals[p, 2], dists[p]
        ox, oy, oz, pr = origins[p, 0], origins[p, 1], origins[p, 2], radii[p]
        for q in range(nportals):
            front[q] = 0
            if q == p:
                continue
            # q must have a point in front of p
            d = origins[q, 0] * nx + origins[q, 1] * ny + origins[q, 2] * nz - pd
            if d + radii[q] <= eps:
                continue
            if d - radii[q] <= eps and not _winding_front(wpts, wstart[q], wcount[q], nx, ny,
                                                          nz, pd, eps):
                continue
            # p must have a point behind q
            qx, qy, qz, qd = normals[q, 0], normals[q, 1], normals[q, 2], dists[q]
            d = ox * qx + oy * qy + oz * qz - qd
            if d - pr >= -eps:
                continue
            if d + pr >= -eps and not _winding_front(wpts, wstart[p], wcount[p], -qx, -qy,
                                                     -qz, -qd, eps):
                continue
            front[q] = 1
        for w in range(mightsee.shape[1]):
            mightsee[p, w] = 0
        top = 0
        stack[top] = pleaf[p]
        top += 1
        _set(mightsee, p, pleaf[p])
        while top > 0:
            top -= 1
            leaf = stack[top]
            for k in range(leaf_first[leaf], leaf_first[leaf + 1]):
                q = leaf_portals[k]
                if front[q] == 0:
                    continue
                nl = pleaf[q]
                if _test(mightsee, p, nl):
                    continue
                _set(mightsee, p, nl)
                stack[top] = nl
                top += 1


# ---------------------------------------------------------------------------------------
# full vis: flow through chains of portals, clipped by the antipenumbra
def make_workspace(depth: int, nwords: int, pleaf: np.ndarray, nleafs: int) -> tuple:
    """Stack buffers for `portal_flow`; grow `depth` when it reports an overflow.
    Winding slots: 0..depth-1 sources, depth..2*depth-1 passes, then 4 scratch slots (two
    of them for the target, which moves between them as it is cut).
    Plane sets: 2 per frame (cached separators), then 1 scratch set. Then the target
    checks' per-frame flags and estimates, their per-portal marks, a leaf row, and the
    portals leading into each leaf (CSR, by portal number within a leaf)."""
    nportals = pleaf.shape[0]
    into = np.argsort(pleaf, kind="stable").astype(np.int64)
    into_first = np.zeros(nleafs + 1, np.int64)
    np.add.at(into_first, np.asarray(pleaf, np.int64) + 1, 1)
    into_first = np.cumsum(into_first)
    return (np.empty((2 * depth + 4, MAXP + 1, 3)), np.zeros(depth, np.int64),
            np.zeros(depth, np.int64), np.empty((depth, 4)),
            np.empty((depth, nwords), np.uint64), np.zeros(depth, np.int64),
            np.zeros(depth, np.int64), np.empty((2 * depth + 1, MAXSEP + 1, 4)),
            np.zeros((depth, 2), np.int64), np.empty(MAXP + 3),
            np.zeros(depth, np.int64), np.zeros(depth, np.int64),
            np.zeros(nportals + 1, np.int64), np.zeros(nwords, np.uint64), into_first,
            into)


@njit(cache=True, error_model="numpy", _nrt=False)
def _target_sees(p, j, src, s0x, s0y, s0z, s0d, scx, scy, scz, sr, qx, qy, qz, qd, normals,
                 dists, origins, radii, wpts, wstart, wcount, level, W, fns, fnp, PL, fnsep,
                 d):
    """Can portal p be seen through frame j's source and pass? 2: yes; 1: no; 0: no, and
    not counted as a test (p lies in the pass's plane, turned round)."""
    eps = ON_EPSILON
    flip = np.bool_(True)
    no_flip = np.bool_(False)
    depth = fns.shape[0]
    PASS = depth
    TGT = 2 * depth
    TSRC = TGT + 1
    TMP = TGT + 2
    TGT2 = TGT + 3
    SCR = 2 * depth
    px, py, pz, pd = normals[p, 0], normals[p, 1], normals[p, 2], dists[p]
    if abs(px + qx) < 1e-6 and abs(py + qy) < 1e-6 and abs(pz + qz) < 1e-6:
        return 0
    tcx, tcy, tcz, tr = origins[p, 0], origins[p, 1], origins[p, 2], radii[p]
    dc0 = tcx * s0x + tcy * s0y + tcz * s0z - s0d
    if dc0 + tr <= eps:
        return 1
    dcs = scx * px + scy * py + scz * pz - pd
    if dcs - sr >= -eps:
        return 1
    dcq = tcx * qx + tcy * qy + tcz * qz - qd
    if dcq + tr <= eps:
        return 1
    if (_sphere_behind(PL, 2 * j, fnsep[j, 0], tcx, tcy, tcz, tr, eps)
            or _sphere_behind(PL, 2 * j + 1, fnsep[j, 1], tcx, tcy, tcz, tr, eps)):
        return 1
    # the target moves between slots ts and to as it is cut (no copying back)
    ts = TGT
    to = TGT2
    nt = _load_winding(W, ts, wpts, wstart, wcount, p)
    if dc0 - tr < -eps:
        nt = _clip(W, ts, nt, s0x, s0y, s0z, s0d, to, d, eps, False)
        if nt == 0:
            return 1
        if d[CHANGED] != 0.0:
            ts, to = to, ts
    if dcq - tr < -eps:
        nt = _clip(W, ts, nt, qx, qy, qz, qd, to, d, eps, False)
        if nt == 0:
            return 1
        if d[CHANGED] != 0.0:
            ts, to = to, ts
    ns = fns[j]
    for i in range(ns):
        W[TSRC, i, 0] = W[j, i, 0]
        W[TSRC, i, 1] = W[j, i, 1]
        W[TSRC, i, 2] = W[j, i, 2]
    if dcs + sr > eps:
        ns = _clip_inplace(W, TSRC, ns, -px, -py, -pz, -pd, TMP, d, eps)
        if ns == 0:
            return 1
    for direction in range(2):
        nt = _clip_by_planes_swap(W, ts, nt, PL, 2 * j + direction, fnsep[j, direction],
                                  tcx, tcy, tcz, tr, to, d, eps)
        if nt == 0:
            return 1
        ts = int(d[SLOT])
        to = TGT + TGT2 - ts
    if level > 2:
        ns = _clip_by_separators(W, ts, nt, PASS + j, fnp[j], no_flip, PL, SCR, TSRC, ns,
                                 scx, scy, scz, sr, TMP, d, eps)
        if ns == 0:
            return 1
    if level > 3:
        ns = _clip_by_separators(W, PASS + j, fnp[j], ts, nt, flip, PL, SCR, TSRC, ns,
                                 scx, scy, scz, sr, TMP, d, eps)
        if ns == 0:
            return 1
    return 2


@njit(cache=True, error_model="numpy", _nrt=False)
def _target_checks(k, src, normals, dists, origins, radii, pleaf, wpts, wstart, wcount, level,
                   W, fns, fnp, fplane, fmight, PL, fnsep, d, fchecked, fexpect, pfail, local,
                   into_first, into):
    """Narrow the might-see rows of the chain's frames 1..k (the ones not narrowed yet) to
    the leaves with a portal that can be seen through the frame's source and pass, testing
    every portal directly rather than only the neighbours of the chain's leaf: a long chain
    then stops as soon as its window can no longer reach what its rows still promise.

    Whatever a chain through frame j reaches, it enters by a portal seen through frame j's
    source and pass, so the narrowed row still bounds it. A portal that fails for frame j
    fails for every frame after it (their windows lie inside j's); a portal into a leaf
    already marked is not tested, and is kept for the next frame. Returns the portals
    tested."""
    eps = ON_EPSILON
    flip = np.bool_(True)
    no_flip = np.bool_(False)
    PASS = fns.shape[0]
    nwords = local.shape[0]
    nportals = normals.shape[0]
    s0x, s0y, s0z, s0d = normals[src, 0], normals[src, 1], normals[src, 2], dists[src]
    scx, scy, scz, sr = origins[src, 0], origins[src, 1], origins[src, 2], radii[src]
    # pfail[p] == mark: p failed for an earlier frame of this call (so for the rest)
    pfail[nportals] += 1
    mark = pfail[nportals]
    checks = 0
    for j in range(1, k + 1):
        if fchecked[j]:
            continue
        for w in range(nwords):
            local[w] = 0
        if fnsep[j, 0] < 0:
            fnsep[j, 0] = _separators(W, j, fns[j], PASS + j, fnp[j], no_flip, PL, 2 * j, eps)
        if fnsep[j, 1] < 0:
            fnsep[j, 1] = _separators(W, PASS + j, fnp[j], j, fns[j], flip, PL, 2 * j + 1, eps)
        qx, qy, qz, qd = fplane[j, 0], fplane[j, 1], fplane[j, 2], fplane[j, 3]
        # the leaves of the frame's row, and the portals into each (a leaf is in as soon as
        # one of them passes)
        for w0 in range(nwords):
            m = fmight[j, w0]
            nl = w0 * 64 - 1
            while m != 0:
                if m & LOW8 == 0:
                    m >>= EIGHT
                    nl += 8
                    continue
                nl += 1
                low = m & ONE
                m >>= ONE
                if low == 0:
                    continue
                word = nl >> 6
                bit = np.uint64(1) << np.uint64(nl & 63)
                for t in range(into_first[nl], into_first[nl + 1]):
                    p = into[t]
                    if pfail[p] == mark:
                        continue
                    seen = _target_sees(p, j, src, s0x, s0y, s0z, s0d, scx, scy, scz, sr, qx,
                                        qy, qz, qd, normals, dists, origins, radii, wpts,
                                        wstart, wcount, level, W, fns, fnp, PL, fnsep, d)
                    if seen > 0:
                        checks += 1
                    if seen == 2:
                        local[word] |= bit
                        break
                    pfail[p] = mark
        for w in range(nwords):
            fmight[j, w] = local[w]
            if j < k:
                fmight[j + 1, w] &= local[w]
        fchecked[j] = 1
        fexpect[j] = 0
    return checks


@njit(cache=True, error_model="numpy", _nrt=False)
def portal_flow(src, normals, dists, origins, radii, pleaf, wpts, wstart, wcount, leaf_first,
                leaf_portals, mightsee, bound, visbits, done, level, budget, deep_after, ratio,
                onstack, vis,
                W, fns, fnp, fplane, fmight, fleaf, fit, PL, fnsep, d, fchecked, fexpect,
                pfail, local, into_first, into, stats):
    """The leaves seen through portal `src`, into `vis` (zeroed here). Returns the number of
    leaves, -1 when the chain got deeper than the workspace (grow it and call again), or -2
    when it took more than `budget` steps (the caller then falls back on the might-see row:
    a lattice of tiny leaves can have more chains through it than anyone can wait for).

    `bound[src]` bounds the whole flow (the source's might-see row, narrowed by
    `narrow_rows`). `done[q]` marks portals whose `visbits` row is final: their row bounds
    what a chain through them can add, otherwise their `mightsee` row does. `level` 2 clips
    each next portal by the separating planes in both directions; 3 and 4 also clip the
    source by them (tighter, fewer chains, dearer per test); level 2 turns to 3 once the flow
    has taken `deep_after` steps (the frames on the stack keep their sources: still
    conservative).

    With `ratio` > 0 the chain's might-see rows are narrowed by `_target_checks` whenever
    the portals tested so far, times `ratio`, pass the target checks done so far plus the
    estimate for the frames not yet narrowed (the bits of their rows): at most about
    `ratio` target checks per neighbour test, spent where chains run long."""
    eps = ON_EPSILON
    # typed bool, not the literals True and False: each literal is a compile of its own
    flip = np.bool_(True)
    no_flip = np.bool_(False)
    nwords = vis.shape[0]
    depth = fns.shape[0]
    PASS = depth             # slot of frame k's pass winding: PASS + k
    TGT = 2 * depth          # scratch slots
    TSRC = TGT + 1
    TMP = TGT + 2
    TGT2 = TGT + 3           # the target moves between TGT and TGT2 as it is cut
    SCR = 2 * depth          # scratch plane set
    for w in range(nwords):
        vis[w] = 0
    # frame 0: the source portal
    n0 = _load_winding(W, 0, wpts, wstart, wcount, src)
    fns[0] = n0
    fnp[0] = 0
    s0x, s0y, s0z, s0d = normals[src, 0], normals[src, 1], normals[src, 2], dists[src]
    fplane[0, 0] = s0x
    fplane[0, 1] = s0y
    fplane[0, 2] = s0z
    fplane[0, 3] = s0d
    for w in range(nwords):
        fmight[0, w] = bound[src, w]
    # a sphere around the source (and every clipped piece of it)
    scx, scy, scz, sr = origins[src, 0], origins[src, 1], origins[src, 2], radii[src]
    count = 0
    # frame 1: the leaf behind the source portal
    k = 1
    first = pleaf[src]
    fleaf[1] = first
    fit[1] = leaf_first[first]
    onstack[first] = 1
    vis[first >> 6] |= np.uint64(1) << np.uint64(first & 63)
    fnsep[0, 0] = -1
    fnsep[0, 1] = -1
    fchecked[0] = 1     # frame 0 has no pass: nothing to narrow
    fexpect[0] = 0
    checks = 0
    tchecks = 0
    count += 1
    overflow = False
    steps = 0
    while k > 0:
        leaf = fleaf[k]
        if fit[k] >= leaf_first[leaf + 1]:
            onstack[leaf] = 0
            k -= 1
            continue
        p = leaf_portals[fit[k]]
        fit[k] += 1
        prev = k - 1
        nl = pleaf[p]
        word = nl >> 6
        bit = np.uint64(1) << np.uint64(nl & 63)
        if fmight[prev, word] & bit == 0:
            continue
        if onstack[nl]:
            continue
        px, py, pz, pd = normals[p, 0], normals[p, 1], normals[p, 2], dists[p]
        # a line cannot go out through the plane it came in by, turned round
        if (abs(px + fplane[prev, 0]) < 1e-6 and abs(py + fplane[prev, 1]) < 1e-6
                and abs(pz + fplane[prev, 2]) < 1e-6):
            continue
        # quick rejections on p's bounding sphere, before touching its winding:
        # it must reach in front of the source portal ...
        tcx, tcy, tcz, tr = origins[p, 0], origins[p, 1], origins[p, 2], radii[p]
        dc0 = tcx * s0x + tcy * s0y + tcz * s0z - s0d
        if dc0 + tr <= eps:
            continue
        # ... and the source must reach behind p
        dcs = scx * px + scy * py + scz * pz - pd
        if dcs - sr >= -eps:
            continue
        havepass = fnp[prev] > 0
        qx = qy = qz = qd = dcq = 0.0
        ppass = PASS + prev
        npass = fnp[prev]
        if havepass:
            # ... in front of the pass portal
            qx, qy, qz, qd = fplane[prev, 0], fplane[prev, 1], fplane[prev, 2], fplane[prev, 3]
            dcq = tcx * qx + tcy * qy + tcz * qz - qd
            if dcq + tr <= eps:
                continue
        # what could a chain through p still add?
        more = np.uint64(0)
        if done[p]:
            for w in range(nwords):
                m = fmight[prev, w] & visbits[p, w]
                fmight[k, w] = m
                more |= m & ~vis[w]
        else:
            for w in range(nwords):
                m = fmight[prev, w] & mightsee[p, w]
                fmight[k, w] = m
                more |= m & ~vis[w]
        if more == 0 and vis[word] & bit != 0:
            continue
        # ... and inside the antipenumbra of this frame's source and pass. The planes
        # are made once per frame from its source (before any clipping by p): planes of a
        # larger source still hold every line from the smaller one. Each direction's set
        # is made when a target first gets that far (after the cheaper tests above).
        if havepass:
            if fnsep[prev, 0] < 0:
                stats[2] += 1
                fnsep[prev, 0] = _separators(W, prev, fns[prev], ppass, npass, no_flip, PL,
                                             2 * prev, eps)
            if _sphere_behind(PL, 2 * prev, fnsep[prev, 0], tcx, tcy, tcz, tr, eps):
                continue
            if fnsep[prev, 1] < 0:
                fnsep[prev, 1] = _separators(W, ppass, npass, prev, fns[prev], flip, PL,
                                             2 * prev + 1, eps)
            if _sphere_behind(PL, 2 * prev + 1, fnsep[prev, 1], tcx, tcy, tcz, tr, eps):
                continue
        stats[0] += 1
        checks += 1
        # now the windings: p's, in front of the source portal's plane
        ts = TGT
        to = TGT2
        nt = _load_winding(W, ts, wpts, wstart, wcount, p)
        if dc0 - tr < -eps:
            nt = _clip(W, ts, nt, s0x, s0y, s0z, s0d, to, d, eps, False)
            if nt == 0:
                continue
            if d[CHANGED] != 0.0:
                ts, to = to, ts
        # the source, behind p. `sslot`: where it is (the frame's own while uncut)
        sslot = prev
        ns = fns[prev]
        if dcs + sr > eps:
            ns = _clip(W, prev, ns, -px, -py, -pz, -pd, TSRC, d, eps, False)
            if ns == 0:
                continue
            if d[CHANGED] != 0.0:
                sslot = TSRC
        if havepass:
            if dcq - tr < -eps:
                nt = _clip(W, ts, nt, qx, qy, qz, qd, to, d, eps, False)
                if nt == 0:
                    continue
                if d[CHANGED] != 0.0:
                    ts, to = to, ts
            for direction in range(2):
                nt = _clip_by_planes_swap(W, ts, nt, PL, 2 * prev + direction,
                                          fnsep[prev, direction], tcx, tcy, tcz, tr, to, d,
                                          eps)
                if nt == 0:
                    break
                ts = int(d[SLOT])
                to = TGT + TGT2 - ts
            if nt == 0:
                continue
            # and the source: only the part that can see the target through the pass
            if level > 2 and sslot != TSRC:
                for i in range(ns):
                    W[TSRC, i, 0] = W[sslot, i, 0]
                    W[TSRC, i, 1] = W[sslot, i, 1]
                    W[TSRC, i, 2] = W[sslot, i, 2]
                sslot = TSRC
            if level > 2:
                ns = _clip_by_separators(W, ts, nt, ppass, npass, no_flip, PL, SCR, TSRC, ns,
                                         scx, scy, scz, sr, TMP, d, eps)
                if ns == 0:
                    continue
            if level > 3:
                ns = _clip_by_separators(W, ppass, npass, ts, nt, flip, PL, SCR, TSRC, ns,
                                         scx, scy, scz, sr, TMP, d, eps)
                if ns == 0:
                    continue
        # flow on through p
        if k + 1 >= depth:
            overflow = True
            break
        for i in range(nt):
            W[PASS + k, i, 0] = W[ts, i, 0]
            W[PASS + k, i, 1] = W[ts, i, 1]
            W[PASS + k, i, 2] = W[ts, i, 2]
        fnp[k] = nt
        for i in range(ns):
            W[k, i, 0] = W[sslot, i, 0]
            W[k, i, 1] = W[sslot, i, 1]
            W[k, i, 2] = W[sslot, i, 2]
        fns[k] = ns
        fplane[k, 0] = px
        fplane[k, 1] = py
        fplane[k, 2] = pz
        fplane[k, 3] = pd
        fnsep[k, 0] = -1   # this frame's source and pass changed: its separators too
        fnsep[k, 1] = -1
        if vis[word] & bit == 0:
            vis[word] |= bit
            count += 1
        stats[1] += 1
        steps += 1
        if steps > deep_after and level == 2:
            level = 3
        if steps > budget:
            overflow = True
            break
        fchecked[k] = 0
        fexpect[k] = fexpect[prev] + _row_count(fmight, k)
        if ratio > 0.0 and checks * ratio >= tchecks + fexpect[k]:
            c = _target_checks(k, src, normals, dists, origins, radii, pleaf, wpts, wstart,
                               wcount, level, W, fns, fnp, fplane, fmight, PL, fnsep, d,
                               fchecked, fexpect, pfail, local, into_first, into)
            tchecks += c
            stats[3] += c
            stats[4] += 1
        k += 1
        fleaf[k] = nl
        fit[k] = leaf_first[nl]
        onstack[nl] = 1
    if overflow:
        for i in range(1, k + 1):
            onstack[fleaf[i]] = 0
        return -2 if steps > budget else -1
    return count


@njit(cache=True, error_model="numpy", _nrt=False)
def narrow_rows(portals, owner, leaf_first, leaf_portals, mightsee, visbits, final, seen, out):
    """Into out[i]: the might-see row of portals[i] without the leaves that cannot see the
    portal's own leaf. Lines of sight run both ways: if leaf B cannot see leaf L, nothing
    seen out of L can be B. What B can see is bounded by its portals' rows (`visbits` where
    `final`, else `mightsee`), gathered into `seen` (one row per leaf) first."""
    nleafs = leaf_first.shape[0] - 1
    nwords = mightsee.shape[1]
    for b in range(nleafs):
        for w in range(nwords):
            seen[b, w] = 0
        for k in range(leaf_first[b], leaf_first[b + 1]):
            q = leaf_portals[k]
            if final[q]:
                for w in range(nwords):
                    seen[b, w] |= visbits[q, w]
            else:
                for w in range(nwords):
                    seen[b, w] |= mightsee[q, w]
        seen[b, b >> 6] |= np.uint64(1) << np.uint64(b & 63)
    for i in range(portals.shape[0]):
        p = portals[i]
        own = owner[p]
        ow = own >> 6
        obit = np.uint64(1) << np.uint64(own & 63)
        for w in range(nwords):
            m = mightsee[p, w]
            keep = np.uint64(0)
            if m != 0:
                for j in range(64):
                    bit = np.uint64(1) << np.uint64(j)
                    if m & bit and seen[w * 64 + j, ow] & obit:
                        keep |= bit
            out[i, w] = keep


# ---------------------------------------------------------------------------------------
# Quake's run-length compression of PVS rows
@njit(cache=True, error_model="numpy")
def compress_rows(rows, out, offsets):
    """Compress each row of bytes (zero bytes as 0 + count up to 255) end to end into `out`;
    `offsets[i]` = start of row i, `offsets[-1]` = total length."""
    pos = 0
    nrows, nbytes = rows.shape
    for r in range(nrows):
        offsets[r] = pos
        j = 0
        while j < nbytes:
            b = rows[r, j]
            out[pos] = b
            pos += 1
            j += 1
            if b != 0:
                continue
            rep = 1
            while j < nbytes and rows[r, j] == 0 and rep < 255:
                rep += 1
                j += 1
            out[pos] = rep
            pos += 1
    offsets[nrows] = pos
    return pos
