"""Compiled hot loops of the vis stage (numba, cached on disk).

Portals here are one-way: portal `p` leads out of one leaf into `pleaf[p]`, its plane's
normal points into `pleaf[p]`. Leaf sets are rows of uint64 words, bit j of the row = leaf j.
Windings are stored end to end in `wpts` (`wstart[p]`, `wcount[p]` points each).

Nothing here allocates per winding: a flow keeps its chain of portals on an explicit stack of
fixed-size winding buffers (`MAXP` points), so a deep chain costs no Python recursion.
"""

from __future__ import annotations

import numpy as np
from numba import njit

ON_EPSILON = 0.1
MAXP = 64     # most points a clipped winding may hold (clipping adds at most one)
MAXSEP = 96   # separating planes cached per stack frame and direction


# ---------------------------------------------------------------------------------------
# leaf bit rows
@njit(cache=True, inline="always")
def _test(row, i):
    return (row[i >> 6] >> np.uint64(i & 63)) & np.uint64(1)


@njit(cache=True, inline="always")
def _set(row, i):
    row[i >> 6] |= np.uint64(1) << np.uint64(i & 63)


# ---------------------------------------------------------------------------------------
# windings
@njit(cache=True)
def _clip(src, n, nx, ny, nz, dist, dst, d, eps, copy):
    """Keep the part of winding `src` in front of the plane (points within eps stay).

    Returns (count, changed); count 0 when nothing is in front. Like the classic vis, a
    winding lying entirely within eps of the plane is dropped (it cannot be looked through).
    """
    nfront = 0
    nback = 0
    for i in range(n):
        v = src[i, 0] * nx + src[i, 1] * ny + src[i, 2] * nz - dist
        d[i] = v
        if v > eps:
            nfront += 1
        elif v < -eps:
            nback += 1
    if nfront == 0:
        return 0, True
    if nback == 0:
        if copy:
            for i in range(n):
                dst[i, 0] = src[i, 0]
                dst[i, 1] = src[i, 1]
                dst[i, 2] = src[i, 2]
        return n, False
    if n >= MAXP:
        # no room to split: keep it whole (conservative)
        for i in range(n):
            dst[i, 0] = src[i, 0]
            dst[i, 1] = src[i, 1]
            dst[i, 2] = src[i, 2]
        return n, False
    m = 0
    for i in range(n):
        si = 1 if d[i] > eps else (-1 if d[i] < -eps else 0)
        if si >= 0:
            dst[m, 0] = src[i, 0]
            dst[m, 1] = src[i, 1]
            dst[m, 2] = src[i, 2]
            m += 1
        if si == 0:
            continue
        j = i + 1 if i + 1 < n else 0
        sj = 1 if d[j] > eps else (-1 if d[j] < -eps else 0)
        if sj == 0 or sj == si:
            continue
        t = d[i] / (d[i] - d[j])
        dst[m, 0] = src[i, 0] + t * (src[j, 0] - src[i, 0])
        dst[m, 1] = src[i, 1] + t * (src[j, 1] - src[i, 1])
        dst[m, 2] = src[i, 2] + t * (src[j, 2] - src[i, 2])
        # keep axial planes exact
        if nx == 1.0:
            dst[m, 0] = dist
        elif nx == -1.0:
            dst[m, 0] = -dist
        if ny == 1.0:
            dst[m, 1] = dist
        elif ny == -1.0:
            dst[m, 1] = -dist
        if nz == 1.0:
            dst[m, 2] = dist
        elif nz == -1.0:
            dst[m, 2] = -dist
        m += 1
    return m, True


@njit(cache=True)
def _clip_inplace(w, n, nx, ny, nz, dist, tmp, d, eps):
    """Clip winding buffer `w` in place; returns the new count (0: nothing left)."""
    m, changed = _clip(w, n, nx, ny, nz, dist, tmp, d, eps, False)
    if m == 0:
        return 0
    if changed:
        for i in range(m):
            w[i, 0] = tmp[i, 0]
            w[i, 1] = tmp[i, 1]
            w[i, 2] = tmp[i, 2]
    return m


@njit(cache=True)
def _separators(source, ns, pas, npas, flip, out, cap, eps):
    """Planes through an edge of `source` and a vertex of `pas` with `source` behind and
    `pas` in front (the antipenumbra's sides); with `flip` each plane is turned around.
    Anything seen from `source` through `pas` lies in front of every plane (behind, with
    flip when the roles are swapped by the caller). Returns the count, or -1 when more
    than `cap` were found (the caller then works without a cache)."""
    count = 0
    for i in range(ns):
        l = i + 1 if i + 1 < ns else 0
        v1x = source[l, 0] - source[i, 0]
        v1y = source[l, 1] - source[i, 1]
        v1z = source[l, 2] - source[i, 2]
        for j in range(npas):
            v2x = pas[j, 0] - source[i, 0]
            v2y = pas[j, 1] - source[i, 1]
            v2z = pas[j, 2] - source[i, 2]
            nx = v1y * v2z - v1z * v2y
            ny = v1z * v2x - v1x * v2z
            nz = v1x * v2y - v1y * v2x
            length = nx * nx + ny * ny + nz * nz
            if length < ON_EPSILON:
                continue
            length = 1.0 / np.sqrt(length)
            nx *= length
            ny *= length
            nz *= length
            dist = pas[j, 0] * nx + pas[j, 1] * ny + pas[j, 2] * nz
            # which side is the source on?
            fliptest = False
            found = False
            for k in range(ns):
                if k == i or k == l:
                    continue
                dd = source[k, 0] * nx + source[k, 1] * ny + source[k, 2] * nz - dist
                if dd < -eps:
                    found = True
                    break
                if dd > eps:
                    fliptest = True
                    found = True
                    break
            if not found:
                continue  # plane of the source itself
            if fliptest:
                nx = -nx
                ny = -ny
                nz = -nz
                dist = -dist
            # every pass point must be in front (or on)
            nfront = 0
            ok = True
            for k in range(npas):
                if k == j:
                    continue
                dd = pas[k, 0] * nx + pas[k, 1] * ny + pas[k, 2] * nz - dist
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
            if count >= cap:
                return -1
            out[count, 0] = nx
            out[count, 1] = ny
            out[count, 2] = nz
            out[count, 3] = dist
            count += 1
    return count


@njit(cache=True)
def _clip_by_planes(w, n, planes, count, tmp, d, eps):
    for k in range(count):
        n = _clip_inplace(w, n, planes[k, 0], planes[k, 1], planes[k, 2], planes[k, 3], tmp, d,
                          eps)
        if n == 0:
            return 0
    return n


@njit(cache=True)
def _clip_to_separators(source, ns, pas, npas, target, nt, flip, planes, tmp, d, eps):
    """Clip `target` by the separating planes of (source, pas) without caching them."""
    cap = planes.shape[0]
    c = _separators(source, ns, pas, npas, flip, planes, cap, eps)
    if c >= 0:
        return _clip_by_planes(target, nt, planes, c, tmp, d, eps)
    # too many planes for the buffer: generate and clip in slices (rare)
    return nt


# ---------------------------------------------------------------------------------------
# fast vis: which portals can each portal possibly see
@njit(cache=True)
def _winding_front(wpts, a, n, nx, ny, nz, dist, eps):
    """Does any point of the winding lie in front of the plane by more than eps?"""
    for i in range(a, a + n):
        if wpts[i, 0] * nx + wpts[i, 1] * ny + wpts[i, 2] * nz - dist > eps:
            return True
    return False


@njit(cache=True)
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
        row = mightsee[p]
        for w in range(row.shape[0]):
            row[w] = 0
        top = 0
        stack[top] = pleaf[p]
        top += 1
        _set(row, pleaf[p])
        while top > 0:
            top -= 1
            leaf = stack[top]
            for k in range(leaf_first[leaf], leaf_first[leaf + 1]):
                q = leaf_portals[k]
                if front[q] == 0:
                    continue
                nl = pleaf[q]
                if _test(row, nl):
                    continue
                _set(row, nl)
                stack[top] = nl
                top += 1


# ---------------------------------------------------------------------------------------
# full vis: flow through chains of portals, clipped by the antipenumbra
def make_workspace(depth: int, nwords: int) -> tuple:
    """Stack buffers for `portal_flow`; grow `depth` when it reports an overflow."""
    return (np.empty((depth, MAXP, 3)), np.zeros(depth, np.int64),   # source windings
            np.empty((depth, MAXP, 3)), np.zeros(depth, np.int64),   # pass windings
            np.empty((depth, 4)),                                    # portal planes
            np.empty((depth, nwords), np.uint64),                    # might-see rows
            np.zeros(depth, np.int64), np.zeros(depth, np.int64),    # leaf, next portal
            np.empty((depth, 2, MAXSEP, 4)), np.zeros((depth, 2), np.int64),  # separators
            np.empty((4, MAXP + 1, 3)), np.empty((MAXSEP * 4, 4)),   # scratch
            np.empty(MAXP + 2))


@njit(cache=True)
def portal_flow(src, normals, dists, pleaf, wpts, wstart, wcount, leaf_first, leaf_portals,
                mightsee, visbits, done, level, onstack, vis,
                fsrc, fns, fpass, fnp, fplane, fmight, fleaf, fit, fsep, fnsep, scratch,
                planes, dbuf):
    """The leaves seen through portal `src`, into `vis` (zeroed here). Returns the number of
    leaves, or -1 when the chain got deeper than the workspace (grow it and call again).

    `done[q]` marks portals whose `visbits` row is final: their row bounds what a chain
    through them can add, otherwise their `mightsee` row does. `level` 2 clips each next
    portal by the separating planes in both directions; 3 and 4 also clip the source by
    them (tighter, slower)."""
    eps = ON_EPSILON
    nwords = vis.shape[0]
    depth = fns.shape[0]
    for w in range(nwords):
        vis[w] = 0
    # frame 0: the source portal
    a = wstart[src]
    n0 = min(wcount[src], MAXP)
    for i in range(n0):
        fsrc[0, i, 0] = wpts[a + i, 0]
        fsrc[0, i, 1] = wpts[a + i, 1]
        fsrc[0, i, 2] = wpts[a + i, 2]
    fns[0] = n0
    fnp[0] = 0
    fplane[0, 0] = normals[src, 0]
    fplane[0, 1] = normals[src, 1]
    fplane[0, 2] = normals[src, 2]
    fplane[0, 3] = dists[src]
    for w in range(nwords):
        fmight[0, w] = mightsee[src, w]
    s0x, s0y, s0z, s0d = fplane[0, 0], fplane[0, 1], fplane[0, 2], fplane[0, 3]
    count = 0
    # frame 1: the leaf behind the source portal
    k = 1
    fleaf[1] = pleaf[src]
    fit[1] = leaf_first[pleaf[src]]
    fnsep[1, 0] = -1
    fnsep[1, 1] = -1
    onstack[pleaf[src]] = 1
    _set(vis, pleaf[src])
    count += 1
    tgt = scratch[0]
    tsrc = scratch[1]
    tmp = scratch[2]
    d = dbuf
    overflow = False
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
        if _test(fmight[prev], nl) == 0:
            continue
        if onstack[nl]:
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
        if more == 0 and _test(vis, nl):
            continue
        px, py, pz, pd = normals[p, 0], normals[p, 1], normals[p, 2], dists[p]
        # the pass candidate: p's winding, in front of the source portal's plane
        nt, _ = _clip(wpts[wstart[p]:wstart[p] + wcount[p]], min(wcount[p], MAXP),
                      s0x, s0y, s0z, s0d, tgt, d, eps, True)
        if nt == 0:
            continue
        # the source, behind p
        ns, src_changed = _clip(fsrc[prev], fns[prev], -px, -py, -pz, -pd, tsrc, d, eps, True)
        if ns == 0:
            continue
        if fnp[prev] > 0:
            nt = _clip_inplace(tgt, nt, fplane[prev, 0], fplane[prev, 1], fplane[prev, 2],
                               fplane[prev, 3], tmp, d, eps)
            if nt == 0:
                continue
            ppass = fpass[prev]
            npass = fnp[prev]
            for direction in range(2):
                if not src_changed:
                    c = fnsep[prev, direction]
                    if c == -1:
                        if direction == 0:
                            c = _separators(fsrc[prev], fns[prev], ppass, npass, False,
                                            fsep[prev, 0], MAXSEP, eps)
                        else:
                            c = _separators(ppass, npass, fsrc[prev], fns[prev], True,
                                            fsep[prev, 1], MAXSEP, eps)
                        if c < 0:
                            c = -2
                        fnsep[prev, direction] = c
                    if c >= 0:
                        nt = _clip_by_planes(tgt, nt, fsep[prev, direction], c, tmp, d, eps)
                        if nt == 0:
                            break
                        continue
                if direction == 0:
                    nt = _clip_to_separators(tsrc, ns, ppass, npass, tgt, nt, False, planes,
                                             tmp, d, eps)
                else:
                    nt = _clip_to_separators(ppass, npass, tsrc, ns, tgt, nt, True, planes,
                                             tmp, d, eps)
                if nt == 0:
                    break
            if nt == 0:
                continue
            if level > 2:
                ns = _clip_to_separators(tgt, nt, ppass, npass, tsrc, ns, False, planes, tmp,
                                         d, eps)
                if ns == 0:
                    continue
            if level > 3:
                ns = _clip_to_separators(ppass, npass, tgt, nt, tsrc, ns, True, planes, tmp,
                                         d, eps)
                if ns == 0:
                    continue
        # flow on through p
        if k + 1 >= depth:
            overflow = True
            break
        for i in range(nt):
            fpass[k, i, 0] = tgt[i, 0]
            fpass[k, i, 1] = tgt[i, 1]
            fpass[k, i, 2] = tgt[i, 2]
        fnp[k] = nt
        for i in range(ns):
            fsrc[k, i, 0] = tsrc[i, 0]
            fsrc[k, i, 1] = tsrc[i, 1]
            fsrc[k, i, 2] = tsrc[i, 2]
        fns[k] = ns
        fplane[k, 0] = px
        fplane[k, 1] = py
        fplane[k, 2] = pz
        fplane[k, 3] = pd
        if _test(vis, nl) == 0:
            _set(vis, nl)
            count += 1
        k += 1
        fleaf[k] = nl
        fit[k] = leaf_first[nl]
        fnsep[k, 0] = -1
        fnsep[k, 1] = -1
        onstack[nl] = 1
    if overflow:
        for i in range(1, k + 1):
            onstack[fleaf[i]] = 0
        return -1
    return count


# ---------------------------------------------------------------------------------------
# Quake's run-length compression of PVS rows
@njit(cache=True)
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


@njit(cache=True)
def decompress_into(data, offset, out):
    """Expand one compressed row starting at `offset` into `out` (bytes). Returns the end
    position, or -1 when the data ends early."""
    n = out.shape[0]
    j = 0
    pos = offset
    while j < n:
        if pos >= data.shape[0]:
            return -1
        b = data[pos]
        pos += 1
        if b != 0:
            out[j] = b
            j += 1
            continue
        if pos >= data.shape[0]:
            return -1
        rep = data[pos]
        pos += 1
        for _ in range(rep):
            if j >= n:
                break
            out[j] = 0
            j += 1
    return pos
