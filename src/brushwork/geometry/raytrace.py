"""Rays through the BSP tree (hull 0): what a segment hits first, and where.

The light stage asks millions of questions of one kind: does the segment from a sample point
to a light pass through solid or sky? The BSP tree answers it by walking the segment through
the nodes front to back; the first leaf whose contents block (solid or sky) ends the walk.
Liquids let light through, as they do in Quake's tools, except a liquid leaf whose contents
the caller has set to SEALED_LIQUID: a segment may not pass between such a leaf and any
other, as though its surface were a wall. The walk needs no acceleration
structure beyond the tree the level already has, so there is nothing to build.

The tree is handed to the kernels as a plain tuple of arrays (`bsputil.tree_arrays`) so numba
can take it; every function here is `@njit` and meant to be called from other kernels.
"""

from __future__ import annotations

from brushwork.formats.contents import SKY, SOLID
from brushwork.jit import njit

STACK_DEPTH = 256
SEALED_LIQUID = -100    # leaf contents code: liquid whose surface stops rays


@njit(cache=True, nogil=True)
def first_hit(tree, head, sx, sy, sz, ex, ey, ez, stack_node, stack_f):
    """Walk the segment start->end front to back.

    Returns (contents, fraction, plane): the contents of the first solid or sky leaf the
    segment enters, the fraction along the segment where it enters it and the plane it
    crosses there (-1 when the start itself is in that leaf), or (0, 1.0, -1) when the
    whole segment stays in open space or liquid. Passing into or out of a SEALED_LIQUID
    leaf counts as entering solid. `stack_node` (int32, 2 per entry) and `stack_f`
    (float64, 2 per entry) are scratch arrays of STACK_DEPTH entries that the caller owns.
    """
    return walk_on(tree, head, 0, 0.0, 1.0, sx, sy, sz, ex - sx, ey - sy, ez - sz, stack_node,
                   stack_f)


@njit(cache=True, nogil=True, inline='always')
def walk_on(tree, node, sp, f1, f2, sx, sy, sz, dx, dy, dz, stack_node, stack_f):
    """`first_hit`'s walk of the segment s + t d from `node` over t in f1..f2, with `sp`
    entries already on the stack: for a caller that took the first stretch of the way down
    itself (light.kernels.dirt_occlusion), and left no leaf behind it."""
    node_plane, node_children, pnormal, pdist, contents = tree
    entry = -1
    medium = -1
    while True:
        # Descend to a leaf, pushing the far part of every segment that a plane splits.
        while node >= 0:
            p = node_plane[node]
            nx = pnormal[p, 0]
            ny = pnormal[p, 1]
            nz = pnormal[p, 2]
            ds = nx * sx + ny * sy + nz * sz - pdist[p]
            dd = nx * dx + ny * dy + nz * dz
            d1 = ds + f1 * dd
            d2 = ds + f2 * dd
            if d1 >= 0.0 and d2 >= 0.0:
                node = node_children[node, 0]
            elif d1 < 0.0 and d2 < 0.0:
                node = node_children[node, 1]
            else:
                fm = f1 + (f2 - f1) * (d1 / (d1 - d2))
                if d1 >= 0.0:
                    near = node_children[node, 0]
                    far = node_children[node, 1]
                else:
                    near = node_children[node, 1]
                    far = node_children[node, 0]
                if sp < STACK_DEPTH:
                    stack_node[2 * sp] = far
                    stack_node[2 * sp + 1] = p
                    stack_f[2 * sp] = fm
                    stack_f[2 * sp + 1] = f2
                    sp += 1
                node = near
                f2 = fm
        c = contents[-(node + 1)]
        if c == SOLID or c == SKY:
            return c, f1, entry
        sealed = 1 if c == SEALED_LIQUID else 0
        if medium < 0:
            medium = sealed
        elif sealed != medium:
            return SOLID, f1, entry
        if sp == 0:
            return 0, 1.0, -1
        sp -= 1
        node = stack_node[2 * sp]
        entry = stack_node[2 * sp + 1]
        f1 = stack_f[2 * sp]
        f2 = stack_f[2 * sp + 1]


@njit(cache=True, nogil=True)
def _box_reach(nx, ny, nz, axes, half):
    """How far the oriented box (unit `axes` rows, `half` sizes) reaches along the normal."""
    return (abs(nx * axes[0, 0] + ny * axes[0, 1] + nz * axes[0, 2]) * half[0]
            + abs(nx * axes[1, 0] + ny * axes[1, 1] + nz * axes[1, 2]) * half[1]
            + abs(nx * axes[2, 0] + ny * axes[2, 1] + nz * axes[2, 2]) * half[2])


@njit(cache=True, nogil=True, inline='always')
def _sides(t0, t1, kf, nf, kb, nb):
    """The parts of t0..t1 that can lie in front of a plane (t kf >= nf) and behind it
    (t kb <= nb), each a hair wider for rounding: (f0, f1, b0, b1), a part empty where its
    ends cross. The walks over a slice of a hull (`hull_clear`, `prism_clear`) split
    their range of t so at every plane they pass."""
    f0 = t0
    f1 = t1
    if kf > 0.0:
        f0 = max(f0, nf / kf - 1e-9)
    elif kf < 0.0:
        f1 = min(f1, nf / kf + 1e-9)
    b0 = t0
    b1 = t1
    if kb > 0.0:
        b1 = min(b1, nb / kb + 1e-9)
    elif kb < 0.0:
        b0 = max(b0, nb / kb - 1e-9)
    return f0, f1, b0, b1


@njit(cache=True, nogil=True)
def hull_clear(tree, head, px, py, pz, centre, axes, half, margin, stack_node, stack_t):
    """Whether no segment from the point p to any point of the oriented box (`centre`, unit
    `axes` rows, `half` sizes) can be stopped: True when every leaf that the convex hull of
    p and the box reaches, or comes within `margin` of, is open (neither solid nor sky) and
    of one medium (all sealed liquid or none).

    The hull is the points p + t (b - p), t in 0..1, b in the box. A walk that passes a plane
    keeps on each side only the range of t that can lie there, so a far leaf is reached
    only by the slice of the hull that gets to it, not by the whole hull. `first_hit` on
    such a segment only ever enters leaves of that set (a plane that the slice clears by
    more than `margin` sends every point of it to one side, rounding included), so its
    answer is (0, 1.0) for all of them: one walk stands for a whole face's rays to one
    light. False when in doubt (a blocking leaf met, or the walk outgrew its scratch:
    `stack_node` int32 and `stack_t` float64, two of the latter per entry).
    """
    node_plane, node_children, pnormal, pdist, contents = tree
    cap = min(stack_node.shape[0], stack_t.shape[0] // 2)
    cx = centre[0]
    cy = centre[1]
    cz = centre[2]
    sp = 0
    node = head
    t0 = 0.0
    t1 = 1.0
    medium = -1
    while True:
        empty = False
        while node >= 0:
            p = node_plane[node]
            nx = pnormal[p, 0]
            ny = pnormal[p, 1]
            nz = pnormal[p, 2]
            d = pdist[p]
            dp = nx * px + ny * py + nz * pz - d
            dc = nx * cx + ny * cy + nz * cz - d
            r = _box_reach(nx, ny, nz, axes, half)
            # distance of p + t (b - p) is dp + t (db - dp), db within dc -+ r
            klo = dc - r - dp
            khi = dc + r - dp
            lo = dp + min(t0 * klo, t1 * klo)
            hi = dp + max(t0 * khi, t1 * khi)
            if lo > margin:
                node = node_children[node, 0]
            elif hi < -margin:
                node = node_children[node, 1]
            else:
                # in front: dp + t khi >= -margin; behind: dp + t klo <= margin
                f0, f1, b0, b1 = _sides(t0, t1, khi, -margin - dp, klo, margin - dp)
                if b0 <= b1:
                    if sp >= cap:
                        return False
                    stack_node[sp] = node_children[node, 1]
                    stack_t[2 * sp] = b0
                    stack_t[2 * sp + 1] = b1
                    sp += 1
                if f0 > f1:
                    empty = True
                    break
                node = node_children[node, 0]
                t0 = f0
                t1 = f1
        if not empty:
            c = contents[-(node + 1)]
            if c == SOLID or c == SKY:
                return False
            sealed = 1 if c == SEALED_LIQUID else 0
            if medium < 0:
                medium = sealed
            elif sealed != medium:
                return False
        if sp == 0:
            return True
        sp -= 1
        node = stack_node[sp]
        t0 = stack_t[2 * sp]
        t1 = stack_t[2 * sp + 1]


@njit(cache=True, nogil=True)
def points_blocked(tree, head, points, margin, stack_node, medium):
    """Whether every leaf that the convex hull of `points` (n, 3) reaches, or comes within
    `margin` of, blocks: solid or sky, or (with `medium` 0 or 1, the medium of the far end
    of the segments: 1 sealed liquid) open but of the other medium. Then a segment through
    any point of that hull meets a blocking leaf there, or passes between media, and
    `first_hit` says so (its walk enters the leaf of every point it passes, and the margin
    covers rounding; a walk never holds more entries than the tree is deep, so it drops
    nothing from trees less than STACK_DEPTH deep). `medium` -2: solid leaves only block
    (a sun's ray that meets sky is lit); -3: sky leaves only (a sun's ray that meets one
    first is lit). False when in doubt (`stack_node`: STACK_DEPTH int32 entries)."""
    node_plane, node_children, pnormal, pdist, contents = tree
    n = points.shape[0]
    sp = 0
    node = head
    while True:
        while node >= 0:
            p = node_plane[node]
            nx = pnormal[p, 0]
            ny = pnormal[p, 1]
            nz = pnormal[p, 2]
            d = pdist[p]
            lo = 1e300
            hi = -1e300
            for k in range(n):
                v = nx * points[k, 0] + ny * points[k, 1] + nz * points[k, 2] - d
                lo = min(lo, v)
                hi = max(hi, v)
            if lo > margin:
                node = node_children[node, 0]
            elif hi < -margin:
                node = node_children[node, 1]
            else:
                if sp >= stack_node.shape[0]:
                    return False
                stack_node[sp] = node_children[node, 1]
                sp += 1
                node = node_children[node, 0]
        c = contents[-(node + 1)]
        if medium == -3:
            if c != SKY:
                return False
        elif c == SKY and medium == -2:
            return False
        elif c != SOLID and c != SKY:
            if medium < 0 or (1 if c == SEALED_LIQUID else 0) == medium:
                return False
        if sp == 0:
            return True
        sp -= 1
        node = stack_node[sp]


@njit(cache=True, nogil=True, inline='always')
def common_node(tree, head, px, py, pz, centre, axes, half, margin):
    """Where every segment from the point p to a point of the oriented box (as `hull_clear`)
    leaves the way down from `head` that they all share: the first node whose plane comes
    within `margin` of the hull of p and the box (or the leaf that holds it all). Above it
    `first_hit` sends each such segment whole to one side, so its walk from here gives the
    same answer as from `head`."""
    node_plane, node_children, pnormal, pdist, contents = tree
    node = head
    while node >= 0:
        side, _dp = hull_side(pnormal, pdist, node_plane[node], px, py, pz, centre, axes,
                              half, margin)
        if side == 0:
            return node
        node = node_children[node, 0 if side > 0 else 1]
    return node


@njit(cache=True, nogil=True, inline='always')
def hull_side(pnormal, pdist, p, px, py, pz, centre, axes, half, margin):
    """Where the hull of the point p and the oriented box lies against plane p: 1 wholly in
    front (beyond `margin`), -1 wholly behind, 0 across it; with p's distance to it."""
    nx = pnormal[p, 0]
    ny = pnormal[p, 1]
    nz = pnormal[p, 2]
    d = pdist[p]
    dp = nx * px + ny * py + nz * pz - d
    dc = nx * centre[0] + ny * centre[1] + nz * centre[2] - d
    r = _box_reach(nx, ny, nz, axes, half)
    if min(dp, dc - r) > margin:
        return 1, dp
    if max(dp, dc + r) < -margin:
        return -1, dp
    return 0, dp


@njit(cache=True, nogil=True)
def prism_clear(tree, head, centre, axes, half, vx, vy, vz, margin, stack_node, stack_t,
                of_solid):
    """Whether no leaf that the oriented box (as `hull_clear`) swept along v reaches, or
    comes within `margin` of, is sky (`of_solid` False): then `first_hit` on a segment
    from a point b of the box toward b + v meets no sky on that stretch; or (`of_solid`
    True) is solid, the open ones all of one medium: then it meets neither solid nor a
    sealed liquid's surface there (sky may end it first). The swept box is b + t v, t in
    0..1; as in `hull_clear`, each side of a plane keeps only the t that can lie there.
    False when in doubt (scratch as `hull_clear`'s)."""
    node_plane, node_children, pnormal, pdist, contents = tree
    cap = min(stack_node.shape[0], stack_t.shape[0] // 2)
    cx = centre[0]
    cy = centre[1]
    cz = centre[2]
    sp = 0
    node = head
    t0 = 0.0
    t1 = 1.0
    medium = -1
    while True:
        empty = False
        while node >= 0:
            p = node_plane[node]
            nx = pnormal[p, 0]
            ny = pnormal[p, 1]
            nz = pnormal[p, 2]
            dc = nx * cx + ny * cy + nz * cz - pdist[p]
            r = _box_reach(nx, ny, nz, axes, half)
            dv = nx * vx + ny * vy + nz * vz
            lo = dc - r + min(t0 * dv, t1 * dv)
            hi = dc + r + max(t0 * dv, t1 * dv)
            if lo > margin:
                node = node_children[node, 0]
            elif hi < -margin:
                node = node_children[node, 1]
            else:
                # in front: dc + r + t dv >= -margin; behind: dc - r + t dv <= margin
                f0, f1, b0, b1 = _sides(t0, t1, dv, -margin - dc - r, dv, margin - dc + r)
                if b0 <= b1:
                    if sp >= cap:
                        return False
                    stack_node[sp] = node_children[node, 1]
                    stack_t[2 * sp] = b0
                    stack_t[2 * sp + 1] = b1
                    sp += 1
                if f0 > f1:
                    empty = True
                    break
                node = node_children[node, 0]
                t0 = f0
                t1 = f1
        if not empty:
            c = contents[-(node + 1)]
            if not of_solid:
                if c == SKY:
                    return False
            elif c == SOLID:
                return False
            elif c != SKY:
                sealed = 1 if c == SEALED_LIQUID else 0
                if medium < 0:
                    medium = sealed
                elif sealed != medium:
                    return False
        if sp == 0:
            return True
        sp -= 1
        node = stack_node[sp]
        t0 = stack_t[2 * sp]
        t1 = stack_t[2 * sp + 1]


@njit(cache=True, nogil=True)
def prism_node(tree, head, centre, axes, half, vx, vy, vz, margin):
    """`common_node` for the segments from the points b of an oriented box to b + v: the
    first node below `head` whose plane comes within `margin` of the box swept along v."""
    node_plane, node_children, pnormal, pdist, contents = tree
    node = head
    while node >= 0:
        p = node_plane[node]
        nx = pnormal[p, 0]
        ny = pnormal[p, 1]
        nz = pnormal[p, 2]
        dc = nx * centre[0] + ny * centre[1] + nz * centre[2] - pdist[p]
        r = _box_reach(nx, ny, nz, axes, half)
        dv = nx * vx + ny * vy + nz * vz
        if dc - r + min(0.0, dv) > margin:
            node = node_children[node, 0]
        elif dc + r + max(0.0, dv) < -margin:
            node = node_children[node, 1]
        else:
            return node
    return node



def leaf_boxes(tree: tuple, head: int) -> tuple:
    """Boxes (lo, hi: (nleaves, 3)) that hold each leaf reached from node `head`: on the way
    down, each child's box is the smallest that holds the part of its parent's box on the
    child's side of the node's plane (a hair larger, for rounding), so a leaf may be smaller
    than its box, never larger. Leaves not reached get an empty box (lo +inf, hi -inf).
    Numpy, one level of the tree at a time."""
    import numpy as np

    node_plane, node_children, pnormal, pdist, contents = tree
    lo = np.full((len(contents), 3), np.inf)
    hi = np.full((len(contents), 3), -np.inf)
    nodes = np.array([head], np.int64)
    blo = np.full((1, 3), -np.inf)
    bhi = np.full((1, 3), np.inf)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        while len(nodes):
            leaf = nodes < 0
            if leaf.any():
                ids = -(nodes[leaf] + 1)
                np.minimum.at(lo, ids, blo[leaf])
                np.maximum.at(hi, ids, bhi[leaf])
                nodes, blo, bhi = nodes[~leaf], blo[~leaf], bhi[~leaf]
                if not len(nodes):
                    break
            p = node_plane[nodes]
            parts = []
            for side, sign in ((0, 1.0), (1, -1.0)):
                # this side: m . x >= dd
                m = pnormal[p] * sign
                dd = pdist[p] * sign
                top = np.where(m == 0.0, 0.0, np.maximum(m * blo, m * bhi))
                clo = blo.copy()
                chi = bhi.copy()
                for e in range(3):
                    rest = top[:, (e + 1) % 3] + top[:, (e + 2) % 3]
                    lim = (dd - rest) / m[:, e]
                    pad = 1e-6 * (1.0 + np.abs(lim))
                    up = (m[:, e] > 0.0) & np.isfinite(lim)
                    down = (m[:, e] < 0.0) & np.isfinite(lim)
                    clo[up, e] = np.maximum(clo[up, e], lim[up] - pad[up])
                    chi[down, e] = np.minimum(chi[down, e], lim[down] + pad[down])
                parts.append((node_children[nodes, side].astype(np.int64), clo, chi))
            nodes = np.concatenate([q[0] for q in parts])
            blo = np.concatenate([q[1] for q in parts])
            bhi = np.concatenate([q[2] for q in parts])
    return lo, hi
