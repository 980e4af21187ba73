"""Numba kernels for the face steps: point welding, merging, subdivision, T-junctions, edges.

These loops run over every point and edge of a level (hundreds of thousands), so they live
here, compiled with numba, and `merge` / `tjunc` only prepare arrays and call them.

Spatial look-ups go through a uniform grid kept in an open-addressing hash table: each point
falls in the cell floor(p / cell) of its group (a model: points of different groups never
meet), and a cell's points are a run of `order`.
"""

from __future__ import annotations

import numpy as np

from brushwork.geometry.bsputil import luxel_span
from brushwork.geometry.winding import split_winding
from brushwork.jit import njit

# ---------------------------------------------------------------------------------------
# uniform grid in a hash table


@njit(cache=True, nogil=True)
def _hash(cx: int, cy: int, cz: int, g: int) -> int:
    return (cx * 73856093) ^ (cy * 19349663) ^ (cz * 83492791) ^ (g * 2654435761)


@njit(cache=True, nogil=True)
def build_grid(pts: np.ndarray, groups: np.ndarray, cell: float):
    """Hash every point into its grid cell.

    Returns (keys (T,4) int64, used (T,) bool, start (T,), count (T,), order (N,)): slot s
    holds cell keys[s] (x, y, z, group) whose points are order[start[s]:start[s]+count[s]],
    in increasing point index.
    """
    n = pts.shape[0]
    size = 16
    while size < 2 * n + 1:
        size *= 2
    mask = size - 1
    keys = np.zeros((size, 4), dtype=np.int64)
    used = np.zeros(size, dtype=np.bool_)
    count = np.zeros(size, dtype=np.int64)
    slot_of = np.empty(n, dtype=np.int64)
    inv = 1.0 / cell
    for i in range(n):
        cx = np.int64(np.floor(pts[i, 0] * inv))
        cy = np.int64(np.floor(pts[i, 1] * inv))
        cz = np.int64(np.floor(pts[i, 2] * inv))
        g = np.int64(groups[i])
        s = _hash(cx, cy, cz, g) & mask
        while used[s]:
            if keys[s, 0] == cx and keys[s, 1] == cy and keys[s, 2] == cz and keys[s, 3] == g:
                break
            s = (s + 1) & mask
        if not used[s]:
            used[s] = True
            keys[s, 0] = cx
            keys[s, 1] = cy
            keys[s, 2] = cz
            keys[s, 3] = g
        count[s] += 1
        slot_of[i] = s
    start = np.empty(size, dtype=np.int64)
    total = 0
    for s in range(size):
        start[s] = total
        total += count[s]
    fill = start.copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        s = slot_of[i]
        order[fill[s]] = i
        fill[s] += 1
    return keys, used, start, count, order


@njit(cache=True, nogil=True)
def grid_slot(keys, used, cx: int, cy: int, cz: int, g: int) -> int:
    """The slot of a cell, or -1 when no point lies in it."""
    mask = used.shape[0] - 1
    s = _hash(cx, cy, cz, g) & mask
    while used[s]:
        if keys[s, 0] == cx and keys[s, 1] == cy and keys[s, 2] == cz and keys[s, 3] == g:
            return s
        s = (s + 1) & mask
    return -1


# ---------------------------------------------------------------------------------------
# welding


@njit(cache=True, nogil=True)
def weld_points(pts: np.ndarray, groups: np.ndarray, eps: float):
    """Give points closer than `eps` (and of the same group) one vertex number.

    Greedy in point order: a point joins the first earlier vertex within `eps`, else starts
    a new one. Returns (ids (N,), reps (V,)): the vertex of each point and the point each
    vertex takes its position from.
    """
    n = pts.shape[0]
    keys, used, start, count, order = build_grid(pts, groups, eps)
    ids = np.full(n, -1, dtype=np.int64)
    reps = np.empty(n, dtype=np.int64)
    nv = 0
    inv = 1.0 / eps
    eps2 = eps * eps
    for p in range(n):
        cx = np.int64(np.floor(pts[p, 0] * inv))
        cy = np.int64(np.floor(pts[p, 1] * inv))
        cz = np.int64(np.floor(pts[p, 2] * inv))
        g = np.int64(groups[p])
        found = -1
        # own cell first: exact copies nearly always sit there
        for k in range(27):
            # k == 0 is the own cell, then the 26 neighbours (code 13 is the own cell)
            code = 13 if k == 0 else (k - 1 if k - 1 < 13 else k)
            dx = code % 3 - 1
            dy = (code // 3) % 3 - 1
            dz = code // 9 - 1
            s = grid_slot(keys, used, cx + dx, cy + dy, cz + dz, g)
            if s < 0:
                continue
            for m in range(start[s], start[s] + count[s]):
                q = order[m]
                if q >= p:
                    break
                r = reps[ids[q]]
                ddx = pts[r, 0] - pts[p, 0]
                ddy = pts[r, 1] - pts[p, 1]
                ddz = pts[r, 2] - pts[p, 2]
                if ddx * ddx + ddy * ddy + ddz * ddz < eps2:
                    found = ids[q]
                    break
            if found >= 0:
                break
        if found < 0:
            found = nv
            reps[nv] = p
            nv += 1
        ids[p] = found
    return ids, reps[:nv].copy()


# ---------------------------------------------------------------------------------------
# merging


@njit(cache=True, nogil=True)
def _corner(prev: np.ndarray, q: np.ndarray, nxt: np.ndarray, normal: np.ndarray, eps: float):
    """How the outline turns at q: 1 convex, 0 straight on (q can go), -1 concave or back."""
    ex = q[0] - prev[0]
    ey = q[1] - prev[1]
    ez = q[2] - prev[2]
    le = np.sqrt(ex * ex + ey * ey + ez * ez)
    if le < 1e-12:
        return -1
    ex /= le
    ey /= le
    ez /= le
    # m = normal x e points to the outside of a clockwise (seen from the front) outline
    mx = normal[1] * ez - normal[2] * ey
    my = normal[2] * ex - normal[0] * ez
    mz = normal[0] * ey - normal[1] * ex
    wx = nxt[0] - q[0]
    wy = nxt[1] - q[1]
    wz = nxt[2] - q[2]
    s = wx * mx + wy * my + wz * mz
    if s > eps:
        return -1
    if s < -eps:
        return 1
    if wx * ex + wy * ey + wz * ez <= 0.0:
        return -1  # the outline doubles back on itself
    return 0


@njit(cache=True, nogil=True)
def merge_into(P: np.ndarray, I: np.ndarray, s1: int, n1: int, s2: int, n2: int,
               normal: np.ndarray, eps: float, out: int) -> int:
    """Join polygons P[s1:s1+n1] and P[s2:s2+n2] (point ids in I) if they share an edge
    walked in opposite directions and their union is convex.

    The union is written at P[out:], I[out:] (room for n1 + n2 - 2 points is needed);
    returns its point count, or 0 when they do not join. Corners at the ends of the
    shared edge that come out straight are dropped.
    """
    fi = -1
    fj = -1
    for i in range(n1):
        a = I[s1 + i]
        b = I[s1 + (i + 1) % n1]
        for j in range(n2):
            if I[s2 + j] == b and I[s2 + (j + 1) % n2] == a:
                fi = i
                fj = j
                break
        if fi >= 0:
            break
    if fi < 0:
        return 0
    # the union runs: f1 from b (after the edge) round to a, then f2 after a round to
    # before b. Corner at a: f1's point before a, a, f2's point after a.
    ia = s1 + fi
    ib = s1 + (fi + 1) % n1
    ca = _corner(P[s1 + (fi - 1 + n1) % n1], P[ia], P[s2 + (fj + 2) % n2], normal, eps)
    if ca < 0:
        return 0
    cb = _corner(P[s2 + (fj - 1 + n2) % n2], P[ib], P[s1 + (fi + 2) % n1], normal, eps)
    if cb < 0:
        return 0
    m = 0
    for k in range(n1):
        src = s1 + (fi + 1 + k) % n1
        if (k == 0 and cb == 0) or (k == n1 - 1 and ca == 0):
            continue
        for c in range(3):
            P[out + m, c] = P[src, c]
        I[out + m] = I[src]
        m += 1
    for k in range(n2 - 2):
        src = s2 + (fj + 2 + k) % n2
        for c in range(3):
            P[out + m, c] = P[src, c]
        I[out + m] = I[src]
        m += 1
    if m < 3:
        return 0
    return m


# ---------------------------------------------------------------------------------------
# subdivision to the lightmap limit


@njit(cache=True, nogil=True)
def lightmap_widths(pts: np.ndarray, starts: np.ndarray, counts: np.ndarray,
                    vecs: np.ndarray, tol: float) -> np.ndarray:
    """Luxels a side (s, t) of each face's lightmap (see `luxel_span`)."""
    nf = starts.shape[0]
    out = np.zeros((nf, 2), dtype=np.int64)
    for f in range(nf):
        for ax in range(2):
            lo = 1e30
            hi = -1e30
            for k in range(starts[f], starts[f] + counts[f]):
                s = (pts[k, 0] * vecs[f, ax, 0] + pts[k, 1] * vecs[f, ax, 1]
                     + pts[k, 2] * vecs[f, ax, 2] + vecs[f, ax, 3])
                lo = min(lo, s)
                hi = max(hi, s)
            if counts[f] > 0:
                a, b = luxel_span(lo, hi, tol)
                out[f, ax] = b - a + 1
    return out


@njit(cache=True, nogil=True)
def _s_range(w: np.ndarray, vec: np.ndarray):
    lo = 1e30
    hi = -1e30
    for k in range(w.shape[0]):
        s = w[k, 0] * vec[0] + w[k, 1] * vec[1] + w[k, 2] * vec[2] + vec[3]
        lo = min(lo, s)
        hi = max(hi, s)
    return lo, hi


@njit(cache=True, nogil=True)
def subdivide_winding(w: np.ndarray, vecs: np.ndarray, max_luxels: int, tol: float,
                      eps: float):
    """Cut a winding along lines of constant s, then t, until no piece's lightmap is wider
    than `max_luxels`. Returns the pieces' points one after another and their counts.

    Each cut lies half a luxel before the last luxel line a piece may reach, so piece ends
    never sit on a luxel line where float32 round-off in the engine could add a luxel.
    """
    pieces = [w]
    for ax in range(2):
        vec = vecs[ax]
        vlen = np.sqrt(vec[0] * vec[0] + vec[1] * vec[1] + vec[2] * vec[2])
        done = []
        for piece in pieces:
            cur = piece
            guard = 0
            while True:
                lo, hi = _s_range(cur, vec)
                first, last = luxel_span(lo, hi, tol)
                width = last - first + 1
                if width <= max_luxels or vlen < 1e-12 or guard > 100000:
                    done.append(cur)
                    break
                guard += 1
                base = first * 16.0
                cut = base + (max_luxels - 1) * 16.0 - 8.0
                normal = vec[:3] / vlen
                dist = (cut - vec[3]) / vlen
                front, back = split_winding(cur, normal, dist, eps)
                if back.shape[0] < 3 or front.shape[0] < 3:
                    done.append(cur)
                    break
                done.append(back)
                cur = front
        pieces = done
    total = 0
    for p in pieces:
        total += p.shape[0]
    out = np.empty((total, 3))
    counts = np.empty(len(pieces), dtype=np.int64)
    c = 0
    for i in range(len(pieces)):
        p = pieces[i]
        for k in range(p.shape[0]):
            for j in range(3):
                out[c + k, j] = p[k, j]
        counts[i] = p.shape[0]
        c += p.shape[0]
    return out, counts


# ---------------------------------------------------------------------------------------
# T-junctions


@njit(cache=True, nogil=True)
def _collect_on_edge(verts, a: int, b: int, slot: int, start, count, order,
                     line_eps: float, end_eps: float, cand_v, cand_t, nc: int):
    """Add the vertices of one grid cell that lie on segment a-b strictly inside it."""
    ax = verts[a, 0]
    ay = verts[a, 1]
    az = verts[a, 2]
    dx = verts[b, 0] - ax
    dy = verts[b, 1] - ay
    dz = verts[b, 2] - az
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    dx /= length
    dy /= length
    dz /= length
    le2 = line_eps * line_eps
    for m in range(start[slot], start[slot] + count[slot]):
        v = order[m]
        if v == a or v == b:
            continue
        px = verts[v, 0] - ax
        py = verts[v, 1] - ay
        pz = verts[v, 2] - az
        t = px * dx + py * dy + pz * dz
        if t <= end_eps or t >= length - end_eps:
            continue
        ox = px - t * dx
        oy = py - t * dy
        oz = pz - t * dz
        if ox * ox + oy * oy + oz * oz > le2:
            continue
        dup = False
        for k in range(nc):
            if cand_v[k] == v:
                dup = True
                break
        if dup:
            continue
        if nc >= cand_v.shape[0]:
            return nc  # more than the buffer holds: keep what we have
        cand_v[nc] = v
        cand_t[nc] = t
        nc += 1
    return nc


@njit(cache=True, nogil=True)
def _sort_by_key(key: np.ndarray, val: np.ndarray, n: int) -> None:
    """Sort key[:n] ascending, val[:n] along, equal keys keeping their order (an insertion
    sort: a few points per edge; numba's own sort would cost more to compile than to run)."""
    for i in range(1, n):
        k = key[i]
        v = val[i]
        j = i
        while j > 0 and k < key[j - 1]:
            key[j] = key[j - 1]
            val[j] = val[j - 1]
            j -= 1
        key[j] = k
        val[j] = v


@njit(cache=True, nogil=True)
def mend_tjunctions(verts: np.ndarray, vgroup: np.ndarray, ids: np.ndarray,
                    fstart: np.ndarray, flen: np.ndarray, fgroup: np.ndarray,
                    cell: float, line_eps: float, end_eps: float):
    """Drop repeated vertices from each face's outline and insert, in order, every vertex
    of its group that lies on one of its edges (strictly between the ends).

    Returns (new ids, new starts, new counts, number of inserted vertices).
    """
    keys, used, start, count, order = build_grid(verts, vgroup, cell)
    nf = fstart.shape[0]
    out = np.empty(ids.shape[0] + 16, dtype=np.int64)
    ostart = np.empty(nf, dtype=np.int64)
    olen = np.empty(nf, dtype=np.int64)
    no = 0
    inserted = 0
    cand_v = np.empty(4096, dtype=np.int64)
    cand_t = np.empty(4096)
    loop = np.empty(1024, dtype=np.int64)
    inv = 1.0 / cell
    for f in range(nf):
        ostart[f] = no
        g = fgroup[f]
        # the outline without repeated vertices
        n = 0
        if flen[f] > loop.shape[0]:
            loop = np.empty(flen[f] * 2, dtype=np.int64)
        for k in range(fstart[f], fstart[f] + flen[f]):
            v = ids[k]
            if n > 0 and loop[n - 1] == v:
                continue
            loop[n] = v
            n += 1
        while n > 1 and loop[n - 1] == loop[0]:
            n -= 1
        for e in range(n):
            a = loop[e]
            b = loop[(e + 1) % n]
            if no + 1 >= out.shape[0]:
                out = _grow_int(out, out.shape[0] * 2)
            out[no] = a
            no += 1
            if n < 2 or a == b:
                continue
            lox = min(verts[a, 0], verts[b, 0]) - line_eps
            loy = min(verts[a, 1], verts[b, 1]) - line_eps
            loz = min(verts[a, 2], verts[b, 2]) - line_eps
            hix = max(verts[a, 0], verts[b, 0]) + line_eps
            hiy = max(verts[a, 1], verts[b, 1]) + line_eps
            hiz = max(verts[a, 2], verts[b, 2]) + line_eps
            c0x = np.int64(np.floor(lox * inv))
            c0y = np.int64(np.floor(loy * inv))
            c0z = np.int64(np.floor(loz * inv))
            c1x = np.int64(np.floor(hix * inv))
            c1y = np.int64(np.floor(hiy * inv))
            c1z = np.int64(np.floor(hiz * inv))
            box = (c1x - c0x + 1) * (c1y - c0y + 1) * (c1z - c0z + 1)
            ex = verts[b, 0] - verts[a, 0]
            ey = verts[b, 1] - verts[a, 1]
            ez = verts[b, 2] - verts[a, 2]
            length = np.sqrt(ex * ex + ey * ey + ez * ez)
            steps = np.int64(length * inv) + 1
            nc = np.int64(0)  # not the literal 0: each literal type is a compile of its own
            if box <= 27 * (steps + 1):
                # the cells of the edge's box (few for the usual axial edge)
                for cx in range(c0x, c1x + 1):
                    for cy in range(c0y, c1y + 1):
                        for cz in range(c0z, c1z + 1):
                            s = grid_slot(keys, used, cx, cy, cz, g)
                            if s >= 0:
                                nc = _collect_on_edge(verts, a, b, s, start, count,
                                                      order, line_eps, end_eps, cand_v,
                                                      cand_t, nc)
            else:
                # a long diagonal edge: walk it a cell at a time, looking at the cells round
                # each step (every point within a cell of the step is among them)
                lastx = np.int64(-(1 << 60))
                lasty = lastx
                lastz = lastx
                for st in range(steps + 1):
                    fr = st / steps
                    px = verts[a, 0] + fr * ex
                    py = verts[a, 1] + fr * ey
                    pz = verts[a, 2] + fr * ez
                    qx = np.int64(np.floor(px * inv))
                    qy = np.int64(np.floor(py * inv))
                    qz = np.int64(np.floor(pz * inv))
                    if qx == lastx and qy == lasty and qz == lastz:
                        continue
                    lastx = qx
                    lasty = qy
                    lastz = qz
                    for cx in range(qx - 1, qx + 2):
                        for cy in range(qy - 1, qy + 2):
                            for cz in range(qz - 1, qz + 2):
                                s = grid_slot(keys, used, cx, cy, cz, g)
                                if s >= 0:
                                    nc = _collect_on_edge(verts, a, b, s, start,
                                                          count, order, line_eps, end_eps,
                                                          cand_v, cand_t, nc)
            if nc == 0:
                continue
            _sort_by_key(cand_t, cand_v, nc)
            if no + nc + 1 >= out.shape[0]:
                out = _grow_int(out, out.shape[0] * 2 + nc)
            for k in range(nc):
                out[no] = cand_v[k]
                no += 1
            inserted += nc
        olen[f] = no - ostart[f]
    return out[:no].copy(), ostart, olen, inserted


# ---------------------------------------------------------------------------------------
# edges


@njit(cache=True, nogil=True)
def pair_edges(use_a: np.ndarray, use_b: np.ndarray, order: np.ndarray, same: np.ndarray):
    """Number the edges as Quake engines share them.

    Uses are walked in `order` (sorted by undirected edge, then sharing class, then use
    number); `same[k]` says whether order[k] has the same undirected edge and class as
    order[k-1]. A use takes an edge that an earlier use made in the opposite direction and
    that no other use has taken yet; otherwise it makes a new edge. Edges are numbered
    from 1 in the order of the uses that made them. Returns (edges (E+1,2), surfedges).
    """
    n = use_a.shape[0]
    surf_tmp = np.empty(n, dtype=np.int64)   # +-(temporary edge number + 1)
    maker = np.empty(n, dtype=np.int64)      # the use that made each temporary edge
    ne = 0
    # open edges of the current group, per direction, as a queue
    open_f = np.empty(n, dtype=np.int64)
    open_b = np.empty(n, dtype=np.int64)
    hf = 0
    tf = 0
    hb = 0
    tb = 0
    for k in range(n):
        u = order[k]
        if k == 0 or not same[k]:
            hf = 0
            tf = 0
            hb = 0
            tb = 0
        fwd = use_a[u] < use_b[u]
        if fwd:
            if hb < tb:
                e = open_b[hb]
                hb += 1
                surf_tmp[u] = -(e + 1)
                continue
            maker[ne] = u
            open_f[tf] = ne
            tf += 1
        else:
            if hf < tf:
                e = open_f[hf]
                hf += 1
                surf_tmp[u] = -(e + 1)
                continue
            maker[ne] = u
            open_b[tb] = ne
            tb += 1
        surf_tmp[u] = ne + 1
        ne += 1
    # makers are distinct uses: rank the edges by their maker with one pass over the uses
    made = np.full(n, -1, dtype=np.int64)
    for e in range(ne):
        made[maker[e]] = e
    rank = np.empty(ne, dtype=np.int64)
    r = 0
    for u in range(n):
        if made[u] >= 0:
            r += 1
            rank[made[u]] = r
    edges = np.zeros((ne + 1, 2), dtype=np.int64)
    for e in range(ne):
        u = maker[e]
        edges[rank[e], 0] = use_a[u]
        edges[rank[e], 1] = use_b[u]
    surf = np.empty(n, dtype=np.int32)
    for u in range(n):
        s = surf_tmp[u]
        if s > 0:
            surf[u] = rank[s - 1]
        else:
            surf[u] = -rank[-s - 1]
    return edges, surf


# ---------------------------------------------------------------------------------------
# merging a whole level


@njit(cache=True, nogil=True)
def _edge_slot(tk, tused, a: int, b: int, g: int, create: bool) -> int:
    mask = tused.shape[0] - 1
    s = _hash(a, b, g, np.int64(1)) & mask
    while tused[s]:
        if tk[s, 0] == a and tk[s, 1] == b and tk[s, 2] == g:
            return s
        s = (s + 1) & mask
    if not create:
        return -1
    tused[s] = True
    tk[s, 0] = a
    tk[s, 1] = b
    tk[s, 2] = g
    return s


@njit(cache=True, nogil=True)
def _grow_pts(arr: np.ndarray, need: int) -> np.ndarray:
    if need <= arr.shape[0]:
        return arr
    out = np.empty((max(need, arr.shape[0] * 2), 3))
    for i in range(arr.shape[0]):
        for c in range(3):
            out[i, c] = arr[i, c]
    return out


@njit(cache=True, nogil=True)
def _grow_int(arr: np.ndarray, need: int) -> np.ndarray:
    if need <= arr.shape[0]:
        return arr
    out = np.empty(max(need, arr.shape[0] * 2), dtype=arr.dtype)
    for i in range(arr.shape[0]):
        out[i] = arr[i]
    return out


@njit(cache=True, nogil=True)
def merge_all(pts: np.ndarray, pids: np.ndarray, starts: np.ndarray, counts: np.ndarray,
              group: np.ndarray, order: np.ndarray, normals: np.ndarray, eps: float):
    """Merge faces of the same group that share an edge (walked in opposite directions)
    while the union stays convex, until nothing more merges.

    Faces of a group are tried in input order (`order`: the faces by group, a stable sort);
    a merged face is tried again at once.
    Returns (points, starts, counts) of all faces made, whether each is still whole
    (`alive`), and `parent`: the face each one was merged into (itself when none).
    Face ids 0..F-1 are the input faces; merged faces follow.
    """
    nf0 = starts.shape[0]
    cap_f = 2 * nf0 + 1
    fstart = np.empty(cap_f, dtype=np.int64)
    flen = np.empty(cap_f, dtype=np.int64)
    alive = np.zeros(cap_f, dtype=np.bool_)
    parent = np.arange(cap_f)
    total = 0
    for f in range(nf0):
        total += counts[f]
    P = np.empty((total + 1024, 3))
    I = np.empty(total + 1024, dtype=np.int64)
    npts = np.int64(0)
    for f in range(nf0):
        fstart[f] = npts
        flen[f] = counts[f]
        alive[f] = True
        for k in range(counts[f]):
            for c in range(3):
                P[npts, c] = pts[starts[f] + k, c]
            I[npts] = pids[starts[f] + k]
            npts += 1
    nfaces = nf0
    # directed edges (a, b, group) -> chain of faces having them
    size = 16
    while size < 2 * (total + 2 * nf0) + 1:
        size *= 2
    tk = np.empty((size, 3), dtype=np.int64)
    tused = np.zeros(size, dtype=np.bool_)
    thead = np.full(size, -1, dtype=np.int64)
    ent_face = np.empty(total + 1024, dtype=np.int64)
    ent_next = np.empty(total + 1024, dtype=np.int64)
    nent = 0
    for f in range(nf0):
        n = flen[f]
        s0 = fstart[f]
        for k in range(n):
            s = _edge_slot(tk, tused, I[s0 + k], I[s0 + (k + 1) % n], group[f], np.bool_(True))
            ent_face[nent] = f
            ent_next[nent] = thead[s]
            thead[s] = nent
            nent += 1
    stack = np.empty(cap_f, dtype=np.int64)
    gi = 0
    while gi < nf0:
        gj = gi
        while gj < nf0 and group[order[gj]] == group[order[gi]]:
            gj += 1
        g = group[order[gi]]
        normal = normals[order[gi]]
        if gj - gi > 1:
            top = 0
            for k in range(gj - 1, gi - 1, -1):
                stack[top] = order[k]
                top += 1
            while top > 0:
                top -= 1
                f = stack[top]
                if not alive[f]:
                    continue
                n = flen[f]
                s0 = fstart[f]
                merged = -1
                for k in range(n):
                    a = I[s0 + k]
                    b = I[s0 + (k + 1) % n]
                    slot = _edge_slot(tk, tused, b, a, g, np.bool_(False))
                    if slot < 0:
                        continue
                    e = thead[slot]
                    while e >= 0:
                        h = ent_face[e]
                        e = ent_next[e]
                        if h == f or not alive[h]:
                            continue
                        P = _grow_pts(P, npts + n + flen[h])
                        I = _grow_int(I, npts + n + flen[h])
                        m = merge_into(P, I, s0, n, fstart[h], flen[h], normal, eps, npts)
                        if m == 0:
                            continue
                        nid = nfaces
                        nfaces += 1
                        fstart[nid] = npts
                        flen[nid] = m
                        alive[nid] = True
                        alive[f] = False
                        alive[h] = False
                        parent[f] = nid
                        parent[h] = nid
                        npts += m
                        ent_face = _grow_int(ent_face, nent + m)
                        ent_next = _grow_int(ent_next, nent + m)
                        for q in range(m):
                            s = _edge_slot(tk, tused, I[npts - m + q],
                                           I[npts - m + (q + 1) % m], g, np.bool_(True))
                            ent_face[nent] = nid
                            ent_next[nent] = thead[s]
                            thead[s] = nent
                            nent += 1
                        merged = nid
                        break
                    if merged >= 0:
                        break
                if merged >= 0:
                    stack[top] = merged
                    top += 1
        gi = gj
    return (P[:npts].copy(), fstart[:nfaces].copy(), flen[:nfaces].copy(),
            alive[:nfaces].copy(), parent[:nfaces].copy())
