"""Numba kernels of the light stage: sample points, visibility, light gathering, resampling.

Everything here works on flat numpy arrays that `brushwork.light.compile` prepares: faces are groups
of samples (`first`, `count` into a (n, 3) array of points), lights are rows of a float
array whose columns are named by the L_* constants. The kernels are serial and release the
interpreter: the costly passes run on chunks of faces in threads (`brushwork.light.compile`).
numba's `parallel=True` would double each kernel's first compile for passes that take a
fraction of a second.
"""

from __future__ import annotations

import math

import numpy as np

from brushwork.formats.contents import SKY, SOLID
from brushwork.geometry.bsputil import decode_row, leaf_at, luxel_span
from brushwork.geometry.raytrace import (
    SEALED_LIQUID,
    STACK_DEPTH,
    common_node,
    first_hit,
    hull_clear,
    hull_side,
    points_blocked,
    prism_clear,
    prism_node,
    walk_on,
)
from brushwork.jit import njit

# Columns of the light table -----------------------------------------------------------------
L_X, L_Y, L_Z = 0, 1, 2          # origin (or patch centre)
L_R, L_G, L_B = 3, 4, 5          # colour, 0-1 (for patches: radiosity per channel)
L_VALUE = 6                      # `light` value (patches: 1)
L_ATTEN = 7                      # distance scale: `wait` x worldspawn `_dist`
L_ANGLESCALE = 8                 # how much the incidence angle matters (0-1)
L_FADEDIST = 9                   # beyond this distance the light adds less than the gate
L_FORMULA = 10                   # F_* below
L_SPOTX, L_SPOTY, L_SPOTZ = 11, 12, 13   # spotlight direction (unit)
L_SPOTFALLOFF = 14               # -cos(half cone angle)
L_SPOTFALLOFF2 = 15              # -cos(half soft angle)
L_SPOT = 16                      # 1 for a spotlight
L_SLOT = 17                      # output style slot
L_NX, L_NY, L_NZ = 18, 19, 20    # patch normal
L_AREA = 21                      # patch area
L_LEAF = 22                      # leaf that holds the light
L_FALLOFF = 23                   # `_falloff` distance of a linear light (0: none)
L_DIRT = 24                      # 1 when ambient occlusion darkens this light
L_DIRTSCALE = 25
L_DIRTGAIN = 26
L_COLS = 27

# Columns of the sun table
S_X, S_Y, S_Z = 0, 1, 2          # unit direction toward the sun
S_VALUE = 3
S_R, S_G, S_B = 4, 5, 6
S_ANGLESCALE = 7
S_SLOT = 8
S_DIRT = 9
S_COLS = 10

# F_BOUNCE: a face passing on light, value / max(distance, 128)^2 times both cosines
F_LINEAR, F_INVERSE, F_INVERSE2, F_INFINITE, F_LOCALMIN, F_INVERSE2A, F_AREA, F_BOUNCE = \
    range(8)
LF_SCALE = 128.0

MODE_ADD = 0
MODE_MAX = 1


# Face geometry --------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def face_geometry(f_plane, f_side, f_firstedge, f_numedges, f_texinfo, surfedges, edge_v,
                  verts, pnormal, pdist, tex_vecs, tex_flags, special_flag,
                  out_normal, out_dist, out_centroid, out_area, out_texmins, out_extents,
                  out_mid, out_inv, out_valid):
    """Per face: plane (facing out), centroid, area, lightmap extents and texture->world map.

    `out_valid` is 0 for faces that get no lightmap (special textures), 2 for faces whose
    texture axes lie in the plane (no usable mapping), 1 otherwise.
    """
    nf = f_plane.shape[0]
    for f in range(nf):
        p = f_plane[f]
        sgn = -1.0 if f_side[f] != 0 else 1.0
        nx = pnormal[p, 0] * sgn
        ny = pnormal[p, 1] * sgn
        nz = pnormal[p, 2] * sgn
        out_normal[f, 0] = nx
        out_normal[f, 1] = ny
        out_normal[f, 2] = nz
        out_dist[f] = pdist[p] * sgn
        ti = f_texinfo[f]
        if tex_flags[ti] & special_flag:
            out_valid[f] = 0
        else:
            out_valid[f] = 1
        n = f_numedges[f]
        first = f_firstedge[f]
        smin = 1e30
        smax = -1e30
        tmin = 1e30
        tmax = -1e30
        # centroid by fan triangles
        cx = 0.0
        cy = 0.0
        cz = 0.0
        area = 0.0
        e0 = surfedges[first]
        v0 = edge_v[e0, 0] if e0 >= 0 else edge_v[-e0, 1]
        ax = verts[v0, 0]
        ay = verts[v0, 1]
        az = verts[v0, 2]
        for k in range(n):
            e = surfedges[first + k]
            v = edge_v[e, 0] if e >= 0 else edge_v[-e, 1]
            x = verts[v, 0]
            y = verts[v, 1]
            z = verts[v, 2]
            s = x * tex_vecs[ti, 0, 0] + y * tex_vecs[ti, 0, 1] + z * tex_vecs[ti, 0, 2] \
                + tex_vecs[ti, 0, 3]
            t = x * tex_vecs[ti, 1, 0] + y * tex_vecs[ti, 1, 1] + z * tex_vecs[ti, 1, 2] \
                + tex_vecs[ti, 1, 3]
            smin = min(smin, s)
            smax = max(smax, s)
            tmin = min(tmin, t)
            tmax = max(tmax, t)
            if 0 < k < n - 1:
                e2 = surfedges[first + k + 1]
                w = edge_v[e2, 0] if e2 >= 0 else edge_v[-e2, 1]
                ux = x - ax
                uy = y - ay
                uz = z - az
                wx = verts[w, 0] - ax
                wy = verts[w, 1] - ay
                wz = verts[w, 2] - az
                crx = uy * wz - uz * wy
                cry = uz * wx - ux * wz
                crz = ux * wy - uy * wx
                a = 0.5 * math.sqrt(crx * crx + cry * cry + crz * crz)
                area += a
                cx += a * (ax + x + verts[w, 0]) / 3.0
                cy += a * (ay + y + verts[w, 1]) / 3.0
                cz += a * (az + z + verts[w, 2]) / 3.0
        if area > 0.0:
            cx /= area
            cy /= area
            cz /= area
        else:
            cx = ax
            cy = ay
            cz = az
        out_centroid[f, 0] = cx
        out_centroid[f, 1] = cy
        out_centroid[f, 2] = cz
        out_area[f] = area
        s0, s1 = luxel_span(smin, smax, 0.0)
        t0, t1 = luxel_span(tmin, tmax, 0.0)
        out_texmins[f, 0] = s0
        out_texmins[f, 1] = t0
        out_extents[f, 0] = s1 - s0
        out_extents[f, 1] = t1 - t0
        out_mid[f, 0] = cx * tex_vecs[ti, 0, 0] + cy * tex_vecs[ti, 0, 1] \
            + cz * tex_vecs[ti, 0, 2] + tex_vecs[ti, 0, 3]
        out_mid[f, 1] = cx * tex_vecs[ti, 1, 0] + cy * tex_vecs[ti, 1, 1] \
            + cz * tex_vecs[ti, 1, 2] + tex_vecs[ti, 1, 3]
        # Inverse of the rows (S, T, N): world = inv @ (s - s0, t - t0, dist + offset).
        m00 = tex_vecs[ti, 0, 0]
        m01 = tex_vecs[ti, 0, 1]
        m02 = tex_vecs[ti, 0, 2]
        m10 = tex_vecs[ti, 1, 0]
        m11 = tex_vecs[ti, 1, 1]
        m12 = tex_vecs[ti, 1, 2]
        m20 = nx
        m21 = ny
        m22 = nz
        det = (m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20)
               + m02 * (m10 * m21 - m11 * m20))
        slen = math.sqrt(m00 * m00 + m01 * m01 + m02 * m02)
        tlen = math.sqrt(m10 * m10 + m11 * m11 + m12 * m12)
        if abs(det) < 1e-6 * max(slen * tlen, 1e-12):
            if out_valid[f] == 1:
                out_valid[f] = 2
            det = 1.0
        out_inv[f, 0, 0] = (m11 * m22 - m12 * m21) / det
        out_inv[f, 0, 1] = (m02 * m21 - m01 * m22) / det
        out_inv[f, 0, 2] = (m01 * m12 - m02 * m11) / det
        out_inv[f, 1, 0] = (m12 * m20 - m10 * m22) / det
        out_inv[f, 1, 1] = (m00 * m22 - m02 * m20) / det
        out_inv[f, 1, 2] = (m02 * m10 - m00 * m12) / det
        out_inv[f, 2, 0] = (m10 * m21 - m11 * m20) / det
        out_inv[f, 2, 1] = (m01 * m20 - m00 * m21) / det
        out_inv[f, 2, 2] = (m00 * m11 - m01 * m10) / det


@njit(cache=True, nogil=True)
def _tex_to_world(inv, f, s0, t0, dist, s, t, out, k):
    a = s - s0
    b = t - t0
    out[k, 0] = inv[f, 0, 0] * a + inv[f, 0, 1] * b + inv[f, 0, 2] * dist
    out[k, 1] = inv[f, 1, 0] * a + inv[f, 1, 1] * b + inv[f, 1, 2] * dist
    out[k, 2] = inv[f, 2, 0] * a + inv[f, 2, 1] * b + inv[f, 2, 2] * dist


@njit(cache=True, nogil=True)
def sample_points(faces, first, texmins, extents, mid, inv, fdist, normal, tex_vecs,
                  f_texinfo, oversample, tree, head, out_pos, out_fixed):
    """World points of every sample of the given faces, one unit in front of the face.

    Samples lie on the texture-aligned grid that the engine uses for the lightmap, so
    points at the grid's edges can fall outside the face and inside a wall. Such a point is
    pulled back along the line from the face's middle until that line is clear, so a
    sample never sits in solid and never sees through a wall. `out_fixed` counts them.
    """
    step = 16.0 / oversample
    for j in range(faces.shape[0]):
        f = faces[j]
        ti = f_texinfo[f]
        s0 = tex_vecs[ti, 0, 3]
        t0 = tex_vecs[ti, 1, 3]
        dist = fdist[f] + 1.0
        w = (extents[f, 0] + 1) * oversample
        h = (extents[f, 1] + 1) * oversample
        starts = (texmins[f, 0] - 0.5 + 0.5 / oversample) * 16.0
        startt = (texmins[f, 1] - 0.5 + 0.5 / oversample) * 16.0
        midp = np.empty((1, 3))
        _tex_to_world(inv, f, s0, t0, dist, mid[f, 0], mid[f, 1], midp, 0)
        mx = midp[0, 0]
        my = midp[0, 1]
        mz = midp[0, 2]
        mid_leaf = leaf_at(tree, head, mx, my, mz)
        mid_ok = tree[4][mid_leaf] != SOLID
        sn = np.empty(2 * STACK_DEPTH, np.int32)
        sf = np.empty(2 * STACK_DEPTH, np.float64)
        base = first[j]
        fixed = 0
        for t in range(h):
            for s in range(w):
                k = base + t * w + s
                _tex_to_world(inv, f, s0, t0, dist, starts + s * step, startt + t * step,
                              out_pos, k)
                if not mid_ok:
                    continue
                px = out_pos[k, 0]
                py = out_pos[k, 1]
                pz = out_pos[k, 2]
                c, fr, _pl = first_hit(tree, head, mx, my, mz, px, py, pz, sn, sf)
                if c != 0:
                    dx = px - mx
                    dy = py - my
                    dz = pz - mz
                    ln = math.sqrt(dx * dx + dy * dy + dz * dz)
                    back = max(fr - 1.0 / ln if ln > 0 else 0.0, 0.0)
                    out_pos[k, 0] = mx + dx * back
                    out_pos[k, 1] = my + dy * back
                    out_pos[k, 2] = mz + dz * back
                    fixed += 1
        out_fixed[j] = fixed


@njit(cache=True, nogil=True)
def inside_face(faces, first, texmins, extents, f_firstedge, f_numedges, f_texinfo,
                surfedges, edge_v, verts, tex_vecs, out_inside):
    """1 for each luxel whose texture-space centre lies inside its face's polygon."""
    for j in range(faces.shape[0]):
        f = faces[j]
        ti = f_texinfo[f]
        n = f_numedges[f]
        ss = np.empty(n)
        tt = np.empty(n)
        for k in range(n):
            e = surfedges[f_firstedge[f] + k]
            v = edge_v[e, 0] if e >= 0 else edge_v[-e, 1]
            x = verts[v, 0]
            y = verts[v, 1]
            z = verts[v, 2]
            ss[k] = x * tex_vecs[ti, 0, 0] + y * tex_vecs[ti, 0, 1] + z * tex_vecs[ti, 0, 2]
            tt[k] = x * tex_vecs[ti, 1, 0] + y * tex_vecs[ti, 1, 1] + z * tex_vecs[ti, 1, 2]
        # orientation of the polygon in texture space
        area2 = 0.0
        for k in range(n):
            k2 = (k + 1) % n
            area2 += ss[k] * tt[k2] - ss[k2] * tt[k]
        sgn = 1.0 if area2 >= 0 else -1.0
        w = extents[f, 0] + 1
        h = extents[f, 1] + 1
        for t in range(h):
            for s in range(w):
                ps = (texmins[f, 0] + s) * 16.0 - tex_vecs[ti, 0, 3]
                pt = (texmins[f, 1] + t) * 16.0 - tex_vecs[ti, 1, 3]
                inside = 1
                for k in range(n):
                    k2 = (k + 1) % n
                    ex = ss[k2] - ss[k]
                    ey = tt[k2] - tt[k]
                    cr = (ex * (pt - tt[k]) - ey * (ps - ss[k])) * sgn
                    ln = math.sqrt(ex * ex + ey * ey)
                    if cr < -0.01 * ln:
                        inside = 0
                        break
                out_inside[first[j] + t * w + s] = inside


# Visibility -----------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def face_leaves(pos, first, count, tree, head, out_leaf):
    """Each point's leaf (`bsputil.leaf_at`), for groups of nearby points (a face's
    luxels; a group may be one point). A group goes down the tree together while a node's
    plane has the group's whole box more than 0.01 on one side (then every point's own test
    goes that way too); at a node whose plane cuts the box, each point's own test (leaf_at's)
    splits the group in two, and each part goes on with its own box."""
    node_plane, node_children, pnormal, pdist, _contents = tree
    nmax = 0
    for j in range(first.shape[0]):
        nmax = max(nmax, count[j])
    idx = np.empty(nmax, np.int64)           # the group's points, each part a run of it
    # parts still to walk: node, run of idx, steps left (leaf_at's bound on a walk); one
    # part more per level at most, so the tree's size bounds the stack
    depth = node_plane.shape[0] + 2
    s_node = np.empty(depth, np.int64)
    s_lo = np.empty(depth, np.int64)
    s_hi = np.empty(depth, np.int64)
    s_steps = np.empty(depth, np.int64)
    for j in range(first.shape[0]):
        if count[j] <= 0:
            continue
        for k in range(count[j]):
            idx[k] = first[j] + k
        s_node[0] = head
        s_lo[0] = 0
        s_hi[0] = count[j]
        s_steps[0] = node_plane.shape[0]
        sp = 1
        while sp > 0:
            sp -= 1
            node = s_node[sp]
            a = s_lo[sp]
            b = s_hi[sp]
            steps = s_steps[sp]
            x0 = x1 = pos[idx[a], 0]
            y0 = y1 = pos[idx[a], 1]
            z0 = z1 = pos[idx[a], 2]
            for q in range(a + 1, b):
                i = idx[q]
                x0 = min(x0, pos[i, 0])
                x1 = max(x1, pos[i, 0])
                y0 = min(y0, pos[i, 1])
                y1 = max(y1, pos[i, 1])
                z0 = min(z0, pos[i, 2])
                z1 = max(z1, pos[i, 2])
            while node >= 0 and steps > 0:
                p = node_plane[node]
                nx = pnormal[p, 0]
                ny = pnormal[p, 1]
                nz = pnormal[p, 2]
                near = (nx * (x0 if nx > 0 else x1) + ny * (y0 if ny > 0 else y1)
                        + nz * (z0 if nz > 0 else z1) - pdist[p])
                far = (nx * (x1 if nx > 0 else x0) + ny * (y1 if ny > 0 else y0)
                       + nz * (z1 if nz > 0 else z0) - pdist[p])
                if near > 0.01:
                    node = node_children[node, 0]
                elif far < -0.01:
                    node = node_children[node, 1]
                else:
                    break
                steps -= 1
            if node < 0 or steps == 0:
                leaf = -(node + 1) if node < 0 else 0
                for q in range(a, b):
                    out_leaf[idx[q]] = leaf
                continue
            # the plane cuts the box: the points on or in front of it first in the run
            p = node_plane[node]
            m = a
            for q in range(a, b):
                i = idx[q]
                d = pnormal[p, 0] * pos[i, 0] + pnormal[p, 1] * pos[i, 1] \
                    + pnormal[p, 2] * pos[i, 2] - pdist[p]
                if d >= 0.0:
                    idx[q] = idx[m]
                    idx[m] = i
                    m += 1
            if m < b:
                s_node[sp] = node_children[node, 1]
                s_lo[sp] = m
                s_hi[sp] = b
                s_steps[sp] = steps - 1
                sp += 1
            if m > a:
                s_node[sp] = node_children[node, 0]
                s_lo[sp] = a
                s_hi[sp] = m
                s_steps[sp] = steps - 1
                sp += 1


ROW_CACHE_BYTES = 1 << 25   # face_visibility keeps each decoded PVS row up to this size


@njit(cache=True, nogil=True)
def face_visibility(first, count, sleaf, vis, visofs, nvis, out_bits, out_all):
    """For each face, the leaves that any of its samples' leaves can see (bit per leaf).

    A face whose samples are in leaves without vis data (or only in solid) sees everything,
    as does one in a leaf whose row does not decode (`bsputil.decode_row`). Each leaf's row
    is decoded once (faces share leaves) into 64-bit words; a face's rows are OR-ed word by
    word, and the union is shifted into place once (row bit b is leaf b + 1).
    """
    rowbytes = (nvis + 7) // 8
    words = (rowbytes + 7) // 8
    cache = (nvis + 1) * words * 8 <= ROW_CACHE_BYTES
    rows = np.empty((nvis + 1 if cache else 1, words), np.uint64)
    state = np.zeros(nvis + 1 if cache else 1, np.uint8)   # 1 decoded, 2 does not decode
    acc = np.zeros(words, np.uint64)
    accb = acc.view(np.uint8)
    seen = np.empty(0, np.int64)
    for j in range(first.shape[0]):
        if seen.shape[0] < count[j]:
            seen = np.empty(count[j], np.int64)
        nseen = 0
        acc[:] = 0
        for k in range(count[j]):
            leaf = sleaf[first[j] + k]
            if leaf == 0:
                continue
            dup = False
            for q in range(nseen):
                if seen[q] == leaf:
                    dup = True
                    break
            if dup:
                continue
            seen[nseen] = leaf
            nseen += 1
            if leaf > nvis:
                out_all[j] = 1
                continue
            at = leaf if cache else 0
            if state[at] == 0:
                rows[at, :] = 0   # (the last word's bytes past the row stay 0)
                ok = decode_row(vis, visofs[leaf], rows[at].view(np.uint8)[:rowbytes]) >= 0
                if cache:
                    state[at] = 1 if ok else 2
                if not ok:
                    out_all[j] = 1
                    continue
            elif state[at] == 2:
                out_all[j] = 1
                continue
            out_bits[j, leaf >> 3] |= np.uint8(1 << (leaf & 7))
            for w in range(words):
                acc[w] |= rows[at, w]
        for m in range(rowbytes):
            v = accb[m]
            if v != 0:
                out_bits[j, m] |= np.uint8((v << 1) & 0xFF)
                if v & 0x80:
                    out_bits[j, m + 1] |= np.uint8(1)
        if nseen == 0:
            out_all[j] = 1


@njit(cache=True, nogil=True, inline='always')
def _sees(bits, allvis, j, leaf, nvis):
    if allvis[j] or leaf <= 0 or leaf > nvis:
        return True
    return (bits[j, leaf >> 3] >> (leaf & 7)) & 1 == 1


@njit(cache=True, nogil=True)
def light_lists(bmin, bmax, normal, fdist, bits, allvis, nvis, L, gorg, csize, dims,
                cell_start, cell_items, rmax, lo, hits, out_count):
    """Which lights may reach faces lo, lo + 1, ...: bit q of hits[j - lo] is set when the
    light cell_items[q] may reach face j, and out_count[j] counts them (`hits_to_lists`
    turns the bits into lists).

    Lights are bucketed in a grid of cubes of side `csize`; a face only looks at the cubes
    within `rmax` (the longest reach of any light) of its samples, then tests each light's
    plane side, range, facing and the PVS.
    """
    for jj in range(hits.shape[0]):
        j = lo + jj
        lo0 = min(max(math.floor((bmin[j, 0] - rmax - gorg[0]) / csize), 0), dims[0] - 1)
        lo1 = min(max(math.floor((bmin[j, 1] - rmax - gorg[1]) / csize), 0), dims[1] - 1)
        lo2 = min(max(math.floor((bmin[j, 2] - rmax - gorg[2]) / csize), 0), dims[2] - 1)
        hi0 = min(max(math.floor((bmax[j, 0] + rmax - gorg[0]) / csize), 0), dims[0] - 1)
        hi1 = min(max(math.floor((bmax[j, 1] + rmax - gorg[1]) / csize), 0), dims[1] - 1)
        hi2 = min(max(math.floor((bmax[j, 2] + rmax - gorg[2]) / csize), 0), dims[2] - 1)
        c = 0
        for c0 in range(lo0, hi0 + 1):
            for c1 in range(lo1, hi1 + 1):
                for c2 in range(lo2, hi2 + 1):
                    cid = (c0 * dims[1] + c1) * dims[2] + c2
                    for q in range(cell_start[cid], cell_start[cid + 1]):
                        if _light_may_reach(bmin, bmax, normal, fdist, bits, allvis, nvis, L,
                                            j, cell_items[q]):
                            hits[jj, q >> 3] |= np.uint8(1 << (q & 7))
                            c += 1
        out_count[j] = c


@njit(cache=True, nogil=True)
def light_lists_pvs(bmin, bmax, normal, fdist, bits, allvis, nvis, L, leaf_start, leaf_items,
                    always, lo, hits, out_count):
    """Like `light_lists`, but a face only looks at the lights in the leaves it can see.

    Lights are bucketed by leaf (`leaf_start`/`leaf_items`); `always` holds lights outside
    the vis leaves, which every face considers. Faces that see everything look at all, and
    their bit q stands for light q; the others' for light q of always, then leaf_items.
    A light in a leaf the face sees needs no PVS test: `_light_may_reach`'s other tests are
    made on a copy of the columns they read, row q for leaf_items[q] (read in that order).
    """
    nl = L.shape[0]
    na = always.shape[0]
    by_leaf = _reach_columns(L, leaf_items)
    every = _reach_columns(L, np.arange(nl))
    # each leaf's lights' box and longest reach: a face beyond it skips the leaf's lights
    nleaf = leaf_start.shape[0] - 1
    reach = np.empty((max(nleaf, 0), 7))
    for leaf in range(nleaf):
        r = reach[leaf]
        r[0] = r[1] = r[2] = 1e300
        r[3] = r[4] = r[5] = -1e300
        r[6] = 0.0
        for q in range(leaf_start[leaf], leaf_start[leaf + 1]):
            for a in range(3):
                r[a] = min(r[a], by_leaf[q, a])
                r[3 + a] = max(r[3 + a], by_leaf[q, a])
            r[6] = max(r[6], L[leaf_items[q], L_FADEDIST])
    for jj in range(hits.shape[0]):
        j = lo + jj
        c = 0
        if allvis[j]:
            # every light, leaf by leaf as below; bit li for light li
            for q in range(na):
                li = always[q]
                if _in_reach(every, li, bmin, bmax, normal, fdist, j):
                    hits[jj, li >> 3] |= np.uint8(1 << (li & 7))
                    c += 1
            for leaf in range(nleaf):
                if leaf_start[leaf + 1] == leaf_start[leaf]:
                    continue
                if _beyond(reach, leaf, bmin, bmax, j):
                    continue
                for q in range(leaf_start[leaf], leaf_start[leaf + 1]):
                    if _in_reach(by_leaf, q, bmin, bmax, normal, fdist, j):
                        li = leaf_items[q]
                        hits[jj, li >> 3] |= np.uint8(1 << (li & 7))
                        c += 1
        else:
            for q in range(na):
                if _light_may_reach(bmin, bmax, normal, fdist, bits, allvis, nvis, L, j,
                                    always[q]):
                    hits[jj, q >> 3] |= np.uint8(1 << (q & 7))
                    c += 1
            for byte in range(bits.shape[1]):
                b = bits[j, byte]
                if b == 0:
                    continue
                for bit in range(8):
                    if not (b >> bit) & 1:
                        continue
                    leaf = byte * 8 + bit
                    if leaf + 1 >= leaf_start.shape[0]:
                        continue
                    if leaf_start[leaf + 1] - leaf_start[leaf] > 1 and \
                            _beyond(reach, leaf, bmin, bmax, j):
                        continue
                    for q in range(leaf_start[leaf], leaf_start[leaf + 1]):
                        if _in_reach(by_leaf, q, bmin, bmax, normal, fdist, j):
                            p = na + q
                            hits[jj, p >> 3] |= np.uint8(1 << (p & 7))
                            c += 1
        out_count[j] = c


@njit(cache=True, nogil=True, inline='always')
def _beyond(reach, leaf, bmin, bmax, j):
    """Whether face j's box is farther from the box of the leaf's lights than the longest
    reach among them (so none of them passes `_in_reach`'s range test)."""
    gx = max(bmin[j, 0] - reach[leaf, 3], 0.0, reach[leaf, 0] - bmax[j, 0])
    gy = max(bmin[j, 1] - reach[leaf, 4], 0.0, reach[leaf, 1] - bmax[j, 1])
    gz = max(bmin[j, 2] - reach[leaf, 5], 0.0, reach[leaf, 2] - bmax[j, 2])
    return gx * gx + gy * gy + gz * gz > reach[leaf, 6] * reach[leaf, 6] * (1.0 + 1e-9)


@njit(cache=True, nogil=True)
def _reach_columns(L, rows):
    """What `_in_reach` reads of the lights `rows`, one compact row each: position, reach
    squared, patch normal, 1 for patches (area and bounce emitters)."""
    out = np.empty((rows.shape[0], 8))
    for q in range(rows.shape[0]):
        li = rows[q]
        out[q, 0] = L[li, L_X]
        out[q, 1] = L[li, L_Y]
        out[q, 2] = L[li, L_Z]
        out[q, 3] = L[li, L_FADEDIST] * L[li, L_FADEDIST]
        out[q, 4] = L[li, L_NX]
        out[q, 5] = L[li, L_NY]
        out[q, 6] = L[li, L_NZ]
        f = L[li, L_FORMULA]
        out[q, 7] = 1.0 if f == F_AREA or f == F_BOUNCE else 0.0
    return out


@njit(cache=True, nogil=True, inline='always')
def _in_reach(cols, q, bmin, bmax, normal, fdist, j):
    """`_light_may_reach` but the PVS test, on `_reach_columns` row q, the range first (it
    turns most lights away)."""
    x = cols[q, 0]
    y = cols[q, 1]
    z = cols[q, 2]
    x0 = bmin[j, 0]
    y0 = bmin[j, 1]
    z0 = bmin[j, 2]
    x1 = bmax[j, 0]
    y1 = bmax[j, 1]
    z1 = bmax[j, 2]
    dx = max(x0 - x, 0.0, x - x1)
    dy = max(y0 - y, 0.0, y - y1)
    dz = max(z0 - z, 0.0, z - z1)
    if dx * dx + dy * dy + dz * dz > cols[q, 3]:
        return False
    if normal[j, 0] * x + normal[j, 1] * y + normal[j, 2] * z - fdist[j] <= 0.0:
        return False
    if cols[q, 7] != 0.0:
        # some corner of the face's box must be in front of the patch
        nx = cols[q, 4]
        ny = cols[q, 5]
        nz = cols[q, 6]
        for k in range(8):
            cx = x1 if k & 4 else x0
            cy = y1 if k & 2 else y0
            cz = z1 if k & 1 else z0
            if nx * (cx - x) + ny * (cy - y) + nz * (cz - z) > 0.0:
                return True
        return False
    return True


@njit(cache=True, nogil=True)
def hits_to_lists(hits, seq, plain, start, out_idx):
    """The lights whose bits are set, in bit order: face j's go to out_idx from start[j];
    bit q stands for light q where plain[j], else for light seq[q]."""
    for j in range(hits.shape[0]):
        c = start[j]
        for byte in range(hits.shape[1]):
            b = hits[j, byte]
            if b == 0:
                continue
            for bit in range(8):
                if (b >> bit) & 1:
                    q = byte * 8 + bit
                    out_idx[c] = q if plain[j] else seq[q]
                    c += 1


@njit(cache=True, nogil=True, inline='always')
def _light_may_reach(bmin, bmax, normal, fdist, bits, allvis, nvis, L, j, li):
    x = L[li, L_X]
    y = L[li, L_Y]
    z = L[li, L_Z]
    # in front of the face's plane (a little slack for samples pushed off the surface)
    if normal[j, 0] * x + normal[j, 1] * y + normal[j, 2] * z - fdist[j] <= 0.0:
        return False
    # within range of the face's samples
    dx = max(bmin[j, 0] - x, 0.0, x - bmax[j, 0])
    dy = max(bmin[j, 1] - y, 0.0, y - bmax[j, 1])
    dz = max(bmin[j, 2] - z, 0.0, z - bmax[j, 2])
    if dx * dx + dy * dy + dz * dz > L[li, L_FADEDIST] * L[li, L_FADEDIST]:
        return False
    if L[li, L_FORMULA] == F_AREA or L[li, L_FORMULA] == F_BOUNCE:
        # some corner of the face's box must be in front of the patch
        front = False
        for cx in (bmin[j, 0], bmax[j, 0]):
            for cy in (bmin[j, 1], bmax[j, 1]):
                for cz in (bmin[j, 2], bmax[j, 2]):
                    if (L[li, L_NX] * (cx - x) + L[li, L_NY] * (cy - y)
                            + L[li, L_NZ] * (cz - z)) > 0.0:
                        front = True
        if not front:
            return False
    return _sees(bits, allvis, j, int(L[li, L_LEAF]), nvis)


@njit(cache=True, nogil=True)
def occluder(tree, head, shadow_heads, self_head, sx, sy, sz, ex, ey, ez, sn, sf):
    """What stops the segment: the world's first solid or sky (as `first_hit`), else SOLID
    when a shadow-casting brush model (or the face's own model, `self_head` >= 0) is in the
    way, else 0; with the fraction and, when the world stops it, the plane it crosses into
    that leaf (else -1)."""
    c, fr, pl = first_hit(tree, head, sx, sy, sz, ex, ey, ez, sn, sf)
    if c != 0 and c != SKY:
        return c, fr, pl
    return models_hit(tree, shadow_heads, self_head, sx, sy, sz, ex, ey, ez, sn, sf, c, fr,
                      pl)


@njit(cache=True, nogil=True)
def models_hit(tree, shadow_heads, self_head, sx, sy, sz, ex, ey, ez, sn, sf, c, fr, pl):
    """`occluder` past the world, which gave (c, fr, pl), open or sky: SOLID where a
    shadow-casting brush model or the face's own model is in the way first."""
    for k in range(shadow_heads.shape[0]):
        c2, f2, _p2 = first_hit(tree, shadow_heads[k], sx, sy, sz, ex, ey, ez, sn, sf)
        if c2 == SOLID and f2 < fr:
            return SOLID, f2, -1
    if self_head >= 0:
        c2, f2, _p2 = first_hit(tree, self_head, sx, sy, sz, ex, ey, ez, sn, sf)
        if c2 == SOLID and f2 < fr:
            return SOLID, f2, -1
    return c, fr, pl


BUNDLE_MIN = 2          # samples that need a ray to one light before a bundle is tried
BUNDLE_SPLIT = 8        # a bundle that neither walk settles is halved down to this many
BUNDLE_MARGIN = 1e-3    # distance to a plane within which a walk takes both of its sides
BUNDLE_DEPTH = 0.5      # how far past a stopped ray's entry plane its bundle is cut
REGION_STACK = 64       # bundles waiting to be tried, per face and light


@njit(cache=True, nogil=True, inline='always')
def bundle_clear(tree, head, shadow_heads, self_head, lx, ly, lz, centre, axes, half,
                 stack, stack_t):
    """Whether `occluder` would find nothing in the way of any segment from the light to a
    point of the oriented box (`raytrace.hull_clear`): the world, the shadow-casting brush
    models and the face's own model all clear."""
    if not hull_clear(tree, head, lx, ly, lz, centre, axes, half, BUNDLE_MARGIN, stack,
                      stack_t):
        return False
    for k in range(shadow_heads.shape[0]):
        if not hull_clear(tree, shadow_heads[k], lx, ly, lz, centre, axes, half,
                          BUNDLE_MARGIN, stack, stack_t):
            return False
    if self_head >= 0:
        if not hull_clear(tree, self_head, lx, ly, lz, centre, axes, half, BUNDLE_MARGIN,
                          stack, stack_t):
            return False
    return True


@njit(cache=True, nogil=True, inline='always')
def _live_models(tree, starts, nlive, px, py, pz, centre, axes, half, out):
    """The models among starts[:nlive] (the nodes their walks start from) that may stop a
    segment from p to the oriented box, each with the node below which those segments part
    (`common_node`): one whose segments all land in one open leaf stops none of them.
    Kept in their order, as `models_hit` tries them; returns their count."""
    contents = tree[4]
    live = 0
    for k in range(nlive):
        s = common_node(tree, starts[k], px, py, pz, centre, axes, half, BUNDLE_MARGIN)
        if s >= 0 or contents[-(s + 1)] == SOLID:
            out[live] = s
            live += 1
    return live


@njit(cache=True, nogil=True, inline='always')
def _live_models_hit(tree, starts, nlive, sx, sy, sz, ex, ey, ez, sn, sf, c, fr, pl):
    """`models_hit` over the models `_live_models` kept (the shadow casters, then the
    face's own), each walked from its start: the same answer, as no other can stop it."""
    for k in range(nlive):
        c2, f2, _p2 = first_hit(tree, starts[k], sx, sy, sz, ex, ey, ez, sn, sf)
        if c2 == SOLID and f2 < fr:
            return SOLID, f2, -1
    return c, fr, pl


@njit(cache=True, nogil=True, inline='always')
def _live_bundle_clear(tree, head, starts, nlive, lx, ly, lz, centre, axes, half, stack,
                       stack_t):
    """`bundle_clear` over the world and the models `_live_models` kept."""
    if not hull_clear(tree, head, lx, ly, lz, centre, axes, half, BUNDLE_MARGIN, stack,
                      stack_t):
        return False
    for k in range(nlive):
        if not hull_clear(tree, starts[k], lx, ly, lz, centre, axes, half, BUNDLE_MARGIN,
                          stack, stack_t):
            return False
    return True


@njit(cache=True, nogil=True, inline='always')
def _past_entry(tree, plane, lx, ly, lz):
    """A stopped ray's entry plane turned to face the light and moved BUNDLE_DEPTH toward
    it, where the dark tests look: its normal, distance, and the light's height above it."""
    pnormal = tree[2]
    pdist = tree[3]
    nx = pnormal[plane, 0]
    ny = pnormal[plane, 1]
    nz = pnormal[plane, 2]
    d = pdist[plane]
    if nx * lx + ny * ly + nz * lz - d < 0.0:
        nx = -nx
        ny = -ny
        nz = -nz
        d = -d
    q = d + BUNDLE_DEPTH
    return nx, ny, nz, q, nx * lx + ny * ly + nz * lz - q


@njit(cache=True, nogil=True, inline='always')
def bundle_dark(tree, head, plane, lx, ly, lz, centre, axes, half, stack, corners, medium):
    """Whether every segment from the light to a point of the oriented box meets solid or
    sky in the world, or passes between media: a ray from the box to the light was stopped
    across `plane`; the section of the hull of the light and the box by that plane moved
    BUNDLE_DEPTH toward the light must lie in blocking leaves only (`raytrace.points_blocked`;
    `medium`: the light's leaf's, 1 sealed liquid, or -1). Each segment passes through that
    section, so `first_hit` on it meets a blocking leaf there at the latest."""
    nx, ny, nz, q, el = _past_entry(tree, plane, lx, ly, lz)
    if el <= BUNDLE_MARGIN:
        return False
    for k in range(8):
        s0 = half[0] if k & 4 else -half[0]
        s1 = half[1] if k & 2 else -half[1]
        s2 = half[2] if k & 1 else -half[2]
        cx = centre[0] + s0 * axes[0, 0] + s1 * axes[1, 0] + s2 * axes[2, 0]
        cy = centre[1] + s0 * axes[0, 1] + s1 * axes[1, 1] + s2 * axes[2, 1]
        cz = centre[2] + s0 * axes[0, 2] + s1 * axes[1, 2] + s2 * axes[2, 2]
        ec = nx * cx + ny * cy + nz * cz - q
        if ec >= -BUNDLE_MARGIN:
            return False
        t = el / (el - ec)
        corners[k, 0] = lx + t * (cx - lx)
        corners[k, 1] = ly + t * (cy - ly)
        corners[k, 2] = lz + t * (cz - lz)
    return points_blocked(tree, head, corners, BUNDLE_MARGIN, stack, medium)


@njit(cache=True, nogil=True, inline='always')
def _ray_dark(tree, head, plane, lx, ly, lz, px, py, pz, point, stack, medium):
    """`bundle_dark` for the one segment from p to the light, across the plane that stopped
    a ray near it: where the segment crosses that plane moved BUNDLE_DEPTH toward the light
    lies in a blocking leaf, so `first_hit` would stop it (`point`: (1, 3) scratch). A
    walk down to one leaf, where `first_hit` walks every leaf before the one it stops in."""
    nx, ny, nz, q, el = _past_entry(tree, plane, lx, ly, lz)
    if el <= BUNDLE_MARGIN:
        return False
    ec = nx * px + ny * py + nz * pz - q
    if ec >= -BUNDLE_MARGIN:
        return False
    t = el / (el - ec)
    point[0, 0] = lx + t * (px - lx)
    point[0, 1] = ly + t * (py - ly)
    point[0, 2] = lz + t * (pz - lz)
    return points_blocked(tree, head, point, BUNDLE_MARGIN, stack, medium)


@njit(cache=True, nogil=True)
def face_axes(nx, ny, nz, axes):
    """Unit axes for the boxes of a face's samples: across the face (level on walls), up
    it, and along the normal (nx, ny, nz), so that a flat face's box is flat."""
    ln = math.sqrt(nx * nx + ny * ny + nz * nz)
    if ln < 1e-9:
        nx, ny, nz, ln = 0.0, 0.0, 1.0, 1.0
    nx /= ln
    ny /= ln
    nz /= ln
    ux = ny
    uy = -nx
    uz = 0.0
    ul = math.sqrt(ux * ux + uy * uy)
    if ul < 0.1:
        ux, uy, uz = 0.0, -nz, ny
        ul = math.sqrt(uz * uz + uy * uy)
    ux /= ul
    uy /= ul
    uz /= ul
    axes[0, 0] = ux
    axes[0, 1] = uy
    axes[0, 2] = uz
    axes[1, 0] = ny * uz - nz * uy
    axes[1, 1] = nz * ux - nx * uz
    axes[1, 2] = nx * uy - ny * ux
    axes[2, 0] = nx
    axes[2, 1] = ny
    axes[2, 2] = nz


@njit(cache=True, nogil=True, inline='always')
def projected_box(proj, idx, g0, a, b, axes, lo, hi, centre, half):
    """The box about samples idx[a:b] along `axes`, from their projections on the axes
    (proj[i - g0] sample i's, worked out once per face): its extent lo..hi on each axis,
    its centre and half sizes."""
    for e in range(3):
        lo[e] = 1e300
        hi[e] = -1e300
    for k in range(a, b):
        kk = idx[k] - g0
        for e in range(3):
            v = proj[kk, e]
            lo[e] = min(lo[e], v)
            hi[e] = max(hi[e], v)
    box_from_extent(lo, hi, axes, centre, half)


@njit(cache=True, nogil=True, inline='always')
def box_from_extent(lo, hi, axes, centre, half):
    """The centre and half sizes of the box whose extent on `axes` is lo..hi, a hair larger,
    so that rounding leaves no sample outside."""
    for e in range(3):
        half[e] = 0.5 * (hi[e] - lo[e]) + 1e-7 * (1.0 + abs(lo[e]) + abs(hi[e]))
    m0 = 0.5 * (lo[0] + hi[0])
    m1 = 0.5 * (lo[1] + hi[1])
    m2 = 0.5 * (lo[2] + hi[2])
    for e in range(3):
        centre[e] = m0 * axes[0, e] + m1 * axes[1, e] + m2 * axes[2, e]


@njit(cache=True, nogil=True, inline='always')
def bundle_box(rknown, rbox, sp, proj, idx, g0, a, b, axes, lo, hi, centre, half):
    """The box of the bundle on the stack at sp, samples idx[a:b]: from the extent its
    halving recorded (rbox[sp] when rknown[sp]), else from the samples' projections."""
    if rknown[sp]:
        for e in range(3):
            lo[e] = rbox[sp, e]
            hi[e] = rbox[sp, 3 + e]
        box_from_extent(lo, hi, axes, centre, half)
    else:
        projected_box(proj, idx, g0, a, b, axes, lo, hi, centre, half)


# Gathering light -------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def dirt_factor(occlusion, scale, gain):
    """How much light ambient occlusion leaves: 1 in the open, less in corners."""
    if occlusion <= 0.0:
        return 1.0
    d = min(occlusion ** gain, 1.0) * scale
    return 1.0 - min(d, 1.0)


@njit(cache=True, nogil=True)
def light_value(formula, value, dist):
    """The Quake light formulas: `dist` is already scaled by `wait` and `_dist`."""
    if formula == F_INFINITE or formula == F_LOCALMIN:
        return value
    if formula == F_LINEAR:
        if value > 0:
            return value - dist if value - dist > 0 else 0.0
        return value + dist if value + dist < 0 else 0.0
    d = max(dist, 1e-3)
    if formula == F_INVERSE:
        return value * LF_SCALE / d
    if formula == F_INVERSE2A:
        d += LF_SCALE
    return value * (LF_SCALE * LF_SCALE) / (d * d)


@njit(cache=True, nogil=True, inline='always')
def _leaf_sees(pvs, a, b):
    """Whether leaf a's PVS row (row a of `pvs`, bit k for leaf k + 1) holds leaf b; a leaf
    outside the rows (solid, or past the vis leaves) sees and is seen by all."""
    if a <= 0 or b <= 0 or a >= pvs.shape[0] or b >= pvs.shape[0] or a == b:
        return True
    return (pvs[a, (b - 1) >> 3] >> ((b - 1) & 7)) & 1 == 1


@njit(cache=True, nogil=True)
def _medium(c):
    """A leaf's medium for `first_hit`: -1 blocking (solid, sky), 1 sealed liquid, else 0."""
    if c == SOLID or c == SKY:
        return -1
    return 1 if c == SEALED_LIQUID else 0


@njit(cache=True, nogil=True, inline='always')
def _too_faint(formula, value, atten, area, cmax, gate, lx, ly, lz, enx, eny, enz, flo, fhi,
               flat, nx, ny, nz):
    """Whether a patch light (F_BOUNCE, F_AREA) gives every sample in the box flo..fhi less
    than `gate`: its distance is at least the box's, its cosine at the patch at most the
    box's greatest height over the patch's plane over that distance, and the one at the
    samples likewise when they share one normal (n, `flat`), else at most 1. The bound is
    taken a little high (for rounding), so a sample that the exact test would keep is never
    passed over."""
    gx = max(flo[0] - lx, 0.0, lx - fhi[0])
    gy = max(flo[1] - ly, 0.0, ly - fhi[1])
    gz = max(flo[2] - lz, 0.0, lz - fhi[2])
    dmin = math.sqrt(gx * gx + gy * gy + gz * gz)
    if dmin < 1.0 or not atten > 0.0:
        return False
    h = (max((flo[0] - lx) * enx, (fhi[0] - lx) * enx)
         + max((flo[1] - ly) * eny, (fhi[1] - ly) * eny)
         + max((flo[2] - lz) * enz, (fhi[2] - lz) * enz))
    ce = min(1.0, (max(h, 0.0) + 1e-4) / dmin)
    cr = 1.0
    if flat:
        hr = (max((lx - flo[0]) * nx, (lx - fhi[0]) * nx)
              + max((ly - flo[1]) * ny, (ly - fhi[1]) * ny)
              + max((lz - flo[2]) * nz, (lz - fhi[2]) * nz))
        cr = min(1.0, (max(hr, 0.0) + 1e-4) / dmin)
    if formula == F_BOUNCE:
        dd = max(dmin * atten, LF_SCALE)
        bound = value * ce * cr / (dd * dd)
    else:
        bound = value * area * ce * cr / (math.pi * dmin * dmin + area)
    return bound * cmax * (1.0 + 1e-6) < gate


@njit(cache=True, nogil=True)
def gather(order, g_first, g_count, normal, pos, l_start, l_count, l_idx, L,
           tree, head, shadow_heads, self_head, twosided, mode, gate, occlusion, s_leaf,
           pvs, out, out_rays):
    """Add (or, in MODE_MAX, raise to) every light's contribution at every sample.

    `order` lists the groups (faces) to do; group j's samples are pos[g_first[j]:+g_count[j]]
    and normal[i] is sample i's normal: its face's, or the smoothed one of a `_phong` face
    (light.phong). out has shape (slots, samples, 3). `occlusion`
    (one per sample, or empty) is the ambient occlusion that lights with L_DIRT obey.
    A light behind a sample's face adds nothing, whatever its anglescale, except on faces
    with `twosided[j]` (liquid surfaces), lit from either side. With `s_leaf` (each
    sample's leaf) and `pvs` (rows of `leaf_pvs`; both may be empty) no ray is traced
    to a light in a leaf the sample's own leaf cannot see: a wall is in the way; nor to a
    light whose leaf is of another medium than the sample's (sealed liquid and not), or
    when either leaf is solid: `first_hit` walks from the sample's leaf (the one
    `leaf_at` gives) to the light's, so it would stop.

    The samples that need a ray to one light are settled in bundles: one ray from the
    bundle (its probe), then one walk over the hull of the light and the bundle's box;
    when the probe is clear and the walk finds nothing in the way (`bundle_clear`), or
    it is stopped and the walk past its entry plane finds the light's cone all blocked
    (`bundle_dark`), every ray of the bundle has the probe's answer, as it would have
    one by one. Else the bundle is halved across its box's longest side, and one of fewer
    than BUNDLE_SPLIT samples is traced ray by ray.
    """
    use_dirt = occlusion.shape[0] > 0
    use_pvs = pvs.shape[0] > 0
    contents = tree[4]
    most = 0
    for oi in range(order.shape[0]):
        most = max(most, g_count[order[oi]])
    adds = np.empty(most)
    idx = np.empty(most, np.int64)      # the samples that need a ray, then their answers:
    state = np.empty(most, np.int8)     # 0 not yet known, 1 lit, 2 stopped
    dfac = np.empty(most)               # each sample's dirt factor, once worked out
    wpl = np.empty(most, np.int64)      # a probe's entry plane in the world's walk
    dok = np.zeros(most, np.bool_)
    fleaves = np.empty(32, np.int64)
    flo = np.empty(3)
    fhi = np.empty(3)
    regs = np.empty(3 * REGION_STACK, np.int64)
    corners = np.empty((8, 3))
    axes = np.empty((3, 3))
    proj = np.empty((most, 3))                 # a face's samples along `axes`
    rbox = np.empty((REGION_STACK, 6))         # a waiting bundle's extent (lo, hi) on them,
    rknown = np.zeros(REGION_STACK, np.bool_)  # when its halving worked it out
    centre = np.empty(3)
    half = np.empty(3)
    lo3 = np.empty(3)
    hi3 = np.empty(3)
    sn = np.empty(2 * STACK_DEPTH, np.int32)
    sf = np.empty(2 * STACK_DEPTH, np.float64)
    nm = shadow_heads.shape[0]
    mreg = np.empty((REGION_STACK, nm + 1), np.int64)  # a waiting bundle's live models
    mlive = np.empty(REGION_STACK, np.int64)           # (their starts) and their count
    mcur = np.empty(nm + 1, np.int64)
    point = np.empty((1, 3))
    for oi in range(order.shape[0]):
        j = order[oi]
        rays = 0
        two = twosided[j] != 0
        own = self_head[j]
        g0 = g_first[j]
        gn = g_count[j]
        if gn == 0:
            continue
        face_axes(normal[g0, 0], normal[g0, 1], normal[g0, 2], axes)
        # each sample along the boxes' axes, once for all the lights' bundles
        for k in range(gn):
            i = g0 + k
            for e in range(3):
                proj[k, e] = axes[e, 0] * pos[i, 0] + axes[e, 1] * pos[i, 1] \
                    + axes[e, 2] * pos[i, 2]
        for k in range(gn):
            dok[k] = False
        # the samples' box, and whether they share one normal (a patch light's bound)
        flat = not two
        for e in range(3):
            flo[e] = pos[g0, e]
            fhi[e] = pos[g0, e]
        for i in range(g0 + 1, g0 + gn):
            for e in range(3):
                flo[e] = min(flo[e], pos[i, e])
                fhi[e] = max(fhi[e], pos[i, e])
                if normal[i, e] != normal[g0, e]:
                    flat = False
        dscale0 = np.nan
        dgain0 = np.nan
        # the samples' distinct leaves: a light that none of them may be lit by is passed
        nfl = 0
        if use_pvs:
            for i in range(g0, g0 + gn):
                lf = s_leaf[i]
                seen = False
                for e in range(nfl):
                    if fleaves[e] == lf:
                        seen = True
                        break
                if not seen:
                    if nfl == fleaves.shape[0]:
                        nfl = -1
                        break
                    fleaves[nfl] = lf
                    nfl += 1
        for q in range(l_start[j], l_start[j] + l_count[j]):
            li = l_idx[q]
            lx = L[li, L_X]
            ly = L[li, L_Y]
            lz = L[li, L_Z]
            formula = int(L[li, L_FORMULA])
            slot = int(L[li, L_SLOT])
            fade = L[li, L_FADEDIST]
            cr = L[li, L_R]
            cg = L[li, L_G]
            cb = L[li, L_B]
            cmax = max(abs(cr), abs(cg), abs(cb))
            lleaf = int(L[li, L_LEAF])
            lmed = _medium(contents[lleaf]) if lleaf >= 0 else -1
            if nfl > 0:
                reach = False
                if lmed >= 0:
                    for e in range(nfl):
                        if _medium(contents[fleaves[e]]) == lmed and \
                                _leaf_sees(pvs, fleaves[e], lleaf):
                            reach = True
                            break
                if not reach:
                    continue
            # the light's columns as locals: read once, not again after each store to out
            value = L[li, L_VALUE]
            atten = L[li, L_ATTEN]
            enx = L[li, L_NX]
            eny = L[li, L_NY]
            enz = L[li, L_NZ]
            area = L[li, L_AREA]
            spot = L[li, L_SPOT] != 0.0
            spx = L[li, L_SPOTX]
            spy = L[li, L_SPOTY]
            spz = L[li, L_SPOTZ]
            spf = L[li, L_SPOTFALLOFF]
            spf2 = L[li, L_SPOTFALLOFF2]
            a_s = L[li, L_ANGLESCALE]
            falloff = L[li, L_FALLOFF]
            dirt = use_dirt and L[li, L_DIRT] != 0.0
            dscale = L[li, L_DIRTSCALE]
            dgain = L[li, L_DIRTGAIN]
            if (formula == F_BOUNCE or formula == F_AREA) and value > 0.0 and gate > 0.0 and \
                    _too_faint(formula, value, atten, area, cmax, gate, lx, ly, lz, enx, eny,
                               enz, flo, fhi, flat, normal[g0, 0], normal[g0, 1],
                               normal[g0, 2]):
                continue
            if dirt and (dscale != dscale0 or dgain != dgain0):
                # another scale or gain than the factors worked out so far were for
                for k in range(gn):
                    dok[k] = False
                dscale0 = dscale
                dgain0 = dgain
            # first what each sample would get, and which need a ray
            need = 0
            for i in range(g0, g0 + gn):
                px = pos[i, 0]
                py = pos[i, 1]
                pz = pos[i, 2]
                dx = lx - px
                dy = ly - py
                dz = lz - pz
                dist = math.sqrt(dx * dx + dy * dy + dz * dz)
                if dist > fade or dist < 1e-6:
                    continue
                rx = dx / dist
                ry = dy / dist
                rz = dz / dist
                cos_r = rx * normal[i, 0] + ry * normal[i, 1] + rz * normal[i, 2]
                if two:
                    cos_r = abs(cos_r)
                if formula == F_AREA or formula == F_BOUNCE:
                    if cos_r <= 0.0:
                        continue
                    cos_e = -(rx * enx + ry * eny + rz * enz)
                    if cos_e <= 0.0:
                        continue
                    if formula == F_AREA:
                        add = value * area * cos_e * cos_r / (math.pi * dist * dist + area)
                    else:
                        dd = max(dist * atten, LF_SCALE)
                        add = value * cos_e * cos_r / (dd * dd)
                else:
                    if cos_r < 0.0:
                        continue
                    spotscale = 1.0
                    if spot:
                        fall = spx * rx + spy * ry + spz * rz
                        if fall > spf:
                            continue
                        if fall > spf2:
                            spotscale = 1.0 - (fall - spf2) / (spf - spf2)
                    angle = (1.0 - a_s) + a_s * cos_r
                    if falloff > 0.0:
                        base = value * (1.0 - dist / falloff) if dist < falloff else 0.0
                    else:
                        base = light_value(formula, value, dist * atten)
                    add = base * angle * spotscale
                if dirt:
                    if not dok[i - g0]:
                        dfac[i - g0] = dirt_factor(occlusion[i], dscale, dgain)
                        dok[i - g0] = True
                    add *= dfac[i - g0]
                if abs(add) * cmax < gate:
                    continue
                if mode == MODE_MAX and (out[slot, i, 0] >= add * cr
                                         and out[slot, i, 1] >= add * cg
                                         and out[slot, i, 2] >= add * cb):
                    continue
                if use_pvs:
                    if not _leaf_sees(pvs, s_leaf[i], lleaf):
                        continue
                    sm = _medium(contents[s_leaf[i]])
                    if sm < 0 or sm != lmed:
                        continue
                adds[need] = add
                idx[need] = i
                state[need] = 0
                need += 1
            if need == 0:
                continue
            rays += need
            # bundles: ranges of idx, each with the node its walks start from
            regs[0] = 0
            regs[1] = need
            regs[2] = head
            rknown[0] = False
            for k in range(nm):
                mreg[0, k] = shadow_heads[k]
            mlive[0] = nm
            if own >= 0:
                mreg[0, nm] = own
                mlive[0] = nm + 1
            last = -1       # the plane that stopped the last ray traced, while they stop
            sp = 1
            while sp > 0:
                sp -= 1
                a = regs[3 * sp]
                b = regs[3 * sp + 1]
                top = regs[3 * sp + 2]
                ml = mlive[sp]
                n = b - a
                if n < BUNDLE_MIN or (n < BUNDLE_SPLIT and n < need) or \
                        sp + 2 > REGION_STACK:
                    for k in range(a, b):
                        if state[k] != 0:
                            continue
                        i = idx[k]
                        px = pos[i, 0]
                        py = pos[i, 1]
                        pz = pos[i, 2]
                        # a ray next to one stopped is likely stopped across the same plane
                        if last >= 0 and _ray_dark(tree, top, last, lx, ly, lz, px, py, pz,
                                                   point, sn, lmed):
                            state[k] = 2
                            continue
                        # the world's walk inline (`occluder` called here costs a third more)
                        c, fr, pl = first_hit(tree, top, px, py, pz, lx, ly, lz, sn, sf)
                        if c != 0:
                            last = pl
                        if ml > 0 and (c == 0 or c == SKY):
                            c, fr, pl = _live_models_hit(tree, mreg[sp], ml, px, py, pz, lx,
                                                         ly, lz, sn, sf, c, fr, pl)
                        state[k] = 1 if c == 0 else 2
                        if c == 0:
                            last = -1
                    continue
                bundle_box(rknown, rbox, sp, proj, idx, g0, a, b, axes, lo3, hi3, centre, half)
                # the walks start below the nodes that all these segments pass on one side of
                start = common_node(tree, top, lx, ly, lz, centre, axes, half, BUNDLE_MARGIN)
                # and the models that may stop one of them, each below the like node
                ml = _live_models(tree, mreg[sp], ml, lx, ly, lz, centre, axes, half, mcur)
                # the probe: a sample already answered (a bundle's halves share its probe),
                # else the middle one
                probe = -1
                for k in range(a, b):
                    if state[k] != 0:
                        probe = k
                        break
                pl = -1
                i = idx[a + n // 2] if probe < 0 else idx[probe]
                px = pos[i, 0]
                py = pos[i, 1]
                pz = pos[i, 2]
                if probe < 0:
                    probe = a + n // 2
                    c, fr, pl = first_hit(tree, start, px, py, pz, lx, ly, lz, sn, sf)
                    wpl[probe] = pl     # (the same from any node the halves start from)
                    if ml > 0 and (c == 0 or c == SKY):
                        c, fr, pl = _live_models_hit(tree, mcur, ml, px, py, pz, lx, ly, lz,
                                                     sn, sf, c, fr, pl)
                    state[probe] = 1 if c == 0 else 2
                elif state[probe] == 2:
                    # its entry plane in the world's walk, which the dark test goes on from
                    pl = wpl[probe]
                if state[probe] == 1:
                    if _live_bundle_clear(tree, start, mcur, ml, lx, ly, lz, centre, axes,
                                          half, sn, sf):
                        for k in range(a, b):
                            state[k] = 1
                        continue
                elif pl >= 0:
                    if bundle_dark(tree, start, pl, lx, ly, lz, centre, axes, half, sn,
                                   corners, lmed):
                        for k in range(a, b):
                            state[k] = 2
                        continue
                # halve across the box's longest side (by count if all sit at one place)
                ax = 0 if half[0] >= half[1] and half[0] >= half[2] else \
                    (1 if half[1] >= half[2] else 2)
                mid = 0.5 * (lo3[ax] + hi3[ax])
                lo = a
                hi = b - 1
                for e in range(3):
                    rbox[sp, e] = 1e300
                    rbox[sp, 3 + e] = -1e300
                    rbox[sp + 1, e] = 1e300
                    rbox[sp + 1, 3 + e] = -1e300
                while lo <= hi:
                    ii = idx[lo]
                    if proj[ii - g0, ax] < mid:
                        for e in range(3):
                            v = proj[ii - g0, e]
                            rbox[sp, e] = min(rbox[sp, e], v)
                            rbox[sp, 3 + e] = max(rbox[sp, 3 + e], v)
                        lo += 1
                    else:
                        for e in range(3):
                            v = proj[ii - g0, e]
                            rbox[sp + 1, e] = min(rbox[sp + 1, e], v)
                            rbox[sp + 1, 3 + e] = max(rbox[sp + 1, 3 + e], v)
                        idx[lo], idx[hi] = idx[hi], idx[lo]
                        adds[lo], adds[hi] = adds[hi], adds[lo]
                        state[lo], state[hi] = state[hi], state[lo]
                        wpl[lo], wpl[hi] = wpl[hi], wpl[lo]
                        hi -= 1
                m = lo
                split = not (m == a or m == b)
                if not split:
                    m = a + n // 2
                rknown[sp] = split
                rknown[sp + 1] = split
                regs[3 * sp] = a
                regs[3 * sp + 1] = m
                regs[3 * sp + 2] = start
                regs[3 * sp + 3] = m
                regs[3 * sp + 4] = b
                regs[3 * sp + 5] = start
                for k in range(ml):
                    mreg[sp, k] = mcur[k]
                    mreg[sp + 1, k] = mcur[k]
                mlive[sp] = ml
                mlive[sp + 1] = ml
                sp += 2
            for k in range(need):
                if state[k] != 1:
                    continue
                i = idx[k]
                add = adds[k]
                if mode == MODE_ADD:
                    out[slot, i, 0] += add * cr
                    out[slot, i, 1] += add * cg
                    out[slot, i, 2] += add * cb
                else:
                    out[slot, i, 0] = max(out[slot, i, 0], add * cr)
                    out[slot, i, 1] = max(out[slot, i, 1], add * cg)
                    out[slot, i, 2] = max(out[slot, i, 2], add * cb)
        out_rays[j] += rays


SUN_SPLIT = 16          # gather_sun's BUNDLE_SPLIT: its rays are long, so walks pay sooner


@njit(cache=True, nogil=True, inline='always')
def _sun_section(pnormal, pdist, plane, vx, vy, vz, centre, axes, half, corners):
    """Where the oriented box swept along v crosses `plane` moved BUNDLE_DEPTH past it (the
    way v goes): its 8 corners' crossings go to `corners`; returns how far along v the
    farthest is (0..1, a hair more), or -1 when some corner is not short of that plane or
    would cross it past v's end."""
    nx = pnormal[plane, 0]
    ny = pnormal[plane, 1]
    nz = pnormal[plane, 2]
    d = pdist[plane]
    nv = nx * vx + ny * vy + nz * vz
    if nv < 0.0:
        nx = -nx
        ny = -ny
        nz = -nz
        d = -d
        nv = -nv
    if nv <= 1e-9:
        return -1.0
    q = d + BUNDLE_DEPTH
    far = 0.0
    for k in range(8):
        s0 = half[0] if k & 4 else -half[0]
        s1 = half[1] if k & 2 else -half[1]
        s2 = half[2] if k & 1 else -half[2]
        cx = centre[0] + s0 * axes[0, 0] + s1 * axes[1, 0] + s2 * axes[2, 0]
        cy = centre[1] + s0 * axes[0, 1] + s1 * axes[1, 1] + s2 * axes[2, 1]
        cz = centre[2] + s0 * axes[0, 2] + s1 * axes[1, 2] + s2 * axes[2, 2]
        ec = nx * cx + ny * cy + nz * cz - q
        if ec >= -BUNDLE_MARGIN:
            return -1.0
        t = -ec / nv
        if t > 1.0:
            return -1.0
        far = max(far, t)
        corners[k, 0] = cx + t * vx
        corners[k, 1] = cy + t * vy
        corners[k, 2] = cz + t * vz
    return min(far * (1.0 + 1e-9) + 1e-9, 1.0)


@njit(cache=True, nogil=True)
def sun_dark(tree, head, plane, vx, vy, vz, centre, axes, half, stack, stack_t, corners):
    """Whether every ray from a point of the oriented box along v (to the sky's distance)
    meets solid before sky: a ray from the box entered solid across `plane`; the section
    of the box swept along v by that plane moved BUNDLE_DEPTH into the solid
    (`_sun_section`) must lie in solid leaves only (`raytrace.points_blocked`), and the box
    swept as far as that section must reach no sky leaf (`raytrace.prism_clear`). Each ray
    passes through the section, meeting no sky before it, so `first_hit` on it stops at
    solid there at the latest."""
    far = _sun_section(tree[2], tree[3], plane, vx, vy, vz, centre, axes, half, corners)
    if far < 0.0 or not points_blocked(tree, head, corners, BUNDLE_MARGIN, stack, -2):
        return False
    return prism_clear(tree, head, centre, axes, half, vx * far, vy * far, vz * far,
                       BUNDLE_MARGIN, stack, stack_t, False)


@njit(cache=True, nogil=True)
def sun_lit(tree, head, plane, vx, vy, vz, centre, axes, half, stack, stack_t, corners,
            heads, own):
    """Whether every ray from a point of the oriented box along v meets sky first, with no
    model in the way: `sun_dark` the other way round. A ray from the box entered sky across
    `plane`; the section moved BUNDLE_DEPTH into the sky must lie in sky leaves only, and
    the box swept as far as it must reach no solid leaf, nor leaves of two media, in the
    world (from `head`), nor in the models of `heads` and `own` (`models_hit`: a model
    stops a ray only where it meets solid before the world's sky)."""
    far = _sun_section(tree[2], tree[3], plane, vx, vy, vz, centre, axes, half, corners)
    if far < 0.0 or not points_blocked(tree, head, corners, BUNDLE_MARGIN, stack, -3):
        return False
    wx = vx * far
    wy = vy * far
    wz = vz * far
    if not prism_clear(tree, head, centre, axes, half, wx, wy, wz, BUNDLE_MARGIN, stack,
                       stack_t, True):
        return False
    for k in range(heads.shape[0]):
        if not prism_clear(tree, heads[k], centre, axes, half, wx, wy, wz, BUNDLE_MARGIN,
                           stack, stack_t, True):
            return False
    return own < 0 or prism_clear(tree, own, centre, axes, half, wx, wy, wz, BUNDLE_MARGIN,
                                  stack, stack_t, True)


@njit(cache=True, nogil=True)
def gather_sun(order, g_first, g_count, normal, pos, suns, skydist, tree, head,
               shadow_heads, self_head, twosided, curved, occlusion, dirt_scale, dirt_gain,
               s_leaf, reach, out, out_rays):
    """Sunlight: a sample is lit when the ray from it toward the sun first meets sky.

    suns rows are S_* columns; suns with S_DIRT are darkened by `occlusion` (per sample, or
    empty) with worldspawn's dirt scale and gain. normal[i] is sample i's normal (as in
    `gather`); a sun more than a hair behind it gives nothing there, except on a smoothed
    face (`curved[j]`), where it gives what the anglescale leaves at a right angle, as the
    reference does: bent normals must not put out the sun on a face it reaches.

    A face's rays to one sun are parallel: when one of a bundle of them (its probe) meets
    solid and `sun_dark` finds the bundle's way to the sky cut off there, all of its rays
    are dark, as they would be one by one; when it meets sky and `sun_lit` finds the way
    there open for all, all are lit; else the bundle is halved, and one of fewer than
    SUN_SPLIT samples is traced ray by ray.

    Before any ray, the box of a face's samples swept toward the sun is tested against
    `reach` (`lights.sun_reach`, with s_leaf each sample's leaf): where it meets no box
    where the rays from its known leaves may leave empty space, those are all dark (the
    samples in other leaves are traced); and a shadow-casting model whose box it misses
    stops none of them. Of a face's boxes (thousands, on an open level) only those whose
    shadow across the sun's direction meets the face's are tried (`lights.sun_grid`). A
    sample in a solid leaf is dark for every sun: `first_hit` would stop where it starts.
    """
    known, e_leaf, t_box, m_box, pvs, g_axes, g_lo, g_inv, g_start, g_items = reach
    gdim = int(math.sqrt(g_start.shape[1] - 1) + 0.5)
    seen = np.full(t_box.shape[0], -1, np.int64)
    near_d = np.empty((6, t_box.shape[0]))     # the face's boxes under its shadow, less it
    asked = 0
    nleaf = known.shape[0]
    contents = tree[4]
    buried = np.zeros(pos.shape[0], np.bool_)
    for i in range(s_leaf.shape[0]):
        lf = s_leaf[i]
        buried[i] = 0 <= lf < contents.shape[0] and contents[lf] == SOLID
    leaf_mark = np.full(max(nleaf, 0), -1, np.int64)
    fleaves = np.empty(max(nleaf, 1), np.int64)  # a face's known leaves
    heads = np.empty(shadow_heads.shape[0], np.int64)
    alo = np.empty(3)
    ahi = np.empty(3)
    use_dirt = occlusion.shape[0] > 0
    most = 0
    for oi in range(order.shape[0]):
        most = max(most, g_count[order[oi]])
    idx = np.empty(most, np.int64)
    adds = np.empty(most)
    state = np.empty(most, np.int8)     # 0 not yet known, 1 lit, 2 dark
    wc = np.empty(most, np.int32)       # a probe's first_hit in the world: contents, plane
    wpl = np.empty(most, np.int64)
    regs = np.empty(3 * REGION_STACK, np.int64)
    corners = np.empty((8, 3))
    axes = np.empty((3, 3))
    proj = np.empty((most, 3))                 # as in `gather`
    rbox = np.empty((REGION_STACK, 6))
    rknown = np.zeros(REGION_STACK, np.bool_)
    centre = np.empty(3)
    half = np.empty(3)
    lo3 = np.empty(3)
    hi3 = np.empty(3)
    sn = np.empty(2 * STACK_DEPTH, np.int32)
    sf = np.empty(2 * STACK_DEPTH, np.float64)
    for oi in range(order.shape[0]):
        j = order[oi]
        rays = 0
        own = self_head[j]
        g0 = g_first[j]
        gn = g_count[j]
        if gn == 0:
            continue
        face_axes(normal[g0, 0], normal[g0, 1], normal[g0, 2], axes)
        for e in range(3):
            alo[e] = 1e300
            ahi[e] = -1e300
        for k in range(gn):
            i = g0 + k
            for e in range(3):
                proj[k, e] = axes[e, 0] * pos[i, 0] + axes[e, 1] * pos[i, 1] \
                    + axes[e, 2] * pos[i, 2]
                alo[e] = min(alo[e], pos[i, e])
                ahi[e] = max(ahi[e], pos[i, e])
        # the known leaves of this face's samples, whose rays leave empty space only in
        # the boxes of the edges their PVS holds
        nfl = -1
        unknown = 0
        if s_leaf.shape[0] > 0:
            nfl = 0
            for i in range(g0, g0 + gn):
                lf = s_leaf[i]
                if buried[i]:
                    continue
                if lf < 0 or lf >= nleaf or known[lf] == 0:
                    unknown += 1
                    continue
                if leaf_mark[lf] != oi:
                    leaf_mark[lf] = oi
                    fleaves[nfl] = lf
                    nfl += 1
        for si in range(suns.shape[0]):
            vx = suns[si, S_X]
            vy = suns[si, S_Y]
            vz = suns[si, S_Z]
            a_s = suns[si, S_ANGLESCALE]
            slot = int(suns[si, S_SLOT])
            sdirt = use_dirt and suns[si, S_DIRT] != 0.0
            need = 0
            for i in range(g0, g0 + gn):
                if buried[i]:
                    continue
                cosv = vx * normal[i, 0] + vy * normal[i, 1] + vz * normal[i, 2]
                if twosided[j]:
                    cosv = abs(cosv)
                if cosv < -0.001 and not curved[j]:
                    continue
                adds[need] = suns[si, S_VALUE] * ((1.0 - a_s) + a_s * max(cosv, 0.0))
                idx[need] = i
                state[need] = 0
                need += 1
            if need == 0:
                continue
            rays += need
            wx = vx * skydist
            wy = vy * skydist
            wz = vz * skydist
            meets = True
            if nfl >= 0:
                nc = _grid_boxes(g_axes, g_lo, g_inv, g_start, g_items, gdim, si, alo, ahi,
                                 fleaves, nfl, e_leaf, pvs, seen, asked, t_box, near_d)
                asked += 1
                meets = _sweeps_meet(near_d, nc, wx, wy, wz)
            if not meets:
                # dark from every known leaf: only the other samples' rays are traced
                if unknown == 0:
                    continue
                kept = 0
                for k in range(need):
                    lf = s_leaf[idx[k]]
                    if lf < 0 or lf >= nleaf or known[lf] == 0:
                        idx[kept] = idx[k]
                        adds[kept] = adds[k]
                        kept += 1
                need = kept
                if need == 0:
                    continue
            nm = 0
            for k in range(shadow_heads.shape[0]):
                if _sweep_meets(alo, ahi, wx, wy, wz, m_box, k):
                    heads[nm] = shadow_heads[k]
                    nm += 1
            hs = heads[:nm]
            models = own >= 0 or nm > 0
            regs[0] = 0
            regs[1] = need
            regs[2] = head
            rknown[0] = False
            sp = 1
            while sp > 0:
                sp -= 1
                a = regs[3 * sp]
                b = regs[3 * sp + 1]
                top = regs[3 * sp + 2]
                n = b - a
                if n < BUNDLE_MIN or (n < SUN_SPLIT and n < need) or \
                        sp + 2 > REGION_STACK:
                    for k in range(a, b):
                        if state[k] != 0:
                            continue
                        i = idx[k]
                        px = pos[i, 0]
                        py = pos[i, 1]
                        pz = pos[i, 2]
                        # the world's walk inline, as in `gather`
                        ex = px + wx
                        ey = py + wy
                        ez = pz + wz
                        c, fr, pl = first_hit(tree, top, px, py, pz, ex, ey, ez, sn, sf)
                        if models and (c == 0 or c == SKY):
                            c, fr, pl = models_hit(tree, hs, own, px, py, pz, ex, ey, ez, sn,
                                                   sf, c, fr, pl)
                        state[k] = 1 if c == SKY else 2
                    continue
                bundle_box(rknown, rbox, sp, proj, idx, g0, a, b, axes, lo3, hi3, centre, half)
                # the walks start below the nodes that all these rays pass on one side of
                top = prism_node(tree, top, centre, axes, half, wx, wy, wz, BUNDLE_MARGIN)
                # the probe: a sample already answered (the halves share it), else the middle
                probe = -1
                for k in range(a, b):
                    if state[k] != 0:
                        probe = k
                        break
                if probe < 0:
                    probe = a + n // 2
                    i = idx[probe]
                    px = pos[i, 0]
                    py = pos[i, 1]
                    pz = pos[i, 2]
                    c, fr, pl = first_hit(tree, top, px, py, pz, px + wx, py + wy, pz + wz, sn,
                                          sf)
                    # the world's answer, which the walks go on from (the same from any
                    # node above the one the bundle's rays part at)
                    wc[probe] = c
                    wpl[probe] = pl
                    if models and (c == 0 or c == SKY):
                        c, fr, pl = models_hit(tree, hs, own, px, py, pz, px + wx, py + wy,
                                               pz + wz, sn, sf, c, fr, pl)
                    state[probe] = 1 if c == SKY else 2
                pl = wpl[probe]
                if wc[probe] == SOLID and pl >= 0 and sun_dark(tree, top, pl, wx, wy, wz,
                                                               centre, axes, half, sn, sf,
                                                               corners):
                    for k in range(a, b):
                        state[k] = 2
                    continue
                if wc[probe] == SKY and state[probe] == 1 and pl >= 0 and sun_lit(
                        tree, top, pl, wx, wy, wz, centre, axes, half, sn, sf, corners, hs,
                        own):
                    for k in range(a, b):
                        state[k] = 1
                    continue
                m = _halve(proj, g0, idx, a, b, lo3, hi3, half, adds, state, wc, wpl, rbox, sp)
                rknown[sp] = m >= 0
                rknown[sp + 1] = m >= 0
                if m < 0:
                    m = a + n // 2
                regs[3 * sp] = a
                regs[3 * sp + 1] = m
                regs[3 * sp + 2] = top
                regs[3 * sp + 3] = m
                regs[3 * sp + 4] = b
                regs[3 * sp + 5] = top
                sp += 2
            for k in range(need):
                if state[k] != 1:
                    continue
                i = idx[k]
                add = adds[k]
                if sdirt:
                    add *= dirt_factor(occlusion[i], dirt_scale, dirt_gain)
                out[slot, i, 0] += add * suns[si, S_R]
                out[slot, i, 1] += add * suns[si, S_G]
                out[slot, i, 2] += add * suns[si, S_B]
        out_rays[j] += rays


@njit(cache=True, nogil=True, inline='always')
def _sweep_meets(alo, ahi, wx, wy, wz, box, q):
    """Whether the box alo..ahi swept along w (p + t w, t in 0..1) meets box[q] (lo, hi):
    on each axis the t for which the two overlap, all three kept."""
    t0 = 0.0
    t1 = 1.0
    for e in range(3):
        w = wx if e == 0 else (wy if e == 1 else wz)
        a = box[q, e] - ahi[e]
        b = box[q, 3 + e] - alo[e]
        if w > 0.0:
            t0 = max(t0, a / w)
            t1 = min(t1, b / w)
        elif w < 0.0:
            t0 = max(t0, b / w)
            t1 = min(t1, a / w)
        elif a > 0.0 or b < 0.0:
            return False
    return t0 <= t1 + 1e-9


@njit(cache=True, nogil=True)
def _grid_boxes(g_axes, g_lo, g_inv, g_start, g_items, gdim, si, alo, ahi, fleaves, nfl,
                e_leaf, pvs, seen, asked, t_box, near_d):
    """The boxes of sun si's grid (`lights.sun_grid`) in the cells that the shadow of the
    box alo..ahi covers, of those whose edge's empty leaf (e_leaf) one of fleaves[:nfl] is
    or has in its PVS (`_leaf_sees`), each once (`seen` against `asked`): less the box, as
    `_sweeps_meet` takes them, in near_d; returns how many. A box the sweep meets has a
    shadow that meets the swept box's, so it is among them."""
    ilo = np.empty(2, np.int64)
    ihi = np.empty(2, np.int64)
    for a in range(2):
        p = 0.0
        r = 0.0
        for e in range(3):
            p += g_axes[si, a, e] * 0.5 * (alo[e] + ahi[e])
            r += abs(g_axes[si, a, e]) * 0.5 * (ahi[e] - alo[e])
        # clamped before the cast, as lights.sun_grid places the boxes
        ilo[a] = int(min(max(math.floor((p - r - g_lo[si, a]) * g_inv[si, a]), 0.0), gdim - 1))
        ihi[a] = int(min(max(math.floor((p + r - g_lo[si, a]) * g_inv[si, a]), 0.0), gdim - 1))
    n = 0
    for cx in range(ilo[0], ihi[0] + 1):
        for cy in range(ilo[1], ihi[1] + 1):
            cell = cx * gdim + cy
            for q in range(g_start[si, cell], g_start[si, cell + 1]):
                t = g_items[q]
                if seen[t] == asked:
                    continue
                seen[t] = asked
                mine = False
                for f in range(nfl):
                    if _leaf_sees(pvs, fleaves[f], e_leaf[t]):
                        mine = True
                        break
                if not mine:
                    continue
                for e in range(3):
                    near_d[e, n] = t_box[t, e] - ahi[e]
                    near_d[3 + e, n] = t_box[t, 3 + e] - alo[e]
                n += 1
    return n


@njit(cache=True, nogil=True)
def bin_cells(x0, x1, y0, y1, g, offset, out_start, out_items):
    """A g x g grid's lists of the boxes i that cover cells x0[i]..x1[i] by y0[i]..y1[i]
    (`lights.sun_grid`): cell c's boxes, ascending, are out_items[out_start[c] - offset:
    out_start[c + 1] - offset]."""
    count = np.zeros(g * g + 1, np.int64)
    for i in range(x0.shape[0]):
        for cx in range(x0[i], x1[i] + 1):
            for cy in range(y0[i], y1[i] + 1):
                count[cx * g + cy + 1] += 1
    for c in range(g * g):
        count[c + 1] += count[c]
    for c in range(g * g + 1):
        out_start[c] = offset + count[c]
    for i in range(x0.shape[0]):
        for cx in range(x0[i], x1[i] + 1):
            for cy in range(y0[i], y1[i] + 1):
                c = cx * g + cy
                out_items[count[c]] = i
                count[c] += 1


@njit(cache=True, nogil=True, inline='always')
def _sweeps_meet(d, n, wx, wy, wz):
    """`_sweep_meets` for n boxes at once, each given less the swept box (d[0:3] lo, d[3:6]
    hi: t w must fall in it), in blocks that the compiler can run as vector code; an axis
    that w does not move along takes a huge factor, which keeps t's range whole or empties
    it as that axis's overlap does."""
    i0 = 1.0 / wx if wx != 0.0 else 1e300
    i1 = 1.0 / wy if wy != 0.0 else 1e300
    i2 = 1.0 / wz if wz != 0.0 else 1e300
    a0, b0 = (0, 3) if i0 > 0.0 else (3, 0)
    a1, b1 = (1, 4) if i1 > 0.0 else (4, 1)
    a2, b2 = (2, 5) if i2 > 0.0 else (5, 2)
    for s in range(0, n, 16):
        hit = False
        for q in range(s, min(s + 16, n)):
            t0 = max(max(0.0, d[a0, q] * i0), max(d[a1, q] * i1, d[a2, q] * i2))
            t1 = min(min(1.0, d[b0, q] * i0), min(d[b1, q] * i1, d[b2, q] * i2))
            hit |= t0 <= t1 + 1e-9
        if hit:
            return True
    return False


@njit(cache=True, nogil=True, inline='always')
def _halve(proj, g0, idx, a, b, lo, hi, half, adds, state, wc, wpl, ext, s):
    """Reorder idx[a:b] (with adds, state, wc and wpl) into the samples below and above the
    middle of their box's longest side (`projected_box`'s lo, hi, half; proj[i - g0] sample i
    along the axes), each half's extent on the axes (lo, hi) going to ext[s] and ext[s + 1];
    returns where the second half starts, or -1 when all sit on one side."""
    ax = 0 if half[0] >= half[1] and half[0] >= half[2] else (1 if half[1] >= half[2] else 2)
    mid = 0.5 * (lo[ax] + hi[ax])
    for e in range(3):
        ext[s, e] = 1e300
        ext[s, 3 + e] = -1e300
        ext[s + 1, e] = 1e300
        ext[s + 1, 3 + e] = -1e300
    p = a
    q = b - 1
    while p <= q:
        k = idx[p] - g0
        if proj[k, ax] < mid:
            for e in range(3):
                ext[s, e] = min(ext[s, e], proj[k, e])
                ext[s, 3 + e] = max(ext[s, 3 + e], proj[k, e])
            p += 1
        else:
            for e in range(3):
                ext[s + 1, e] = min(ext[s + 1, e], proj[k, e])
                ext[s + 1, 3 + e] = max(ext[s + 1, 3 + e], proj[k, e])
            idx[p], idx[q] = idx[q], idx[p]
            adds[p], adds[q] = adds[q], adds[p]
            state[p], state[q] = state[q], state[p]
            wc[p], wc[q] = wc[q], wc[p]
            wpl[p], wpl[q] = wpl[q], wpl[p]
            q -= 1
    if p == a or p == b:
        return -1
    return p


@njit(cache=True, nogil=True)
def dirt_occlusion(order, g_first, g_count, normal, pos, vectors, depth, tree, head,
                   shadow_heads, self_head, out):
    """Ambient occlusion of each sample: rays of length `depth` over a cone about the
    sample's unit normal (normal[i]; `vectors` in tangent space, z along the normal); solid
    met at distance d counts d, open space or sky counts `depth`; 1 - mean/depth is stored
    (0 in the open)."""
    contents = tree[4]
    # the box, in tangent space, that holds every ray's end (a hair larger, for rounding)
    tmid = np.empty(3)
    half = np.empty(3)
    for q in range(3):
        lo = vectors[:, q].min() * depth
        hi = vectors[:, q].max() * depth
        tmid[q] = (lo + hi) * 0.5
        half[q] = (hi - lo) * 0.5 + 1e-6 * (1.0 + depth)
    axes = np.empty((3, 3))
    centre = np.empty(3)
    nm = shadow_heads.shape[0]
    mstart = np.empty(nm + 1, np.int64)
    way_n = np.empty((STACK_DEPTH, 3))
    way_ds = np.empty(STACK_DEPTH)
    way_far = np.empty(STACK_DEPTH, np.int64)
    way_plane = np.empty(STACK_DEPTH, np.int64)
    sn = np.empty(2 * STACK_DEPTH, np.int32)
    sf = np.empty(2 * STACK_DEPTH, np.float64)
    for oi in range(order.shape[0]):
        j = order[oi]
        own = self_head[j]
        for i in range(g_first[j], g_first[j] + g_count[j]):
            nx = normal[i, 0]
            ny = normal[i, 1]
            nz = normal[i, 2]
            # a tangent frame about the normal
            if abs(nz) < 0.9:
                ux, uy, uz = -ny, nx, 0.0
            else:
                ux, uy, uz = 0.0, -nz, ny
            ul = math.sqrt(ux * ux + uy * uy + uz * uz)
            ux /= ul
            uy /= ul
            uz /= ul
            axes[0, 0] = ny * uz - nz * uy
            axes[0, 1] = nz * ux - nx * uz
            axes[0, 2] = nx * uy - ny * ux
            axes[1, 0] = ux
            axes[1, 1] = uy
            axes[1, 2] = uz
            axes[2, 0] = nx
            axes[2, 1] = ny
            axes[2, 2] = nz
            px = pos[i, 0]
            py = pos[i, 1]
            pz = pos[i, 2]
            for q in range(3):
                centre[q] = (pos[i, q] + axes[0, q] * tmid[0] + axes[1, q] * tmid[1]
                             + axes[2, q] * tmid[2])
            # every ray lies in the hull of the sample and that box, which keeps in front of
            # the face
            kept, leaf = _dirt_way(tree, head, px, py, pz, centre, axes, half, way_n, way_ds,
                                   way_far, way_plane)
            # the same for the models that cast shadows, then the face's own (as
            # `models_hit` tries them): one whose hull lands in an open leaf stops no ray,
            # which spares most samples every model's walk
            live = 0
            for k in range(nm + 1):
                mh = shadow_heads[k] if k < nm else own
                if mh < 0:
                    continue
                s = common_node(tree, mh, px, py, pz, centre, axes, half, BUNDLE_MARGIN)
                if s >= 0 or contents[-(s + 1)] == SOLID:
                    mstart[live] = s
                    live += 1
            total = _dirt_rays(tree, way_n, way_ds, way_far, way_plane, kept, leaf, px, py,
                               pz, axes, vectors, depth, mstart, live, sn, sf)
            out[i] = 1.0 - total / (vectors.shape[0] * depth)


@njit(cache=True, nogil=True)
def _dirt_way(tree, head, px, py, pz, centre, axes, half, way_n, way_ds, way_far, way_plane):
    """The way from `head` down to the leaf that holds the sample p, which every one of its
    rays walks first (at each node the near side of a ray is p's side). Kept are the nodes
    whose plane comes within BUNDLE_MARGIN of the rays' hull (the others send every ray
    whole to p's side, as in `common_node`), with their normal, p's distance in
    `first_hit`'s arithmetic, far child and plane, so that each ray crosses them from these
    rows instead of the tree. Returns (nodes kept, the leaf)."""
    node_plane, node_children, pnormal, pdist, contents = tree
    node = head
    kept = 0
    while node >= 0:
        p = node_plane[node]
        whole, ds = hull_side(pnormal, pdist, p, px, py, pz, centre, axes, half,
                              BUNDLE_MARGIN)
        if whole != 0:
            node = node_children[node, 0 if whole > 0 else 1]
        else:
            way_n[kept, 0] = pnormal[p, 0]
            way_n[kept, 1] = pnormal[p, 1]
            way_n[kept, 2] = pnormal[p, 2]
            way_ds[kept] = ds
            way_plane[kept] = p
            side = 0 if ds >= 0.0 else 1
            way_far[kept] = node_children[node, 1 - side]
            node = node_children[node, side]
            kept += 1
    return kept, node


@njit(cache=True, nogil=True)
def _dirt_rays(tree, way_n, way_ds, way_far, way_plane, kept, leaf, px, py, pz, axes, vectors,
               depth, mstart, live, stack_node, stack_f):
    """The summed lengths of one sample's rays (`dirt_occlusion`): each walk is `first_hit`'s
    from the start node, in its arithmetic and order, its way down to the sample's leaf
    taken from `_dirt_way`'s rows; then the models at `mstart[:live]` (`models_hit`). One
    call a sample: the rays' loop holds no call that passes arrays."""
    total = 0.0
    for k in range(vectors.shape[0]):
        a = vectors[k, 0]
        b = vectors[k, 1]
        c = vectors[k, 2]
        ex = px + (axes[0, 0] * a + axes[1, 0] * b + axes[2, 0] * c) * depth
        ey = py + (axes[0, 1] * a + axes[1, 1] * b + axes[2, 1] * c) * depth
        ez = pz + (axes[0, 2] * a + axes[1, 2] * b + axes[2, 2] * c) * depth
        dx = ex - px
        dy = ey - py
        dz = ez - pz
        sp = 0
        f1 = 0.0
        f2 = 1.0
        for q in range(kept):
            ds = way_ds[q]
            dd = way_n[q, 0] * dx + way_n[q, 1] * dy + way_n[q, 2] * dz
            d2 = ds + f2 * dd
            if (ds >= 0.0) != (d2 >= 0.0):
                d1 = ds + f1 * dd
                fm = f1 + (f2 - f1) * (d1 / (d1 - d2))
                if sp < STACK_DEPTH:
                    stack_node[2 * sp] = way_far[q]
                    stack_node[2 * sp + 1] = way_plane[q]
                    stack_f[2 * sp] = fm
                    stack_f[2 * sp + 1] = f2
                    sp += 1
                f2 = fm
        # from the sample's leaf on, `first_hit`'s walk
        hit, fr, _p = walk_on(tree, leaf, sp, f1, f2, px, py, pz, dx, dy, dz, stack_node,
                              stack_f)
        if hit != SOLID:
            for q in range(live):
                c2, f3, _p = first_hit(tree, mstart[q], px, py, pz, ex, ey, ez, stack_node,
                                       stack_f)
                if c2 == SOLID and f3 < fr:
                    hit = SOLID
                    fr = f3
                    break
        if hit == SOLID:
            total += fr * depth
        else:
            total += depth
    return total


# Resampling -----------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def downsample(faces, s_first, l_first, extents, oversample, src, dst):
    """Average each oversample x oversample block of samples into its luxel."""
    o2 = oversample * oversample
    for j in range(faces.shape[0]):
        f = faces[j]
        w = extents[f, 0] + 1
        h = extents[f, 1] + 1
        sw = w * oversample
        for slot in range(src.shape[0]):
            for t in range(h):
                for s in range(w):
                    acc0 = 0.0
                    acc1 = 0.0
                    acc2 = 0.0
                    for a in range(oversample):
                        for b in range(oversample):
                            k = s_first[j] + (t * oversample + a) * sw + s * oversample + b
                            acc0 += src[slot, k, 0]
                            acc1 += src[slot, k, 1]
                            acc2 += src[slot, k, 2]
                    q = l_first[j] + t * w + s
                    dst[slot, q, 0] = acc0 / o2
                    dst[slot, q, 1] = acc1 / o2
                    dst[slot, q, 2] = acc2 / o2


@njit(cache=True, nogil=True)
def coarse_axis(n):
    """Luxel indices kept on one axis of the coarse grid: every other one, and the last."""
    m = (n - 1) // 2 + 1
    if (n - 1) % 2 == 1:
        m += 1
    out = np.empty(m, np.int64)
    for i in range((n - 1) // 2 + 1):
        out[i] = 2 * i
    if (n - 1) % 2 == 1:
        out[m - 1] = n - 1
    return out


@njit(cache=True, nogil=True)
def coarse_size(n):
    return (n - 1) // 2 + 1 + (1 if (n - 1) % 2 == 1 else 0)


@njit(cache=True, nogil=True)
def pick_coarse(faces, l_first, c_first, extents, lpos, out_pos):
    """The points of the coarse grid (half resolution) on which bounced light is gathered."""
    for j in range(faces.shape[0]):
        f = faces[j]
        w = extents[f, 0] + 1
        h = extents[f, 1] + 1
        cs = coarse_axis(w)
        ct = coarse_axis(h)
        cw = cs.shape[0]
        for a in range(ct.shape[0]):
            for b in range(cw):
                src = l_first[j] + ct[a] * w + cs[b]
                dst = c_first[j] + a * cw + b
                out_pos[dst, 0] = lpos[src, 0]
                out_pos[dst, 1] = lpos[src, 1]
                out_pos[dst, 2] = lpos[src, 2]


@njit(cache=True, nogil=True)
def _axis_weights(i, n):
    """Coarse indices and weights for luxel i on an axis of n luxels."""
    if i % 2 == 0:
        return i // 2, i // 2, 1.0
    if i == n - 1:
        c = (n - 1) // 2 + 1
        return c, c, 1.0
    return i // 2, i // 2 + 1, 0.5


@njit(cache=True, nogil=True)
def upsample(faces, l_first, c_first, extents, src, dst):
    """Spread the coarse grid's values back over every luxel (bilinear), adding to dst."""
    for j in range(faces.shape[0]):
        f = faces[j]
        w = extents[f, 0] + 1
        h = extents[f, 1] + 1
        cw = coarse_size(w)
        for t in range(h):
            ta, tb, tw = _axis_weights(t, h)
            for s in range(w):
                sa, sb, sw = _axis_weights(s, w)
                q = l_first[j] + t * w + s
                for c in range(3):
                    v = (tw * (sw * src[c_first[j] + ta * cw + sa, c]
                               + (1 - sw) * src[c_first[j] + ta * cw + sb, c])
                         + (1 - tw) * (sw * src[c_first[j] + tb * cw + sa, c]
                                       + (1 - sw) * src[c_first[j] + tb * cw + sb, c]))
                    dst[q, c] += v


@njit(cache=True, nogil=True)
def make_patches(faces, l_first, extents, lpos, inside, light, face_area, centroid, normal,
                 block, out_pos, out_light, out_area, out_face):
    """Cut faces into patches of block x block luxels; returns how many patches were made.

    A patch sits at the mean of its luxels that lie on the face, carries their mean light,
    and has the share of the face's area that those luxels cover. A face too small to hold
    a luxel centre becomes one patch at its centroid.
    """
    npatch = 0
    for j in range(faces.shape[0]):
        f = faces[j]
        w = extents[f, 0] + 1
        h = extents[f, 1] + 1
        base = l_first[j]
        total_in = 0
        for k in range(w * h):
            total_in += inside[base + k]
        if total_in == 0:
            acc0 = 0.0
            acc1 = 0.0
            acc2 = 0.0
            for k in range(w * h):
                acc0 += light[base + k, 0]
                acc1 += light[base + k, 1]
                acc2 += light[base + k, 2]
            out_pos[npatch, 0] = centroid[f, 0] + normal[f, 0]
            out_pos[npatch, 1] = centroid[f, 1] + normal[f, 1]
            out_pos[npatch, 2] = centroid[f, 2] + normal[f, 2]
            out_light[npatch, 0] = acc0 / (w * h)
            out_light[npatch, 1] = acc1 / (w * h)
            out_light[npatch, 2] = acc2 / (w * h)
            out_area[npatch] = face_area[f]
            out_face[npatch] = f
            npatch += 1
            continue
        for bt in range(0, h, block):
            for bs in range(0, w, block):
                n_in = 0
                px = 0.0
                py = 0.0
                pz = 0.0
                acc0 = 0.0
                acc1 = 0.0
                acc2 = 0.0
                for t in range(bt, min(bt + block, h)):
                    for s in range(bs, min(bs + block, w)):
                        k = base + t * w + s
                        if inside[k]:
                            n_in += 1
                            px += lpos[k, 0]
                            py += lpos[k, 1]
                            pz += lpos[k, 2]
                            acc0 += light[k, 0]
                            acc1 += light[k, 1]
                            acc2 += light[k, 2]
                if n_in == 0:
                    continue
                out_pos[npatch, 0] = px / n_in
                out_pos[npatch, 1] = py / n_in
                out_pos[npatch, 2] = pz / n_in
                out_light[npatch, 0] = acc0 / n_in
                out_light[npatch, 1] = acc1 / n_in
                out_light[npatch, 2] = acc2 / n_in
                out_area[npatch] = face_area[f] * n_in / total_in
                out_face[npatch] = f
                npatch += 1
    return npatch


@njit(cache=True, nogil=True)
def light_at_points(points, L, suns, skydist, tree, head, shadow_heads, out):
    """Light arriving at free points from every direction (no surface, so no angle term):
    what a brush model's luxels buried in the world get (`_autominlight`). out (slots,
    points, 3) is added to."""
    no_self = np.int64(-1)  # not the literal: that would compile occluder once more
    for pi in range(points.shape[0]):
        px = points[pi, 0]
        py = points[pi, 1]
        pz = points[pi, 2]
        sn = np.empty(2 * STACK_DEPTH, np.int32)
        sf = np.empty(2 * STACK_DEPTH, np.float64)
        for li in range(L.shape[0]):
            formula = int(L[li, L_FORMULA])
            if formula == F_AREA or formula == F_BOUNCE or formula == F_LOCALMIN:
                continue
            dx = L[li, L_X] - px
            dy = L[li, L_Y] - py
            dz = L[li, L_Z] - pz
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            if dist > L[li, L_FADEDIST]:
                continue
            dist = max(dist, 0.1)
            spotscale = 1.0
            if L[li, L_SPOT] != 0.0:
                fall = (L[li, L_SPOTX] * dx + L[li, L_SPOTY] * dy + L[li, L_SPOTZ] * dz) / dist
                if fall > L[li, L_SPOTFALLOFF]:
                    continue
                if fall > L[li, L_SPOTFALLOFF2]:
                    spotscale = 1.0 - (fall - L[li, L_SPOTFALLOFF2]) / (
                        L[li, L_SPOTFALLOFF] - L[li, L_SPOTFALLOFF2])
            if L[li, L_FALLOFF] > 0.0:
                fo = L[li, L_FALLOFF]
                add = L[li, L_VALUE] * (1.0 - dist / fo) if dist < fo else 0.0
            else:
                add = light_value(formula, L[li, L_VALUE], dist * L[li, L_ATTEN])
            # as the reference's light grid: the brightest of six axis-facing sides
            m = max(abs(dx), abs(dy), abs(dz)) / dist
            a_s = L[li, L_ANGLESCALE]
            add *= spotscale * ((1.0 - a_s) + a_s * m)
            if add <= 0.0:
                continue
            c, _fr, _pl = occluder(tree, head, shadow_heads, no_self, px, py, pz, L[li, L_X],
                                   L[li, L_Y], L[li, L_Z], sn, sf)
            if c != 0:
                continue
            slot = int(L[li, L_SLOT])
            out[slot, pi, 0] += add * L[li, L_R]
            out[slot, pi, 1] += add * L[li, L_G]
            out[slot, pi, 2] += add * L[li, L_B]
        for si in range(suns.shape[0]):
            vx = suns[si, S_X]
            vy = suns[si, S_Y]
            vz = suns[si, S_Z]
            c, _fr, _pl = occluder(tree, head, shadow_heads, no_self, px, py, pz,
                                   px + vx * skydist, py + vy * skydist, pz + vz * skydist,
                                   sn, sf)
            if c != -6:
                continue
            slot = int(suns[si, S_SLOT])
            a_s = suns[si, S_ANGLESCALE]
            v = suns[si, S_VALUE] * ((1.0 - a_s) + a_s * max(abs(vx), abs(vy), abs(vz)))
            out[slot, pi, 0] += v * suns[si, S_R]
            out[slot, pi, 1] += v * suns[si, S_G]
            out[slot, pi, 2] += v * suns[si, S_B]


@njit(cache=True, nogil=True)
def flood_fill(faces, l_first, extents, buried, lux):
    """Luxels whose sample point stayed inside a wall take the mean of their unburied
    neighbours (8 around), row by row, over and over until none is left that has one, as
    the reference fills them before writing. `buried` (uint8 per luxel) is cleared as it
    goes; lux is (slots, luxels, 3). A slot that is 0 all over a face stays so (its means
    are 0): it is passed over."""
    live = np.zeros(lux.shape[0], np.bool_)
    for j in range(faces.shape[0]):
        f = faces[j]
        w = extents[f, 0] + 1
        h = extents[f, 1] + 1
        base = l_first[j]
        left = 0
        for k in range(w * h):
            left += buried[base + k]
        if left == 0 or left == w * h:
            continue
        for s in range(lux.shape[0]):
            live[s] = False
            for k in range(base, base + w * h):
                if lux[s, k, 0] != 0.0 or lux[s, k, 1] != 0.0 or lux[s, k, 2] != 0.0:
                    live[s] = True
                    break
        while left > 0:
            filled = 0
            for y in range(h):
                for x in range(w):
                    i = base + y * w + x
                    if buried[i] == 0:
                        continue
                    n = 0
                    for y0 in range(max(y - 1, 0), min(y + 2, h)):
                        for x0 in range(max(x - 1, 0), min(x + 2, w)):
                            if buried[base + y0 * w + x0] == 0:
                                n += 1
                    if n == 0:
                        continue
                    for s in range(lux.shape[0]):
                        if not live[s]:
                            continue
                        for c in range(3):
                            acc = 0.0
                            for y0 in range(max(y - 1, 0), min(y + 2, h)):
                                for x0 in range(max(x - 1, 0), min(x + 2, w)):
                                    q = base + y0 * w + x0
                                    if buried[q] == 0:
                                        acc += lux[s, q, c]
                            lux[s, i, c] = acc / n
                    buried[i] = 0
                    filled += 1
            left -= filled
            if filled == 0:
                break


@njit(cache=True, nogil=True)
def in_solid(tree, head, x, y, z, stack):
    """Whether the point is in solid or sky, a point within 0.1 of a plane counting as on
    both of its sides (`stack`: int32 scratch of STACK_DEPTH)."""
    node_plane, node_children, pnormal, pdist, contents = tree
    sp = 0
    stack[sp] = head
    sp += 1
    while sp > 0:
        sp -= 1
        node = stack[sp]
        while node >= 0:
            p = node_plane[node]
            d = pnormal[p, 0] * x + pnormal[p, 1] * y + pnormal[p, 2] * z - pdist[p]
            if d > 0.1:
                node = node_children[node, 0]
            elif d < -0.1:
                node = node_children[node, 1]
            else:
                if sp < stack.shape[0]:
                    stack[sp] = node_children[node, 1]
                    sp += 1
                node = node_children[node, 0]
        c = contents[-(node + 1)]
        if c == -2 or c == -6:
            return True
    return False


@njit(cache=True, nogil=True)
def place_samples(faces, first, texmins, extents, inv, fdist, tex_vecs, f_texinfo,
                  f_firstedge, f_numedges, surfedges, edge_v, verts, edge_shared, oversample,
                  tree, head, out_pos, out_buried):
    """World points of every sample of the given faces, one unit in front of the face, placed
    as the reference places them: a grid point off the face's polygon stays where it is when
    the nearest edge is shared with a face on the same plane (it lies on that face), else it
    moves to the nearest point of the edge when that is within one luxel, else it is buried
    (`edge_shared` is per surfedge); a point inside a
    wall tries the eight corners of a unit cube about it, else it is buried. Buried samples
    (`out_buried` 1) take their neighbours' light later."""
    step = 16.0 / oversample
    for j in range(faces.shape[0]):
        f = faces[j]
        ti = f_texinfo[f]
        s0 = tex_vecs[ti, 0, 3]
        t0 = tex_vecs[ti, 1, 3]
        dist = fdist[f] + 1.0
        n = f_numedges[f]
        ss = np.empty(n)
        tt = np.empty(n)
        for k in range(n):
            e = surfedges[f_firstedge[f] + k]
            v = edge_v[e, 0] if e >= 0 else edge_v[-e, 1]
            ss[k] = verts[v, 0] * tex_vecs[ti, 0, 0] + verts[v, 1] * tex_vecs[ti, 0, 1] \
                + verts[v, 2] * tex_vecs[ti, 0, 2]
            tt[k] = verts[v, 0] * tex_vecs[ti, 1, 0] + verts[v, 1] * tex_vecs[ti, 1, 1] \
                + verts[v, 2] * tex_vecs[ti, 1, 2]
        area2 = 0.0
        for k in range(n):
            k2 = (k + 1) % n
            area2 += ss[k] * tt[k2] - ss[k2] * tt[k]
        sgn = 1.0 if area2 >= 0 else -1.0
        stack = np.empty(STACK_DEPTH, np.int32)
        w = (extents[f, 0] + 1) * oversample
        h = (extents[f, 1] + 1) * oversample
        starts = (texmins[f, 0] - 0.5 + 0.5 / oversample) * 16.0 - s0
        startt = (texmins[f, 1] - 0.5 + 0.5 / oversample) * 16.0 - t0
        for t in range(h):
            for s in range(w):
                k = first[j] + t * w + s
                ps = starts + s * step
                pt = startt + t * step
                inside = True
                for q in range(n):
                    q2 = (q + 1) % n
                    ex = ss[q2] - ss[q]
                    ey = tt[q2] - tt[q]
                    cr = (ex * (pt - tt[q]) - ey * (ps - ss[q])) * sgn
                    if cr < -0.01 * math.sqrt(ex * ex + ey * ey):
                        inside = False
                        break
                buried = 0
                if not inside:
                    best = 1e30
                    bs = ps
                    bt = pt
                    bq = 0
                    for q in range(n):
                        q2 = (q + 1) % n
                        ex = ss[q2] - ss[q]
                        ey = tt[q2] - tt[q]
                        ll = ex * ex + ey * ey
                        u = 0.0
                        if ll > 0:
                            u = min(max(((ps - ss[q]) * ex + (pt - tt[q]) * ey) / ll, 0.0), 1.0)
                        cs = ss[q] + u * ex
                        ct = tt[q] + u * ey
                        d2 = (cs - ps) * (cs - ps) + (ct - pt) * (ct - pt)
                        if d2 < best:
                            best = d2
                            bs = cs
                            bt = ct
                            bq = q
                    if edge_shared[f_firstedge[f] + bq]:
                        pass
                    elif math.sqrt(best) <= 16.0:
                        ps = bs
                        pt = bt
                    else:
                        buried = 1
                _tex_to_world(inv, f, 0.0, 0.0, dist, ps, pt, out_pos, k)
                if buried == 0:
                    x = out_pos[k, 0]
                    y = out_pos[k, 1]
                    z = out_pos[k, 2]
                    if in_solid(tree, head, x, y, z, stack):
                        buried = 1
                        for a in range(8):
                            jx = x + (0.5 if a & 4 else -0.5)
                            jy = y + (0.5 if a & 2 else -0.5)
                            jz = z + (0.5 if a & 1 else -0.5)
                            if not in_solid(tree, head, jx, jy, jz, stack):
                                out_pos[k, 0] = jx
                                out_pos[k, 1] = jy
                                out_pos[k, 2] = jz
                                buried = 0
                                break
                out_buried[k] = buried


# The write ------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _block_sum(a, lo, n):
    """A run of at most 128 summed as numpy sums one: eight partial sums (n >= 8)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r = a[lo:lo + 8].copy()
    i = 8
    while i < n - n % 8:
        for k in range(8):
            r[k] += a[lo + i + k]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def _pairwise_sum(a, lo, n):
    """a[lo:lo + n] summed in the order numpy sums a run (halves, each cut at a multiple of
    8, down to runs of 128), so a face's mean is the bits numpy's add.reduceat gives. The
    halves are walked with a stack of their own (a kernel the cache loads may not call
    itself)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    los = np.empty(64, np.int64)
    ns = np.empty(64, np.int64)
    left = np.empty(64)
    done = np.zeros(64, np.bool_)   # the run's first half is summed (in left)
    los[0] = lo
    ns[0] = n
    sp = 1
    ret = 0.0
    back = False                    # ret holds the sum of the run just popped
    while sp > 0:
        t = sp - 1
        if back:
            if not done[t]:
                left[t] = ret
                done[t] = True
                back = False
                half = ns[t] // 2
                half -= half % 8
                los[sp] = los[t] + half
                ns[sp] = ns[t] - half
                done[sp] = False
                sp += 1
            else:
                ret = left[t] + ret
                sp -= 1
            continue
        if ns[t] <= 128:
            ret = _block_sum(a, los[t], ns[t])
            sp -= 1
            back = True
            continue
        half = ns[t] // 2
        half -= half % 8
        los[sp] = los[t]
        ns[sp] = half
        done[sp] = False
        sp += 1
    return ret


@njit(cache=True, nogil=True)
def face_brightness(lux, first, count, rangescale, out_max, out_mean):
    """Each face's brightest luxel and mean brightness (a luxel's the mean of its finished
    channels: negatives cut, times `_range`), as _assemble's numpy form computes them."""
    bright = np.empty(0)
    for j in range(first.shape[0]):
        n = count[j]
        if bright.shape[0] < n:
            bright = np.empty(n)
        top = -np.inf
        for k in range(n):
            i = first[j] + k
            r = max(lux[i, 0], 0.0) * rangescale
            g = max(lux[i, 1], 0.0) * rangescale
            b = max(lux[i, 2], 0.0) * rangescale
            bright[k] = (r + g + b) / 3.0
            top = max(top, bright[k])
        out_max[j] = top
        out_mean[j] = (bright[0] + _pairwise_sum(bright, 1, n - 1)) / n


@njit(cache=True, nogil=True)
def pack_lightmaps(col, where, faces, rank, ofs, count, finish, rangescale, out_rgb,
                   out_mono):
    """Stored values of one style on the given faces (group numbers; `where` is each
    group's first row of `col`, `rank` the style's place among the face's; `finish`: col is
    light, to cut at 0 and scale by `_range` first): a colour past 255 scaled down with its
    hue kept, then truncated; the 8-bit map the brightest channel."""
    for i in range(faces.shape[0]):
        j = faces[i]
        n = count[j]
        src = where[j]
        dst = ofs[j] + rank[i] * n
        for k in range(n):
            r = col[src + k, 0]
            g = col[src + k, 1]
            b = col[src + k, 2]
            if finish:
                r = max(r, 0.0) * rangescale
                g = max(g, 0.0) * rangescale
                b = max(b, 0.0) * rangescale
            peak = max(max(r, g), b)
            if peak > 255.0:
                scale = 255.0 / peak
                r *= scale
                g *= scale
                b *= scale
            r = min(max(r + 1e-4, 0.0), 255.0)
            g = min(max(g + 1e-4, 0.0), 255.0)
            b = min(max(b + 1e-4, 0.0), 255.0)
            out_rgb[dst + k, 0] = np.uint8(r)
            out_rgb[dst + k, 1] = np.uint8(g)
            out_rgb[dst + k, 2] = np.uint8(b)
            out_mono[dst + k] = np.uint8(max(max(r, g), b))
