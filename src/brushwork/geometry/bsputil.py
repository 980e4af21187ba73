"""Facts of a compiled level that every tool and the viewer must compute the same way.

Engines compute these from the file, so brushwork computes each in one place: which leaf holds
a point, how a leaf's row of the visibility lump decodes, a face's lightmap extents, and the
palette textures index into. Each has a plain Python form for tools and tests and, where a
kernel needs it, an `@njit` form that the Python one calls, so the two cannot drift apart.

Contract on bad data: these functions trust the indices of the file they are given (the
validator in `brushwork.geometry.check` rejects a bad file before any tool reads it). The one
exception is a PVS row, where a bad row is conservative rather than an error: a row that is
absent or runs off the end of the lump decodes as "every leaf visible", so a damaged
visibility lump can never hide something that could be seen.
"""

from __future__ import annotations

import os
from importlib import resources

import numpy as np

from brushwork.errors import BrushworkError, read_input
from brushwork.formats.bspfile import Bsp
from brushwork.jit import njit

SEGMENT_EPSILON = 0.01
LUXEL = 16.0  # texture units per lightmap sample
PALETTE_BYTES = 768  # 256 RGB colours


# Point in leaf --------------------------------------------------------------------------------
def tree_arrays(bsp: Bsp) -> tuple:
    """(node planes, node children, plane normals, plane dists, leaf contents) as numba wants."""
    return (np.ascontiguousarray(bsp.nodes["planenum"], dtype=np.int32),
            np.ascontiguousarray(bsp.nodes["children"], dtype=np.int32),
            np.ascontiguousarray(bsp.planes["normal"], dtype=np.float64),
            np.ascontiguousarray(bsp.planes["dist"], dtype=np.float64),
            np.ascontiguousarray(bsp.leaves["contents"], dtype=np.int32))


@njit(cache=True, nogil=True)
def leaf_at(tree, head, x, y, z):
    """The leaf index that contains the point, walking from node `head` of `tree_arrays`.

    A point on a plane goes to the front, as the engine sends it. A walk longer than the
    number of nodes can only be a cycle in a damaged tree; it ends in leaf 0 (solid)."""
    node_plane, node_children, pnormal, pdist, _contents = tree
    node = head
    steps = node_plane.shape[0]
    while node >= 0:
        if steps == 0:
            return 0
        steps -= 1
        p = node_plane[node]
        d = pnormal[p, 0] * x + pnormal[p, 1] * y + pnormal[p, 2] * z - pdist[p]
        node = node_children[node, 0] if d >= 0.0 else node_children[node, 1]
    return -(node + 1)


def point_leaf(bsp: Bsp, point, model: int = 0, tree: tuple | None = None) -> int:
    """The index (into bsp.leaves) of the leaf holding `point`; 0, the solid leaf, when the
    level has no nodes. Pass `tree` (from `tree_arrays`) when asking many times."""
    if len(bsp.nodes) == 0 or len(bsp.models) <= model:
        return 0
    tree = tree_arrays(bsp) if tree is None else tree
    x, y, z = (float(c) for c in point)
    return int(leaf_at(tree, int(bsp.models[model]["headnode"][0]), x, y, z))


def segment_leaves(bsp: Bsp, p1, p2, model: int = 0,
                   epsilon: float = SEGMENT_EPSILON) -> set[int]:
    """Every leaf the segment p1-p2 passes through or grazes (within `epsilon` of a plane
    both sides count), as indices into bsp.leaves. Tests check a PVS against these."""
    out: set[int] = set()
    planes = bsp.planes
    normals = planes["normal"].astype(np.float64)
    dists = planes["dist"].astype(np.float64)
    children = bsp.nodes["children"]
    planenums = bsp.nodes["planenum"]
    stack = [(int(bsp.models[model]["headnode"][0]), np.asarray(p1, np.float64),
              np.asarray(p2, np.float64))]
    while stack:
        node, a, b = stack.pop()
        if node < 0:
            out.add(-node - 1)
            continue
        pn = int(planenums[node])
        n, dist = normals[pn], dists[pn]
        da = float(a @ n) - dist
        db = float(b @ n) - dist
        front, back = int(children[node][0]), int(children[node][1])
        if da >= epsilon and db >= epsilon:
            stack.append((front, a, b))
        elif da < -epsilon and db < -epsilon:
            stack.append((back, a, b))
        elif abs(da - db) < 1e-12:
            stack.append((front, a, b))
            stack.append((back, a, b))
        else:
            # the part on each side, each reaching `epsilon` past the plane
            t_minus = (da + epsilon) / (da - db)   # where the distance is -epsilon
            t_plus = (da - epsilon) / (da - db)    # where it is +epsilon
            if da > db:
                pieces = ((front, 0.0, t_minus), (back, t_plus, 1.0))
            else:
                pieces = ((front, t_minus, 1.0), (back, 0.0, t_plus))
            for child, lo, hi in pieces:
                lo, hi = max(lo, 0.0), min(hi, 1.0)
                if lo <= hi:
                    stack.append((child, a + (b - a) * lo, a + (b - a) * hi))
    return out


# PVS rows -------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def decode_row(data, offset, out):
    """Expand the compressed row at `offset` of `data` (uint8) into `out` (uint8, one bit per
    vis leaf, least significant first; bit j is BSP leaf j + 1).

    A nonzero byte is eight leaves; a zero byte is followed by a count of zero bytes. Returns
    the position after the row, or -1 when `offset` is negative or the data ends inside the
    row; `out` then holds no meaning and the caller treats every leaf as visible.
    """
    n = out.shape[0]
    if offset < 0:
        return -1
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


def row_bytes(num_visleafs: int) -> int:
    """Bytes of one uncompressed PVS row."""
    return (num_visleafs + 7) // 8


def decompress_row(visibility: bytes, offset: int, num_visleafs: int) -> np.ndarray:
    """One leaf's PVS as booleans over the vis leaves (index j = BSP leaf j + 1).

    `offset` is the leaf's visofs. An offset of -1 (no vis data), an empty lump or a row that
    runs off the end of the lump gives every leaf visible (see the module's contract)."""
    out = np.zeros(row_bytes(num_visleafs), np.uint8)
    data = np.frombuffer(visibility, dtype=np.uint8)
    data.flags.writeable = False  # one kernel signature, whether the lump is bytes or not
    if decode_row(data, int(offset), out) < 0:
        return np.ones(num_visleafs, dtype=bool)
    return np.unpackbits(out, bitorder="little")[:num_visleafs].astype(bool)


# Lightmap extents -----------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def luxel_span(lo, hi, tol):
    """First and last luxel line a lightmap spanning texture coordinate lo..hi reaches:
    floor(lo / 16) and ceil(hi / 16), as engines compute a face's extents (the lightmap has
    last - first + 1 samples on that axis).

    With `tol` > 0 an end within `tol` texels of a luxel line counts as past it, for the bsp
    stage, which must allow for the engine summing in float32 and landing on the other side;
    an end exactly on a line stays (exact sums come out the same in float32).
    """
    flo = np.floor(lo / LUXEL)
    if lo != flo * LUXEL:
        flo = np.floor((lo - tol) / LUXEL)
    chi = np.ceil(hi / LUXEL)
    if hi != chi * LUXEL:
        chi = np.ceil((hi + tol) / LUXEL)
    return np.int64(flo), np.int64(chi)


@njit(cache=True, nogil=True)
def lightmap_extents(lo, hi, out_mins, out_extents):
    """Per face, from the (n, 2) least and greatest texture coordinates of its corners: the
    lightmap's origin in luxels (`out_mins`) and its extents (samples - 1, `out_extents`)."""
    for f in range(lo.shape[0]):
        for ax in range(2):
            a, b = luxel_span(lo[f, ax], hi[f, ax], 0.0)
            out_mins[f, ax] = a
            out_extents[f, ax] = b - a


# Palette --------------------------------------------------------------------------------------
def palette_colors(data: bytes, name: str | None = None) -> np.ndarray:
    """The 256 RGB colours of a palette (`palette.lmp`, or the one a WAD3 texture carries) as
    (256, 3) uint8; `name` is the file it came from."""
    if len(data) < PALETTE_BYTES:
        raise BrushworkError(f"a palette is 768 bytes of RGB; this one has {len(data)}", name)
    return np.frombuffer(data[:PALETTE_BYTES], dtype=np.uint8).reshape(256, 3).copy()


def load_palette(path: str | os.PathLike | None = None) -> np.ndarray:
    """The 256 RGB colours Quake textures index into: `path`, or the palette that ships."""
    if path is None:
        data = resources.files("brushwork").joinpath("data/palette.lmp").read_bytes()
        return palette_colors(data, "palette.lmp")
    return palette_colors(read_input(path, "palette"), os.fspath(path))


def ranges(first: np.ndarray, count: np.ndarray) -> np.ndarray:
    """Concatenation of arange(first[i], first[i] + count[i]) for all i, without a loop."""
    first = np.asarray(first, dtype=np.int64)
    count = np.asarray(count, dtype=np.int64)
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    starts = np.cumsum(count) - count
    return np.repeat(first - starts, count) + np.arange(total, dtype=np.int64)
