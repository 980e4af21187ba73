"""Ambient sound levels of the leaves: what Quake engines play where water or sky is near.

Each leaf of a BSP has four ambient levels (water, sky, slime, lava; 0-255). The engine
fades each sound toward its leaf's level as the player moves, so vis must fill them in, from
the faces that each leaf can see. As id's vis (and ericw-tools' after it) decides them: a
leaf's level of a kind is full (255) when any leaf in its PVS holds a face whose texture is of
that kind (`*water`, `*04water` and `*slime` sound as water, `sky*` as sky, `*lava` as lava),
and 0 otherwise. (Both tools work out a distance to the face, then overwrite it with a
constant before it is used, so the level does not fall off with distance; engines do that.)
"""

from __future__ import annotations

import numpy as np

from brushwork.formats.bspfile import Bsp
from brushwork.geometry.bsputil import decode_row

WATER, SKY, SLIME, LAVA = range(4)
KINDS = {"water": WATER, "sky": SKY, "slime": SLIME, "lava": LAVA}


def sound_kind(name: str) -> int:
    """The ambient sound a texture makes (-1: none). Slime sounds as water, as in Quake."""
    n = name.lower()
    if n.startswith("sky"):
        return SKY
    if n.startswith(("*water", "*04water", "*slime")):
        return WATER
    if n.startswith("*lava"):
        return LAVA
    return -1


def ambient_levels(bsp: Bsp, off: frozenset[str] = frozenset()) -> np.ndarray:
    """(leaves, 4) uint8 ambient levels from the level's PVS and faces; the kinds named in
    `off` ("water", "sky", "slime", "lava") stay 0. Leaf 0 and leaves past the vis leaves
    keep 0. The level's PVS must be in place."""
    out = np.zeros((len(bsp.leaves), 4), np.uint8)
    nvis = int(bsp.models[0]["visleafs"]) if len(bsp.models) else 0
    if nvis == 0:
        return out
    names = [t.name if t is not None else "" for t in bsp.textures]
    tex_kind = np.array([sound_kind(n) for n in names] + [-1], np.int64)
    for name in off:
        tex_kind[tex_kind == KINDS[name]] = -1
    mt = bsp.texinfo["miptex"][bsp.faces["texinfo"]].astype(np.int64) if len(bsp.faces) \
        else np.zeros(0, np.int64)
    face_kind = tex_kind[np.where((mt >= 0) & (mt < len(names)), mt, len(names))]
    # which kinds of face each vis leaf holds, as a bit row over the vis leaves per kind
    leaves = bsp.leaves[1:nvis + 1]
    first = leaves["firstmarksurface"].astype(np.int64)
    count = leaves["nummarksurfaces"].astype(np.int64)
    owner = np.repeat(np.arange(nvis), count)
    marks = bsp.marksurfaces.astype(np.int64)
    at = np.repeat(first - np.cumsum(count) + count, count) + np.arange(count.sum())
    inside = at < len(marks)           # a range past the end is cut short, as a slice is
    owner, fs = owner[inside], marks[at[inside]]
    keep = fs < len(face_kind)
    kinds = face_kind[fs[keep]]
    owner = owner[keep][kinds >= 0]
    kinds = kinds[kinds >= 0]
    holds = np.zeros((4, nvis), bool)
    holds[kinds, owner] = True
    if not holds.any():
        return out
    masks = np.packbits(holds, axis=1, bitorder="little")           # (4, row bytes)
    # a leaf hears a kind when its PVS row meets that kind's row; leaves with the same
    # offset share their row (a cluster's leaves, identical rows), so each is read once
    data = np.frombuffer(bsp.visibility, dtype=np.uint8)
    data.flags.writeable = False   # the signature decompress_row calls decode_row with
    offsets = leaves["visofs"].astype(np.int64)
    levels: dict[int, np.ndarray] = {}
    for i, ofs in enumerate(offsets.tolist()):
        level = levels.get(ofs)
        if level is None:
            row = np.zeros(masks.shape[1], np.uint8)
            if decode_row(data, ofs, row) < 0:
                row[:] = 0xFF          # no row: every leaf visible
            level = np.where((masks & row).any(axis=1), 255, 0).astype(np.uint8)
            levels[ofs] = level
        out[i + 1] = level
    return out
