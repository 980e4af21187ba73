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

from numba import njit

from brushwork.formats.contents import SKY, SOLID

STACK_DEPTH = 256
SEALED_LIQUID = -100    # leaf contents code: liquid whose surface stops rays


@njit(cache=True, nogil=True)
def first_hit(tree, head, sx, sy, sz, ex, ey, ez, stack_node, stack_f):
    """Walk the segment start->end front to back.

    Returns (contents, fraction): the contents of the first solid or sky leaf the segment
    enters and the fraction along the segment where it enters it, or (0, 1.0) when the whole
    segment stays in open space or liquid. Passing into or out of a SEALED_LIQUID leaf
    counts as entering solid. `stack_node` (int32) and `stack_f` (float64,
    2 per entry) are scratch arrays of STACK_DEPTH entries that the caller owns.
    """
    node_plane, node_children, pnormal, pdist, contents = tree
    dx = ex - sx
    dy = ey - sy
    dz = ez - sz
    sp = 0
    node = head
    f1 = 0.0
    f2 = 1.0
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
                    stack_node[sp] = far
                    stack_f[2 * sp] = fm
                    stack_f[2 * sp + 1] = f2
                    sp += 1
                node = near
                f2 = fm
        c = contents[-(node + 1)]
        if c == SOLID or c == SKY:
            return c, f1
        sealed = 1 if c == SEALED_LIQUID else 0
        if medium < 0:
            medium = sealed
        elif sealed != medium:
            return SOLID, f1
        if sp == 0:
            return 0, 1.0
        sp -= 1
        node = stack_node[sp]
        f1 = stack_f[2 * sp]
        f2 = stack_f[2 * sp + 1]
