"""The light stage's view of a level's faces: geometry, sample grids and what each face sees.

Three explicit steps, each a function from plain data to a typed record of arrays:

- `face_geometry(bsp, tree)`: every face's plane (facing out), centroid, area, lightmap
  extents and texture-to-world map, and whether it gets a lightmap (`FaceGeometry`);
- `sample_grid(geo, tree, head, oversample, planes)`: the luxels of the lightmapped faces,
  one per 16 texture units, each a world point one unit in front of its face, placed as the
  reference places them (`Samples`);
- `face_visibility(bsp, samples, tree, head)`: the leaves each face's luxels can see through
  the PVS, so a pass considers only the lights a face may see (`Visibility`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from brushwork.formats.bspfile import Bsp
from brushwork.formats.contents import LAVA, SLIME, TEX_SPECIAL, WATER
from brushwork.geometry.bsputil import decode_row
from brushwork.geometry.raytrace import SEALED_LIQUID
from brushwork.light import kernels as K

NO_LIGHTMAP_TEXTURES = ("trigger", "skip")   # textures that never get a lightmap


@dataclass
class FaceGeometry:
    """Per face of the level (index = face number)."""

    normal: np.ndarray        # (nf, 3) facing out of the solid
    dist: np.ndarray          # (nf,)
    centroid: np.ndarray      # (nf, 3)
    area: np.ndarray          # (nf,)
    texmins: np.ndarray       # (nf, 2) int: first luxel along s and t
    extents: np.ndarray       # (nf, 2) int: luxels along s and t, less one
    mid: np.ndarray           # (nf, 2) texture coordinates of the centroid
    inv: np.ndarray           # (nf, 3, 3) (s, t, plane distance) -> world
    valid: np.ndarray         # (nf,) 0 no lightmap (special), 2 unusable mapping, 1 ok
    lightmapped: np.ndarray   # (nf,) bool: gets a lightmap
    model: np.ndarray         # (nf,) int: the model that holds the face
    tex_vecs: np.ndarray      # (ntexinfo, 2, 4)
    f_texinfo: np.ndarray
    f_firstedge: np.ndarray
    f_numedges: np.ndarray
    surfedges: np.ndarray
    edge_v: np.ndarray
    verts: np.ndarray


@dataclass
class Samples:
    """The luxels of the lightmapped faces, face by face (group j is face `faces[j]`)."""

    faces: np.ndarray         # (ng,) face numbers
    lfirst: np.ndarray        # (ng,) first luxel of each face
    lcount: np.ndarray        # (ng,)
    lpos: np.ndarray          # (nlux, 3) luxel points, one unit off the face
    inside: np.ndarray        # (nlux,) 1 where the luxel's centre lies on the face
    buried: np.ndarray        # (nlux,) 1 where no good sample point was found
    oversample: int
    sfirst: np.ndarray        # the same for the samples (oversample^2 per luxel)
    scount: np.ndarray
    spos: np.ndarray
    bmin: np.ndarray          # (ng, 3) padded box of each face's luxels
    bmax: np.ndarray
    normal: np.ndarray        # (ng, 3) each face's normal
    dist: np.ndarray          # (ng,)

    @property
    def nlux(self) -> int:
        return len(self.lpos)


@dataclass
class Visibility:
    """Which leaves each face's luxels can see (bit per leaf), from the PVS."""

    has_vis: bool
    nvis: int
    bits: np.ndarray          # (ng, bytes) uint8
    sees_all: np.ndarray      # (ng,) uint8: 1 when the face considers every light
    liquid_leaf: np.ndarray   # (nleaves,) bool
    luxel_leaf: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def _c(a, dtype) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=dtype)


PART_WORK = 8000   # units of work below which a thread of its own costs more than it saves


def _part_count(n: int, total: int, threads: int) -> int:
    """How many runs `n` items of `total` work are split into."""
    return max(1, min(threads, n, total // PART_WORK))


def split_by_weight(weights: np.ndarray, threads: int) -> list[slice]:
    """At most `threads` runs of the items, about equal in total weight (one run when the
    work is small: a thread costs more than it saves)."""
    n = len(weights)
    total = int(weights.sum()) if n else 0
    parts = _part_count(n, total, threads)
    if parts == 1:
        return [slice(0, n)]
    cuts = np.searchsorted(np.cumsum(weights), total * np.arange(1, parts) / parts)
    edges = [0, *sorted(set(int(c) + 1 for c in cuts if 0 <= c < n - 1)), n]
    return [slice(a, b) for a, b in zip(edges, edges[1:]) if b > a]


def run_in_threads(call, parts: list[slice]) -> None:
    """`call(part)` for each part: the kernels release the interpreter, so the parts after
    the first run in threads of their own beside this one (each writes only its own
    items' outputs: the same bytes at any thread count)."""
    if len(parts) == 1:
        call(parts[0])
        return
    import threading

    errors: list[BaseException] = []

    def guarded(part: slice) -> None:
        try:
            call(part)
        except BaseException as exc:   # raised again in the calling thread
            errors.append(exc)

    others = [threading.Thread(target=guarded, args=(p,)) for p in parts[1:]]
    for t in others:
        t.start()
    guarded(parts[0])
    for t in others:
        t.join()
    if errors:
        raise errors[0]


def face_geometry(bsp: Bsp, tree: tuple, names: list[str]) -> FaceGeometry:
    """Every face's geometry and whether it gets a lightmap: not a special texture, not
    `trigger` or `skip` (as the reference leaves them), a usable texture mapping, three
    edges or more."""
    fa = bsp.faces
    nf = len(fa)
    g = FaceGeometry(
        normal=np.zeros((nf, 3)), dist=np.zeros(nf), centroid=np.zeros((nf, 3)),
        area=np.zeros(nf), texmins=np.zeros((nf, 2), np.int64),
        extents=np.zeros((nf, 2), np.int64), mid=np.zeros((nf, 2)), inv=np.zeros((nf, 3, 3)),
        valid=np.zeros(nf, np.int32), lightmapped=np.zeros(nf, bool),
        model=np.zeros(nf, np.int64),
        tex_vecs=_c(bsp.texinfo["vecs"], np.float64), f_texinfo=_c(fa["texinfo"], np.int64),
        f_firstedge=_c(fa["firstedge"], np.int64), f_numedges=_c(fa["numedges"], np.int64),
        surfedges=_c(bsp.surfedges, np.int64), edge_v=_c(bsp.edges["v"], np.int64),
        verts=_c(bsp.vertices["point"], np.float64))
    if nf:
        K.face_geometry(_c(fa["planenum"], np.int64), _c(fa["side"], np.int64),
                        g.f_firstedge, g.f_numedges, g.f_texinfo, g.surfedges, g.edge_v,
                        g.verts, tree[2], tree[3], g.tex_vecs,
                        _c(bsp.texinfo["flags"], np.int64), TEX_SPECIAL, g.normal, g.dist,
                        g.centroid, g.area, g.texmins, g.extents, g.mid, g.inv, g.valid)
    for i, m in enumerate(bsp.models):
        g.model[int(m["firstface"]):int(m["firstface"]) + int(m["numfaces"])] = i
    mt = bsp.texinfo["miptex"][g.f_texinfo] if nf else np.zeros(0, np.int64)
    unlit_tex = np.array([n.lower() in NO_LIGHTMAP_TEXTURES for n in names] + [False], bool)
    no_map = unlit_tex[np.where((mt >= 0) & (mt < len(names)), mt, len(names))]
    g.lightmapped = (g.valid == 1) & (g.f_numedges >= 3) & ~no_map
    return g


def texture_names(bsp: Bsp) -> list[str]:
    return [t.name if t is not None else "" for t in bsp.textures]


def shared_edges(geo: FaceGeometry, planes: np.ndarray) -> np.ndarray:
    """Per surfedge: 1 where another face on the same plane (and side) has the same edge."""
    out = np.zeros(len(geo.surfedges), np.uint8)
    n = geo.f_numedges
    if not len(geo.surfedges) or not int(n.sum()):
        return out
    # every face's surfedges, in face order: (plane, side, lower vertex, higher vertex)
    face = np.repeat(np.arange(len(n)), n)
    se = np.repeat(geo.f_firstedge - (np.cumsum(n) - n), n) + np.arange(int(n.sum()))
    ends = geo.edge_v[np.abs(geo.surfedges[se])]
    cols = [planes[face, 0].astype(np.int64), planes[face, 1].astype(np.int64),
            np.minimum(ends[:, 0], ends[:, 1]), np.maximum(ends[:, 0], ends[:, 1])]
    radix = [int(c.max()) + 1 for c in cols]
    if radix[0] * radix[1] * radix[2] * radix[3] < 2 ** 63:   # one number per key: faster
        key = ((cols[0] * radix[1] + cols[1]) * radix[2] + cols[2]) * radix[3] + cols[3]
        # the keys in order (a stable sort of integers is a radix sort); a run of two or
        # more is an edge that faces share
        order = np.argsort(key, kind="stable")
        run = key[order]
        twice = np.zeros(len(run), bool)
        same = run[1:] == run[:-1]
        twice[1:] |= same
        twice[:-1] |= same
        out[se[order[twice]]] = 1
        return out
    key = np.stack(cols, axis=1)
    _, inverse, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    out[se[count[inverse.ravel()] > 1]] = 1
    return out


def sample_grid(geo: FaceGeometry, tree: tuple, head: int, oversample: int,
                planes: np.ndarray, threads: int = 1) -> Samples:
    """Luxel (and, with oversampling, sample) points of every lightmapped face, the faces
    shared among `threads` threads."""
    faces = np.flatnonzero(geo.lightmapped).astype(np.int64)
    ex = geo.extents[faces]
    lcount = ((ex[:, 0] + 1) * (ex[:, 1] + 1)).astype(np.int64)
    lfirst = np.concatenate([[0], np.cumsum(lcount)[:-1]]).astype(np.int64) \
        if len(faces) else np.zeros(0, np.int64)
    nlux = int(lcount.sum())
    lpos = np.zeros((nlux, 3))
    buried = np.zeros(nlux, np.uint8)
    shared = shared_edges(geo, planes)
    parts = split_by_weight(lcount * oversample * oversample, threads)
    inside = np.zeros(nlux, np.uint8)

    def luxels(p: slice) -> None:
        K.place_samples(faces[p], lfirst[p], geo.texmins, geo.extents, geo.inv, geo.dist,
                        geo.tex_vecs, geo.f_texinfo, geo.f_firstedge, geo.f_numedges,
                        geo.surfedges, geo.edge_v, geo.verts, shared, 1, tree, head, lpos,
                        buried)
        K.inside_face(faces[p], lfirst[p], geo.texmins, geo.extents, geo.f_firstedge,
                      geo.f_numedges, geo.f_texinfo, geo.surfedges, geo.edge_v, geo.verts,
                      geo.tex_vecs, inside)

    run_in_threads(luxels, parts)
    if oversample > 1:
        scount = lcount * oversample * oversample
        sfirst = lfirst * oversample * oversample
        spos = np.zeros((int(scount.sum()), 3))
        unused = np.zeros(len(spos), np.uint8)
        run_in_threads(lambda p: K.place_samples(
            faces[p], sfirst[p], geo.texmins, geo.extents, geo.inv, geo.dist, geo.tex_vecs,
            geo.f_texinfo, geo.f_firstedge, geo.f_numedges, geo.surfedges, geo.edge_v,
            geo.verts, shared, oversample, tree, head, spos, unused), parts)
    else:
        scount, sfirst, spos = lcount, lfirst, lpos
    if nlux:
        # column by column (reduceat down rows of three is some twice slower)
        bmin = np.stack([np.minimum.reduceat(lpos[:, c], lfirst) for c in range(3)], 1) - 8.0
        bmax = np.stack([np.maximum.reduceat(lpos[:, c], lfirst) for c in range(3)], 1) + 8.0
    else:
        bmin = bmax = np.zeros((len(faces), 3))
    return Samples(faces=faces, lfirst=lfirst, lcount=lcount, lpos=lpos, inside=inside,
                   buried=buried,
                   oversample=oversample, sfirst=sfirst, scount=scount, spos=spos,
                   bmin=bmin, bmax=bmax, normal=_c(geo.normal[faces], np.float64),
                   dist=_c(geo.dist[faces], np.float64))


def face_visibility(bsp: Bsp, sm: Samples, tree: tuple, head: int,
                    threads: int = 1) -> Visibility:
    """The PVS of each face (the union of its luxels' leaves' rows). Faces in liquid see
    every light: the PVS does not look through a liquid surface, light does."""
    liquid_leaf = np.isin(bsp.leaves["contents"], (WATER, SLIME, LAVA))
    nvis = int(bsp.models[0]["visleafs"]) if len(bsp.models) else 0
    ng = len(sm.faces)
    if not (bsp.visibility and nvis > 0 and ng):
        return Visibility(False, nvis, np.zeros((max(ng, 1), 1), np.uint8),
                          np.ones(max(ng, 1), np.uint8), liquid_leaf)
    sleaf = np.zeros(sm.nlux, np.int64)
    bits = np.zeros((ng, (len(bsp.leaves) + 8) // 8), np.uint8)
    sees_all = np.zeros(ng, np.uint8)
    vis = np.frombuffer(bsp.visibility, np.uint8)
    visofs = _c(bsp.leaves["visofs"], np.int64)

    def faces(p: slice) -> None:
        # a run of faces: their luxels' leaves, then their rows
        K.face_leaves(sm.lpos, sm.lfirst[p], sm.lcount[p], tree, head, sleaf)
        K.face_visibility(sm.lfirst[p], sm.lcount[p], sleaf, vis, visofs, nvis, bits[p],
                          sees_all[p])

    run_in_threads(faces, split_by_weight(sm.lcount, threads))
    liquid = liquid_leaf[sleaf].astype(np.uint8)
    if len(liquid):
        sees_all |= np.maximum.reduceat(liquid, sm.lfirst)
    return Visibility(True, nvis, bits, sees_all, liquid_leaf, sleaf)


PVS_BYTES = 1 << 25     # leaf_pvs is left out (every leaf seen) past this size


def leaf_pvs(bsp: Bsp, nvis: int) -> np.ndarray:
    """Every vis leaf's decoded PVS row (row l for leaf l, bit k for leaf k + 1; row 0
    unused), for the per-sample test of `kernels.gather`; a row that does not decode sees
    everything. Empty (no test) for a level without vis or past PVS_BYTES."""
    rowbytes = (nvis + 7) // 8
    if not bsp.visibility or nvis <= 0 or (nvis + 1) * rowbytes > PVS_BYTES:
        return np.zeros((0, 0), np.uint8)
    data = np.frombuffer(bsp.visibility, np.uint8)
    visofs = bsp.leaves["visofs"].astype(np.int64)
    rows = np.zeros((nvis + 1, rowbytes), np.uint8)
    for leaf in range(1, min(nvis + 1, len(visofs))):
        if decode_row(data, int(visofs[leaf]), rows[leaf]) < 0:
            rows[leaf] = 0xFF
    rows[len(visofs):] = 0xFF
    return rows


def sealed_liquids(bsp: Bsp, names: list[str]) -> np.ndarray:
    """Liquid leaves whose faces include one of a texture without a name and none of a
    liquid (`*`) texture: the reference's light tool knows liquids by their texture names,
    and takes a surface whose texture it cannot name (a level compiled without its wads)
    for a wall. Rays do not cross into or out of
    these leaves, so such a level lights as it does there."""
    out = np.zeros(len(bsp.leaves), bool)
    liquid = np.isin(bsp.leaves["contents"], (WATER, SLIME, LAVA))
    if not liquid.any():
        return out
    star = np.array([n.startswith("*") for n in names] + [False], bool)
    mt = bsp.texinfo["miptex"][bsp.faces["texinfo"]] if len(bsp.faces) else np.zeros(0, int)
    face_star = star[np.where((mt >= 0) & (mt < len(names)), mt, len(names))]
    for leaf in np.flatnonzero(liquid):
        first = int(bsp.leaves[leaf]["firstmarksurface"])
        count = int(bsp.leaves[leaf]["nummarksurfaces"])
        fs = bsp.marksurfaces[first:first + count].astype(np.int64)
        fs = fs[fs < len(face_star)]
        if len(fs) and not face_star[fs].any() and not all(names[m] for m in mt[fs]
                                                            if 0 <= m < len(names)):
            out[leaf] = True
    return out


def ray_contents(bsp: Bsp, sealed: np.ndarray) -> np.ndarray:
    """Leaf contents as the ray tracer reads them: sealed liquid leaves get their own code."""
    contents = _c(bsp.leaves["contents"], np.int32).copy()
    contents[sealed] = SEALED_LIQUID
    return contents

