"""The light stage: lightmaps from light entities, the sun, glowing textures and bounced light.

`light_bsp(LEVEL.bsp)` computes one sample per 16 texture units over every face (as engines
size lightmaps), gathers what every light that can reach it adds (a ray through the BSP tree
for each), bounces the result, and writes the 8-bit lighting lump into the BSP and the colour
one into LEVEL.lit (QLIT version 1).

The keys mean what ericw-tools' light gives them (see `brushwork.light.lights` for the list),
and the output follows its conventions, so a level lit by either looks the same: light units
times worldspawn `_range` (0.5), `_gamma`, each colour clamped to 255 with its hue kept, the
8-bit map the brightest channel, a style stored only where it reaches 1. What is drawn from
the reference on purpose (and where brushwork offers its own way):

- bounced light: every face that receives light passes half of its mean light on from one
  point above its centre, falling off with the square of the distance past 128 units (the
  reference's bounce). `--radiosity` takes patch radiosity instead: 64-unit patches that pass
  on their light times their texture's colour, with the physical 1/(pi d^2) falloff.
- glowing textures (a lights file): each face with such a texture holds one point light per
  128-unit piece, two units off the face, of the file's intensity (the reference's
  `-radlights`, and what `_surface` light entities do). `--glow area` makes them area
  emitters instead, whose brightness is the physical radiance of the texture.

Shadows come from rays through the BSP tree (brushwork.geometry.raytrace) and the trees of
brush models with `_shadow`; the PVS, when the level has one, decides which lights a face
considers. Where one walk of the tree shows that nothing can stand between a light and any
of a face's samples, or that solid stands across all of those rays, it answers them all, as
the rays one by one would (light.kernels.gather).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from brushwork.cluster import add_argument as add_cluster_argument
from brushwork.cluster import parse_address
from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import Bsp, encode_bsp, replace_together, unparse_entities
from brushwork.formats.contents import SOLID
from brushwork.formats.litfile import encode_lit
from brushwork.formats.radfile import GlowTexture, lights_for_level
from brushwork.geometry.bsputil import load_palette, palette_colors, tree_arrays
from brushwork.geometry.check import Part, distinct, load_checked
from brushwork.light import kernels as K
from brushwork.light import tasks as T
from brushwork.light.lights import (
    MAX_BOUNCES,
    LevelLights,
    Light,
    SurfaceTemplate,
    first_color,
    light_table,
    nudge_out_of_walls,
    number,
    parse_lights,
    sky_edges,
    sun_grid,
    sun_reach,
    sun_table,
    sunless_faces,
    surface_lights,
)
from brushwork.light.phong import point_normals, smoothing
from brushwork.light.surfaces import (
    FaceGeometry,
    Samples,
    Visibility,
    face_geometry,
    face_visibility,
    leaf_pvs,
    ray_contents,
    run_in_threads,
    sample_grid,
    sealed_liquids,
    split_by_weight,
    texture_names,
)
from brushwork.progress import Reporter, Summary

MAX_STYLES = 4
GATE = 0.1            # light units below which a light's share at a sample is not traced
GLOW_GATE = 0.1
BOUNCE_GATE = 0.1
GLOW_BLOCK = 2        # area glow: patches of 2 x 2 luxels (32 units)
BOUNCE_BLOCK = 4      # --radiosity: patches of 4 x 4 luxels (64 units)
BOUNCE_GREY = 127.0 / 255.0   # the reference's bounce: the share of light a face passes on
DIRT_ANGLE_STEPS = 16
DIRT_ELEVATION_STEPS = 3
CHUNKS = 24           # progress-bar steps per pass
HITS_BYTES = 1 << 24  # a light list's (face, light) bits: at most this many bytes per block
LIST_BLOCKS = 16      # blocks of faces the light lists are made in (the threads share them)
# the kernels a level calls, in the order of their first call: the command line loads them
# while the level is read (kernelload.load_in_background; one a level does not call costs
# some 3 ms, one called before it is loaded has numba type its arguments in Python)
KERNEL_ORDER = ("lightmap_extents", "decode_row", "face_geometry", "place_samples",
                "inside_face", "face_leaves", "face_visibility", "light_lists_pvs",
                "hits_to_lists", "gather", "bin_cells", "gather_sun", "light_at_points",
                "flood_fill", "face_brightness", "pack_lightmaps")


@dataclass
class LightResult:
    """What the stage did, for the command line, the window and tests."""

    bsp_path: Path
    lit_path: Path
    faces: int
    lit_faces: int
    luxels: int
    rays: int
    lights: int
    glow_patches: int
    bounce_patches: int
    bounces: int
    pass_times: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    summary: Summary = field(default_factory=lambda: Summary("light"))


@dataclass
class ModelKeys:
    """Keys of brush-model entities, per model number."""

    minlight: np.ndarray          # (nmodels,) -1 where the model has no `_minlight`
    minlight_color: np.ndarray    # (nmodels, 3)
    shadow: np.ndarray            # (nmodels,) bool: casts shadows (`_shadow 1`)
    shadowself: np.ndarray        # (nmodels,) bool: shadows itself
    nodirt: np.ndarray            # (nmodels,) bool: `_dirt -1`
    nobounce: np.ndarray          # (nmodels,) bool: `_bounce -1`
    autominlight: np.ndarray      # (nmodels,) 0 buried luxels only, 1 all, -1 none


def model_keys(bsp: Bsp, ents: list[dict[str, str]]) -> ModelKeys:
    """The light keys of the brush-model entities (`"model" "*N"`)."""
    n = len(bsp.models)
    mk = ModelKeys(np.full(n, -1.0), np.ones((n, 3)), np.zeros(n, bool), np.zeros(n, bool),
                   np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, np.int64))
    for ent in ents:
        m = ent.get("model", "")
        if not m.startswith("*") or not m[1:].isdigit() or not 0 < int(m[1:]) < n:
            continue
        i = int(m[1:])
        if number(ent, "_minlight", -1.0) >= 0:
            mk.minlight[i] = number(ent, "_minlight", 0.0)
        c = first_color(ent, "_minlight_color", "_mincolor")
        if c is not None:
            mk.minlight_color[i] = c
        mk.shadow[i] = number(ent, "_shadow", 0) == 1
        mk.shadowself[i] = mk.shadow[i] or number(ent, ("_shadowself", "_selfshadow"), 0) == 1
        mk.nodirt[i] = number(ent, "_dirt", 0) == -1
        mk.nobounce[i] = number(ent, "_bounce", 0) == -1
        mk.autominlight[i] = int(number(ent, "_autominlight", 0))
    return mk


def solid_casters(names: list[str], miptex: np.ndarray, fmodel: np.ndarray,
                  shadow: np.ndarray) -> np.ndarray:
    """The faces (texture numbers `miptex`, models `fmodel`) that the reference's rays stop
    at as solid, the only ones its bounce passes light on from: the world's and `_shadow`
    models' faces, but fences (`{`), `skip` and the world's liquids (`*`). A door or a lift
    (a model without `_shadow`) bounces nothing, whatever it receives."""
    tex = np.array([n.lower() for n in names] + [""])
    ftex = tex[np.where((miptex >= 0) & (miptex < len(names)), miptex, len(names))]
    world = fmodel == 0
    return ((world | shadow[fmodel]) & ~np.char.startswith(ftex, "{") & (ftex != "skip")
            & ~(world & np.char.startswith(ftex, "*")))


# Textures --------------------------------------------------------------------------------------
def texture_colors(bsp: Bsp) -> np.ndarray:
    """Average colour (0-1) of every texture: what a surface reflects when light bounces."""
    pal = load_palette() / 255.0
    out = np.full((max(len(bsp.textures), 1), 3), 0.5)
    for i, tex in enumerate(bsp.textures):
        if tex is None or not tex.mips or not tex.mips[0]:
            continue
        p = pal if tex.palette is None else \
            palette_colors(tex.palette) / 255.0
        idx = np.frombuffer(tex.mips[0], np.uint8)
        out[i] = p[idx].mean(axis=0)
    return out


def dirt_vectors(angle: float) -> np.ndarray:
    """Directions of the ambient-occlusion rays in tangent space (z along the normal): 16
    yaws by 3 rings of elevation spread over the `_dirtangle` cone."""
    step = math.radians(angle / DIRT_ELEVATION_STEPS)
    out = []
    for i in range(DIRT_ANGLE_STEPS):
        a = math.radians(360.0 / DIRT_ANGLE_STEPS) * i
        for k in range(DIRT_ELEVATION_STEPS):
            e = step * (k + 0.5)
            out.append((math.sin(e) * math.cos(a), math.sin(e) * math.sin(a), math.cos(e)))
    return np.array(out)


# The stage -------------------------------------------------------------------------------------
def _csr_lists(kernel, args: tuple, ng: int, seq: np.ndarray, plain: np.ndarray,
               threads: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run a list kernel into CSR (start, count, items): one test of each (face, light),
    kept as bits (light.kernels.hits_to_lists), on blocks of faces in `threads` threads."""
    count = np.zeros(ng, np.int64)
    width = max((len(seq) + 7) // 8, 1)
    block = max(1, min(HITS_BYTES // width, -(-ng // LIST_BLOCKS)))

    def one(lo: int) -> np.ndarray:
        hi = min(lo + block, ng)
        hits = np.zeros((hi - lo, width), np.uint8)
        kernel(*args, lo, hits, count)
        n = count[lo:hi]
        idx = np.zeros(int(n.sum()), np.int64)
        K.hits_to_lists(hits, seq, plain[lo:hi], (np.cumsum(n) - n).astype(np.int64), idx)
        return idx

    blocks = range(0, ng, block)
    if threads > 1 and len(blocks) > 1:
        with ThreadPoolExecutor(min(threads, len(blocks))) as pool:
            parts = list(pool.map(one, blocks))
    else:
        parts = [one(lo) for lo in blocks]
    start = (np.cumsum(count) - count).astype(np.int64)
    return start, count, np.concatenate(parts) if parts else np.zeros(0, np.int64)


class _Lighter:
    """The passes over one level: each takes the records built before it (faces, samples,
    visibility) and a light table, and adds into an output array it is given."""

    def __init__(self, bsp: Bsp, tree: tuple, geo: FaceGeometry, sm: Samples,
                 vis: Visibility, shadow_heads: np.ndarray, self_head: np.ndarray,
                 reporter: Reporter, threads: int = 1) -> None:
        self.bsp = bsp
        self.tree = tree
        self.head = int(bsp.models[0]["headnode"][0]) if len(bsp.models) else 0
        self.geo = geo
        self.sm = sm
        self.vis = vis
        self.shadow_heads = shadow_heads
        self.self_head = self_head
        self.reporter = reporter
        self.threads = threads
        self.rays = 0
        self.rng = np.random.default_rng(1)
        self.remote = None   # a light.tasks.RemoteLight when the passes run on a cluster
        # each sample's and luxel's normal: the face's, or smoothed (light.phong)
        self.snormal = self.lnormal = self.dirt_normal = np.zeros((0, 3))
        self.smooth = None
        self.curved = np.zeros(len(sm.faces), np.uint8)   # groups of smoothed faces
        self.pvs = None      # surfaces.leaf_pvs, decoded at its first use
        if len(bsp.models):
            m0 = bsp.models[0]
            size = np.asarray(m0["maxs"], float) - np.asarray(m0["mins"], float)
            self.skydist = float(np.linalg.norm(size)) * 2 + 1024.0
        else:
            self.skydist = 65536.0

    def leaf_of(self, points: np.ndarray, first: np.ndarray | None = None,
                count: np.ndarray | None = None) -> np.ndarray:
        """The leaf of each point; `first`, `count`: runs of nearby points (a face's
        samples), whose walks share their way down (kernels.face_leaves)."""
        out = np.zeros(len(points), np.int64)
        if len(points):
            if first is None:
                first = np.arange(len(points), dtype=np.int64)
                count = np.ones(len(points), np.int64)
            K.face_leaves(np.ascontiguousarray(points, dtype=np.float64), first, count,
                          self.tree, self.head, out)
        return out

    def table(self, lights: list[Light], slot_of: dict[int, int], gate: float) -> np.ndarray:
        L = light_table(lights, slot_of, gate)
        if len(L):
            L[:, K.L_LEAF] = self.leaf_of(L[:, 0:3])
        return L

    def light_lists(self, L: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSR lists (start, count, light indices) of the lights that may reach each face."""
        sm, vis = self.sm, self.vis
        ng = len(sm.faces)
        if len(L) == 0 or ng == 0:
            return np.zeros(ng, np.int64), np.zeros(ng, np.int64), np.zeros(0, np.int64)
        if vis.has_vis:
            leaf = L[:, K.L_LEAF].astype(np.int64)
            # lights in liquid are seen past the PVS, as faces in liquid see past it
            inside = (leaf > 0) & (leaf <= vis.nvis) & ~vis.liquid_leaf[leaf]
            always = np.flatnonzero(~inside).astype(np.int64)
            sel = np.flatnonzero(inside)
            items = sel[np.argsort(leaf[sel], kind="stable")].astype(np.int64)
            leaf_start = np.searchsorted(leaf[items], np.arange(vis.nvis + 2)).astype(np.int64)
            args = (sm.bmin, sm.bmax, sm.normal, sm.dist, vis.bits, vis.sees_all, vis.nvis, L,
                    leaf_start, items, always)
            return _csr_lists(K.light_lists_pvs, args, ng, np.concatenate([always, items]),
                              vis.sees_all, self.threads)
        pos = L[:, 0:3]
        rmax = float(min(L[:, K.L_FADEDIST].max(), 1e7))
        lo = pos.min(axis=0) - 1.0
        span = float((pos.max(axis=0) + 1.0 - lo).max())
        # cubes about half the longest reach, at most 64 a side
        csize = max(rmax / 2.0, span / 64.0, 32.0)
        dims = np.maximum(np.ceil((pos.max(axis=0) + 1.0 - lo) / csize).astype(np.int64), 1)
        cell = np.minimum(((pos - lo) / csize).astype(np.int64), dims - 1)
        cid = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
        items = np.argsort(cid, kind="stable").astype(np.int64)
        cell_start = np.searchsorted(cid[items], np.arange(int(dims.prod()) + 1)).astype(np.int64)
        args = (sm.bmin, sm.bmax, sm.normal, sm.dist, vis.bits, vis.sees_all, vis.nvis, L, lo,
                csize, dims, cell_start, items, rmax)
        return _csr_lists(K.light_lists, args, ng, items, np.zeros(ng, np.uint8),
                          self.threads)

    def _parts(self, work: np.ndarray, nchunks: int = CHUNKS) -> list[np.ndarray]:
        order = np.flatnonzero(work > 0)
        # heaviest first in shuffled chunks: both threads get a mix of big and small faces
        self.rng.shuffle(order)
        nchunks = max(1, min(nchunks, len(order)))
        return [np.ascontiguousarray(p, dtype=np.int64)
                for p in np.array_split(order, nchunks)] if len(order) else []

    def run(self, step: str, kernel, work: np.ndarray, first: np.ndarray, count: np.ndarray,
            args: list) -> None:
        """A per-face kernel over the groups with work, in chunks, here or on the cluster;
        `args` name each argument's role (light.tasks)."""
        if self.remote is not None:
            self.remote.run(self.reporter, step, kernel, self._parts(work, self.remote.chunks),
                            first, count, args)
            return
        # the kernels release the interpreter: chunks run in threads, each writing only its
        # own groups' samples, so the bytes are the same at any thread count
        parts = self._parts(work)
        self.reporter.begin(step, total=len(parts))
        pool = ThreadPoolExecutor(self.threads) if self.threads > 1 and len(parts) > 1 else None
        try:
            if pool is None:
                for part in parts:
                    kernel(*T.local_args(part, first, count, args))
                    self.reporter.advance(1)
            else:
                for done in [pool.submit(kernel, *T.local_args(part, first, count, args))
                             for part in parts]:
                    done.result()
                    self.reporter.advance(1)
        finally:
            if pool is not None:
                pool.shutdown(cancel_futures=True)
            self.reporter.end()

    def leaf_pvs(self) -> np.ndarray:
        """Every leaf's PVS row (surfaces.leaf_pvs), decoded at the first use: the bounce
        gather and the sun's reach both read it, and a level lit without either never
        decodes it."""
        if self.pvs is None:
            self.pvs = leaf_pvs(self.bsp, self.vis.nvis)
        return self.pvs

    def gather(self, step: str, L: np.ndarray, first: np.ndarray, count: np.ndarray,
               pos: np.ndarray, normals: np.ndarray, out: np.ndarray, mode: int, gate: float,
               occlusion: np.ndarray, luxel_pvs: bool = False) -> None:
        """Every light of L at the points `pos` (whose normals are `normals`); `luxel_pvs`
        (pos being the luxels) also tests each luxel's own PVS row before a ray, which pays
        for the rows' decoding where lights are many (bounce emitters)."""
        start, lcount, idx = self.light_lists(L)
        rays = np.zeros(len(self.sm.faces), np.int64)
        s_leaf, pvs = np.zeros(0, np.int64), np.zeros((0, 0), np.uint8)
        if luxel_pvs and self.vis.has_vis and len(L):
            if len(self.leaf_pvs()):
                s_leaf, pvs = self.vis.luxel_leaf, self.leaf_pvs()
        self.run(step, K.gather, lcount * count if len(L) else lcount, first, count,
                 [T.ORDER, T.FIRST, T.COUNT, T.sample(normals), T.sample(pos), T.group(start),
                  T.group(lcount), T.same(idx), T.same(L),
                  T.same(self.tree), T.same(self.head), T.same(self.shadow_heads),
                  T.group(self.self_head), T.group(self.twosided), T.same(mode),
                  T.same(gate), T.sample(occlusion), T.sample(s_leaf), T.same(pvs),
                  T.out_slots(out), T.rays(rays)])
        self.rays += int(rays.sum())

    def gather_sun(self, step: str, suns: np.ndarray, out: np.ndarray, occlusion: np.ndarray,
                   dirt_scale: float, dirt_gain: float) -> None:
        sm = self.sm
        rays = np.zeros(len(sm.faces), np.int64)
        work = sm.scount
        leaf = np.zeros(0, np.int64)
        pvs = np.zeros((0, 0), np.uint8)
        edges = None
        if self.vis.has_vis:
            leaf = self.vis.luxel_leaf if sm.spos is sm.lpos else \
                self.leaf_of(sm.spos, sm.sfirst, sm.scount)
            pvs = self.leaf_pvs()
            # where rays may leave empty space, once for both culls (a PVS row uses them)
            edges = sky_edges(self.tree, self.head) if len(pvs) else None
            # faces that no sun reaches need no rays (light.lights.sunless_faces)
            work = np.where(sunless_faces(self.tree, edges, pvs, leaf, sm.sfirst, sm.scount),
                            0, sm.scount)
        reach = sun_reach(self.tree, edges, pvs, self.shadow_heads)
        reach = reach + sun_grid(reach[2], suns[:, K.S_X:K.S_Z + 1])
        if not reach[0].any():
            leaf = np.zeros(0, np.int64)
        self.run(step, K.gather_sun, work, sm.sfirst, sm.scount,
                 [T.ORDER, T.FIRST, T.COUNT, T.sample(self.snormal), T.sample(sm.spos),
                  T.same(suns), T.same(self.skydist), T.same(self.tree),
                  T.same(self.head), T.same(self.shadow_heads), T.group(self.self_head),
                  T.group(self.twosided), T.group(self.curved), T.sample(occlusion),
                  T.same(dirt_scale), T.same(dirt_gain), T.sample(leaf), T.same(reach),
                  T.out_slots(out), T.rays(rays)])
        self.rays += int(rays.sum())

    def occlusion(self, vectors: np.ndarray, depth: float, nodirt: np.ndarray) -> np.ndarray:
        """Ambient occlusion of every sample (0 on faces that take no dirt)."""
        sm = self.sm
        out = np.zeros(len(sm.spos))
        work = np.where(nodirt, 0, sm.scount)
        self.run("ambient occlusion", K.dirt_occlusion, work, sm.sfirst, sm.scount,
                 [T.ORDER, T.FIRST, T.COUNT, T.sample(self.dirt_normal), T.sample(sm.spos),
                  T.same(vectors), T.same(depth), T.same(self.tree),
                  T.same(self.head), T.same(self.shadow_heads), T.group(self.self_head),
                  T.out_samples(out)])
        self.rays += int(work.sum()) * len(vectors)
        return out

    def patches(self, faces_mask: np.ndarray, light: np.ndarray, block: int):
        """Patches over the chosen groups: (positions, light, area, face ids)."""
        sm, geo = self.sm, self.geo
        sel = np.flatnonzero(faces_mask)
        if len(sel) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
        faces = sm.faces[sel]
        lfirst = sm.lfirst[sel]
        ex = geo.extents[faces]
        maxp = int((((ex[:, 0] + block) // block) * ((ex[:, 1] + block) // block)).sum()) + 1
        pos = np.zeros((maxp, 3))
        plight = np.zeros((maxp, 3))
        parea = np.zeros(maxp)
        pface = np.zeros(maxp, np.int64)
        n = K.make_patches(faces, lfirst, geo.extents, sm.lpos, sm.inside,
                           np.ascontiguousarray(light), geo.area, geo.centroid, geo.normal,
                           block, pos, plight, parea, pface)
        return pos[:n], plight[:n], parea[:n], pface[:n]

    def glow_patches(self, face_ids: np.ndarray, rgb: np.ndarray):
        """Emitting patches over glowing faces, lit or not (lava and water have no lightmap
        but can glow): sample grids of their own, cut into GLOW_BLOCK patches."""
        geo = self.geo
        ex = geo.extents[face_ids]
        cnt = (ex[:, 0] + 1) * (ex[:, 1] + 1)
        first = np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.int64)
        pos = np.zeros((int(cnt.sum()), 3))
        fixed = np.zeros(len(face_ids), np.int64)
        K.sample_points(face_ids, first, geo.texmins, geo.extents, geo.mid, geo.inv, geo.dist,
                        geo.normal, geo.tex_vecs, geo.f_texinfo, 1, self.tree, self.head, pos,
                        fixed)
        inside = np.zeros(len(pos), np.uint8)
        K.inside_face(face_ids, first, geo.texmins, geo.extents, geo.f_firstedge,
                      geo.f_numedges, geo.f_texinfo, geo.surfedges, geo.edge_v, geo.verts,
                      geo.tex_vecs, inside)
        light = np.repeat(rgb, cnt, axis=0)
        maxp = int((((ex[:, 0] + GLOW_BLOCK) // GLOW_BLOCK)
                    * ((ex[:, 1] + GLOW_BLOCK) // GLOW_BLOCK)).sum()) + 1
        ppos = np.zeros((maxp, 3))
        plight = np.zeros((maxp, 3))
        parea = np.zeros(maxp)
        pface = np.zeros(maxp, np.int64)
        n = K.make_patches(face_ids, first, geo.extents, pos, inside, light, geo.area,
                           geo.centroid, geo.normal, GLOW_BLOCK, ppos, plight, parea, pface)
        return ppos[:n], plight[:n], parea[:n], pface[:n]

    def area_rows(self, pos, radiosity, area, face, gate) -> np.ndarray:
        """Light-table rows for emitting patches (physical area emitters)."""
        bright = radiosity.max(axis=1) * area
        keep = bright > gate * 4.0
        pos, radiosity, area, face = pos[keep], radiosity[keep], area[keep], face[keep]
        L = np.zeros((len(pos), K.L_COLS))
        if len(pos) == 0:
            return L
        L[:, 0:3] = pos
        L[:, K.L_R:K.L_B + 1] = radiosity
        L[:, K.L_VALUE] = 1.0
        L[:, K.L_ATTEN] = 1.0
        L[:, K.L_FORMULA] = K.F_AREA
        L[:, K.L_FADEDIST] = np.sqrt(radiosity.max(axis=1) * area / (math.pi * gate))
        L[:, K.L_NX:K.L_NZ + 1] = self.geo.normal[face]
        L[:, K.L_AREA] = area
        L[:, K.L_LEAF] = self.leaf_of(pos)
        return L

    def bounce_rows(self, received: np.ndarray, faces_mask: np.ndarray, scale: float,
                    scaledist: float, dirt: bool, dirt_scale: float, dirt_gain: float,
                    gate: float) -> np.ndarray:
        """The reference's bounce emitters: each chosen face passes on BOUNCE_GREY of the mean
        light its luxels received, from one point a unit above the middle of its polygon,
        with the face's whole area."""
        sm, geo, bsp = self.sm, self.geo, self.bsp
        sel = np.flatnonzero(faces_mask)
        if len(sel) == 0 or sm.nlux == 0:
            return np.zeros((0, K.L_COLS))
        mean = np.add.reduceat(received, sm.lfirst, axis=0)[sel] / sm.lcount[sel, None]
        emit = mean * BOUNCE_GREY
        intensity = emit.max(axis=1)
        faces = sm.faces[sel]
        area = geo.area[faces]
        keep = (intensity > 0) & (area >= 1.0)
        emit, intensity, faces, area = emit[keep], intensity[keep], faces[keep], area[keep]
        col = np.where(intensity[:, None] > 1.0, emit / np.maximum(intensity, 1e-9)[:, None],
                       emit)
        value = scale * 0.5 * intensity * area
        mids = np.zeros((0, 3))
        if len(faces):
            # each polygon's corners summed in order, as numpy's mean of one polygon sums them
            corners, n = bsp.face_polygons(faces)
            mids = np.add.reduceat(corners, np.cumsum(n) - n, axis=0) / n[:, None]
        L = np.zeros((len(faces), K.L_COLS))
        if len(faces) == 0:
            return L
        L[:, 0:3] = mids + geo.normal[faces]
        L[:, K.L_R:K.L_B + 1] = col
        L[:, K.L_VALUE] = value
        L[:, K.L_ATTEN] = scaledist
        L[:, K.L_FORMULA] = K.F_BOUNCE
        bright = value * col.max(axis=1)
        L[:, K.L_FADEDIST] = np.maximum(np.sqrt(bright / gate), K.LF_SCALE) / scaledist
        L[:, K.L_NX:K.L_NZ + 1] = geo.normal[faces]
        L[:, K.L_DIRT] = 1.0 if dirt else 0.0
        L[:, K.L_DIRTSCALE] = dirt_scale
        L[:, K.L_DIRTGAIN] = dirt_gain
        L = L[bright / K.LF_SCALE ** 2 >= gate]
        L[:, K.L_LEAF] = self.leaf_of(L[:, 0:3])
        return L


def light_bsp(bsp_path: str | os.PathLike, *, bounce: int | None = None, extra: bool = False,
              lights_file: str | os.PathLike | None = None, threads: int | None = None,
              reporter: Reporter | None = None, extra4: bool = False,
              worldspawn: dict[str, str] | None = None, radiosity: bool = False,
              glow_mode: str = "points", soft: int | None = None,
              cluster=None) -> LightResult:
    """Light a compiled level in place: lighting lump, face styles and offsets, LEVEL.lit.

    `bounce` is the number of bounces (None: worldspawn `_bounce`, else none, as the
    reference); `radiosity` bounces by patch radiosity instead of the reference's way;
    `extra` takes 2 x 2 samples a luxel (`extra4` 4 x 4); `soft` N averages each luxel
    with its neighbours N luxels around (-1: as many as the oversampling, 1 without it;
    None or 0: none); `worldspawn` keys override the level's for this run (ericw's
    `-dist 2`); `lights_file` names the glowing textures (else lights.rad
    beside the level, then LEVEL.rad), which `glow_mode` "points" lights as the reference's
    surface lights and "area" as area emitters; `threads` caps the cores used; `cluster`
    (a Dask scheduler address, `local:N` or an open `brushwork.cluster.Cluster`) runs the
    passes there instead.
    """
    if isinstance(cluster, str):
        parse_address(cluster)  # a bad address fails before any work
    reporter = reporter or Reporter()
    bsp_path = Path(bsp_path)
    t_start = time.perf_counter()
    # validated before anything uses it (the kernels trust every index); the lighting is
    # what this stage replaces, so only its problems are let through
    bsp = load_checked(bsp_path, ignore=(Part.LIGHTING, Part.LIT), warn=reporter.warning)
    glow = lights_for_level(bsp_path, lights_file)
    if threads is not None and threads < 1:
        raise BrushworkError(f"--threads must be at least 1, not {threads}")
    if bounce is not None and not 0 <= bounce <= MAX_BOUNCES:
        raise BrushworkError(f"--bounce must be 0 to {MAX_BOUNCES}, not {bounce}")
    if glow_mode not in ("points", "area"):
        raise BrushworkError(f"--glow must be points or area, not {glow_mode}")
    os_ = 4 if extra4 else 2 if extra else 1
    if soft == -1:
        soft = {1: 1, 2: 2, 4: 3}[os_]
    if soft is not None and not 0 <= soft <= 8:
        raise BrushworkError(f"-soft must be 0 to 8, not {soft}")
    opened = False
    try:
        if cluster is not None:
            from brushwork.cluster import open_cluster

            cluster, opened = open_cluster(cluster)
        return _light(bsp, bsp_path, glow, bounce, os_, radiosity, glow_mode, soft, reporter,
                      t_start, worldspawn or {}, cluster,
                      threads if threads is not None else (os.cpu_count() or 1))
    finally:
        if opened:
            cluster.close()


def _style_slots(lv: LevelLights, extra: list[Light]) -> tuple[list[int], dict[int, int]]:
    """Output slots: 0 is style 0; the other styles in order of first use."""
    styles = [0]
    for st in [lt.style for lt in lv.lights + extra] + [s.style for s in lv.suns]:
        if st not in styles:
            styles.append(st)
    return styles, {st: i for i, st in enumerate(styles)}


def _light(bsp: Bsp, bsp_path: Path, glow: dict[str, GlowTexture], bounce: int | None,
           oversample: int, radiosity: bool, glow_mode: str, soft: int | None,
           reporter: Reporter, t_start: float, worldspawn: dict[str, str],
           cluster=None, threads: int = 1) -> LightResult:
    ents = bsp.entity_list(bsp_path)
    world_keys = dict(ents[0]) if ents else {}
    if ents and worldspawn:
        ents[0].update(worldspawn)
    lv = parse_lights(ents, reporter)
    if ents:
        ents[0] = world_keys  # the overrides are for this run, not written into the level
    world = lv.world
    if bounce is None:
        bounce = world.bounce if world.bounce is not None else 0
    if lv.entities_changed:
        bsp.entities = unparse_entities(ents)
    names = texture_names(bsp)
    mk = model_keys(bsp, ents)

    times: dict[str, float] = {}
    t0 = time.perf_counter()
    reporter.begin("sample points")
    tree = tree_arrays(bsp)
    sealed = sealed_liquids(bsp, names)
    if sealed.any():
        tree = (*tree[:4], ray_contents(bsp, sealed))
    head = int(bsp.models[0]["headnode"][0])
    geo = face_geometry(bsp, tree, names)
    bad = int((geo.valid == 2).sum())
    if bad:
        reporter.warning(f"{bad} faces have texture axes in their own plane and get no "
                         f"lightmap")
    too_big = int((geo.lightmapped & (geo.extents.max(axis=1) > 17)).sum())
    if too_big:
        reporter.warning(f"{too_big} faces have lightmaps wider than 18 luxels, which "
                         f"classic engines refuse")
    sm = sample_grid(geo, tree, head, oversample,
                     np.stack([bsp.faces["planenum"], bsp.faces["side"]], axis=1), threads)
    vis = face_visibility(bsp, sm, tree, head, threads)
    smooth = smoothing(bsp, bsp_path, ents, geo, reporter)
    shadow_heads = np.array([int(bsp.models[i]["headnode"][0])
                             for i in np.flatnonzero(mk.shadow)], np.int64)
    fmodel = geo.model[sm.faces]
    self_head = np.where(mk.shadowself[fmodel] & ~mk.shadow[fmodel],
                         bsp.models["headnode"][fmodel, 0], -1).astype(np.int64)
    lt = _Lighter(bsp, tree, geo, sm, vis, shadow_heads, self_head, reporter, threads)
    lt.smooth = smooth
    lt.snormal = point_normals(sm.faces, sm.sfirst, sm.scount, sm.spos, geo, smooth)
    lt.lnormal = point_normals(sm.faces, sm.lfirst, sm.lcount, sm.lpos, geo, smooth) \
        if oversample > 1 else lt.snormal
    if lv.dirt_used and len(sm.spos):   # (only ambient occlusion reads them)
        lt.dirt_normal = point_normals(sm.faces, sm.sfirst, sm.scount, sm.spos, geo, smooth,
                                       unit=True)
    # a light behind a smoothed face's plane may still reach its bent normals
    curved = smooth.curved[sm.faces]
    lt.curved = curved.astype(np.uint8)
    sm.normal[curved] = 0.0
    sm.dist[curved] = -1.0
    # lit liquids (lightmapped `*` faces): light from either side, no dirt, as the reference
    star = np.array([n.startswith("*") for n in names] + [False], bool)
    fmt = bsp.texinfo["miptex"][geo.f_texinfo[sm.faces]]
    liquid_face = star[np.where((fmt >= 0) & (fmt < len(names)), fmt, len(names))]
    lt.twosided = liquid_face.astype(np.uint8)
    sm.normal[liquid_face] = 0.0      # no light is behind a two-sided face for the culling
    sm.dist[liquid_face] = -1.0
    nodirt = mk.nodirt[fmodel] | liquid_face
    if cluster is not None:
        lt.remote = T.RemoteLight(cluster)
    reporter.end()
    times["setup"] = time.perf_counter() - t0

    # surface lights: `_surface` templates, and the glowing textures in "points" mode
    templates = list(lv.templates)
    if glow_mode == "points":
        for name, g in glow.items():
            if g.intensity > 0:
                templates.append(SurfaceTemplate(name, Light(origin=np.zeros(3),
                                                             value=g.intensity,
                                                             color=tuple(g.color))))
    surf_lights, emits = surface_lights(bsp, templates, names,
                                         lambda p: vis.liquid_leaf[lt.leaf_of(p)])
    all_lights = nudge_out_of_walls(bsp, lv.lights + surf_lights)
    styles, slot_of = _style_slots(lv, surf_lights)
    nslots = len(styles)
    nsamp = len(sm.spos)
    direct = np.zeros((nslots, nsamp, 3))

    positive = [x for x in all_lights if x.value > 0 and x.formula != K.F_LOCALMIN]
    negative = [x for x in all_lights if x.value < 0 and x.formula != K.F_LOCALMIN]
    localmin = [x for x in all_lights if x.formula == K.F_LOCALMIN and x.value > 0]
    if all_lights:
        where = lt.leaf_of(np.array([x.origin for x in all_lights]))
        stuck = int((bsp.leaves["contents"][where] == SOLID).sum())
        if stuck:
            reporter.warning(f"{stuck} lights are inside solid and light nothing")

    t0 = time.perf_counter()

    occ = np.zeros(0)
    if lv.dirt_used and nsamp:
        occ = lt.occlusion(dirt_vectors(world.dirt_angle), world.dirt_depth, nodirt)
    times["dirt"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    direct_table = lt.table(positive, slot_of, GATE)   # (auto minlight reads it too)
    lt.gather("direct light", direct_table, sm.sfirst, sm.scount,
              sm.spos, lt.snormal, direct, K.MODE_ADD, GATE, occ)
    if lv.suns:
        lt.gather_sun("sunlight", sun_table(lv.suns, slot_of), direct, occ, world.dirt_scale,
                      world.dirt_gain)
    # glowing textures as area emitters: any face with a usable texture projection
    lit_index = np.full(len(bsp.faces), -1, np.int64)
    lit_index[sm.faces] = np.arange(len(sm.faces))
    glow_ids, glow_rgb_list = [], []
    if glow_mode == "area":
        for f in np.flatnonzero((geo.valid != 2) & (geo.f_numedges >= 3)):
            mt = int(bsp.texinfo["miptex"][geo.f_texinfo[f]])
            name = names[mt].lower() if 0 <= mt < len(names) else ""
            g: GlowTexture | None = glow.get(name)
            if g is not None and g.intensity > 0:
                glow_ids.append(f)
                glow_rgb_list.append(np.array(g.color) * g.intensity)
    nglow = len(surf_lights)
    if glow_ids:
        gids = np.array(glow_ids, np.int64)
        grgb = np.array(glow_rgb_list)
        gpos, glight, garea, gface = lt.glow_patches(gids, grgb)
        G = lt.area_rows(gpos, glight, garea, gface, GLOW_GATE)
        nglow += len(G)
        lt.gather("glowing surfaces", G, sm.sfirst, sm.scount, sm.spos, lt.snormal, direct,
                  K.MODE_ADD, GLOW_GATE, occ)
    times["direct"] = time.perf_counter() - t0

    if oversample > 1:
        lux = np.zeros((nslots, sm.nlux, 3))
        K.downsample(sm.faces, sm.sfirst, sm.lfirst, geo.extents, oversample, direct, lux)
        occ_lux = np.zeros(0)
        if len(occ):
            o = np.zeros((1, sm.nlux, 3))
            K.downsample(sm.faces, sm.sfirst, sm.lfirst, geo.extents, oversample,
                         np.repeat(occ[None, :, None], 3, axis=2), o)
            occ_lux = np.ascontiguousarray(o[0, :, 0])
    else:
        lux = direct
        occ_lux = occ
    # What bounces: direct light of style 0 before any minimum is applied.
    emitted = lux[0].copy() if bounce > 0 and sm.nlux else None
    # Brush-model luxels buried in the world (a closed door's edge) take the light at the
    # middle of the model's bounds, as the reference's `_autominlight` does by default
    # (`_autominlight 1`: every luxel of the model, -1: none); it does not bounce.
    auto_done = _auto_minlight(lt, bsp, mk, lux, direct_table,
                               sun_table(lv.suns, slot_of), world.rangescale)

    # bounced light
    nbounce_patches = 0
    if bounce > 0 and sm.nlux:
        t0 = time.perf_counter()
        bounces_from = ~mk.nobounce[fmodel] & ~emits[sm.faces]
        if radiosity:
            nbounce_patches = _radiosity(lt, bsp, emitted, lux, bounce, world.bouncescale,
                                         bounces_from)
        else:
            incoming = emitted
            scaledist = world.scaledist
            solid = solid_casters(names, fmt, fmodel, mk.shadow)
            for b in range(bounce):
                P = lt.bounce_rows(incoming, bounces_from & solid, world.bouncescale, scaledist,
                                   lv.dirt_used, world.dirt_scale, world.dirt_gain,
                                   BOUNCE_GATE)
                nbounce_patches += len(P)
                got = np.zeros((1, sm.nlux, 3))
                lt.gather(f"bounce {b + 1}", P, sm.lfirst, sm.lcount, sm.lpos, lt.lnormal,
                          got, K.MODE_ADD, BOUNCE_GATE, occ_lux,
                          luxel_pvs=True)
                lux[0] += got[0]
                incoming = got[0]
                if len(P) == 0:
                    break
        times["bounce"] = time.perf_counter() - t0

    # minimum light: a brush model's `_minlight` in place of worldspawn's, then glowing
    # faces' own light, local minimum lights, negative lights
    face_min = np.where(mk.minlight[fmodel] >= 0, mk.minlight[fmodel], world.minlight)
    face_col = np.where((mk.minlight[fmodel] >= 0)[:, None], mk.minlight_color[fmodel],
                        np.array(world.minlight_color))
    if (face_min > 0).any() and sm.nlux:
        floor = face_min[:, None] * face_col
        dirt_floor = world.minlight_dirt and len(occ_lux)
        if not dirt_floor and (floor == floor[0]).all():
            floor = floor[:1]   # one floor everywhere (the usual case): no copy per luxel
        else:
            floor = np.repeat(floor, sm.lcount, axis=0)
        if dirt_floor:
            fac = 1.0 - np.minimum(np.minimum(np.maximum(occ_lux, 0) ** world.dirt_gain, 1)
                                   * world.dirt_scale, 1.0)
            fac = np.where(np.repeat(nodirt, sm.lcount), 1.0, fac)
            floor = floor * fac[:, None]
        np.maximum(lux[0], floor, out=lux[0])
    if glow_ids:
        # a glowing face is at least as bright as its own light
        own = lit_index[gids]
        for j, rgb in zip(own, grgb):
            if j >= 0:
                seg = lux[0, sm.lfirst[j]:sm.lfirst[j] + sm.lcount[j]]
                np.maximum(seg, rgb, out=seg)
    if localmin:
        lt.gather("local minimum light", lt.table(localmin, slot_of, 0.0), sm.lfirst,
                  sm.lcount, sm.lpos, lt.lnormal, lux, K.MODE_MAX, 0.0, occ_lux)
    if negative:
        lt.gather("negative lights", lt.table(negative, slot_of, GATE), sm.lfirst, sm.lcount,
                  sm.lpos, lt.lnormal, lux, K.MODE_ADD, GATE, occ_lux)

    # luxels whose sample point stayed in a wall take their neighbours' light (brush-model
    # luxels that took the light at their model's middle above are done)
    if sm.nlux:
        buried = sm.buried.copy()
        buried[auto_done] = 0
        # the faces apart (each fills only its own luxels), weighed by the luxels of those
        # that have some to fill
        nb = np.add.reduceat(buried, sm.lfirst, dtype=np.int64)
        weight = np.where((nb > 0) & (nb < sm.lcount), sm.lcount, 0) + 1
        run_in_threads(
            lambda p: K.flood_fill(sm.faces[p], sm.lfirst[p], geo.extents, buried, lux),
            split_by_weight(weight, threads))
    soft_n = soft if soft is not None else 0
    if soft_n > 0 and sm.nlux:
        for slot in range(nslots):
            lux[slot] = _soften(sm, geo, lux[slot], soft_n)

    t0 = time.perf_counter()
    reporter.begin("write")
    lighting, lit = _assemble(bsp, sm, lux, styles, world.rangescale, world.gamma, reporter,
                              threads)
    bsp.lighting = lighting
    lit_path = bsp_path.with_suffix(".lit")
    replace_together([(lit_path, encode_lit(lit)), (bsp_path, encode_bsp(bsp))])
    reporter.end()
    times["write"] = time.perf_counter() - t0
    times["total"] = time.perf_counter() - t_start

    nlights = len(all_lights) + len(lv.suns)
    summary = Summary("light")
    summary.add("faces lit", f"{len(sm.faces)} of {len(bsp.faces)}")
    summary.add("luxels", sm.nlux)
    if oversample > 1:
        summary.add("samples (-extra)", nsamp)
    summary.add("lights", nlights)
    if nglow:
        summary.add("glowing lights", nglow)
    summary.add("bounces", bounce)
    if bounce:
        summary.add("bounce emitters", nbounce_patches)
    summary.add("rays", f"{lt.rays:,}")
    if lt.remote is not None:
        summary.add("cluster workers", len(cluster.took_part))
        summary.add("cluster tasks", lt.remote.tasks)
    for name, secs in times.items():
        summary.add(f"time {name}", f"{secs:.2f} s")
    summary.add("lighting lump", f"{len(lighting):,} bytes")
    return LightResult(bsp_path=bsp_path, lit_path=lit_path, faces=len(bsp.faces),
                       lit_faces=len(sm.faces), luxels=sm.nlux, rays=lt.rays,
                       lights=nlights, glow_patches=nglow,
                       bounce_patches=nbounce_patches, bounces=bounce, pass_times=times,
                       warnings=list(reporter.warnings), summary=summary)


def _auto_minlight(lt: _Lighter, bsp: Bsp, mk: ModelKeys, lux: np.ndarray, L: np.ndarray,
                   S: np.ndarray, rangescale: float) -> np.ndarray:
    """Returns the luxels it filled."""
    sm, geo = lt.sm, lt.geo
    fmodel = geo.model[sm.faces]
    want = (fmodel > 0) & (mk.autominlight[fmodel] >= 0)
    done = np.zeros(sm.nlux, bool)
    if not want.any() or sm.nlux == 0:
        return done
    # only the luxels of the faces it may fill (brush models' faces: few of the level's)
    faces = np.flatnonzero(want)
    n = sm.lcount[faces]
    lux_ids = np.repeat(sm.lfirst[faces], n) + _ramp(n)
    group = np.repeat(faces, n)
    keep = sm.buried[lux_ids].astype(bool) | (mk.autominlight[fmodel][group] > 0)
    idx, group = lux_ids[keep], group[keep]
    models = distinct(fmodel[group])
    if len(models) == 0:
        return done
    centres = (bsp.models["mins"][models].astype(float)
               + bsp.models["maxs"][models].astype(float)) / 2
    got = np.zeros((lux.shape[0], len(models), 3))
    K.light_at_points(np.ascontiguousarray(centres), L, S, lt.skydist, lt.tree, lt.head,
                      lt.shadow_heads, got)
    got *= rangescale      # the reference scales the grid's light once more on the way in
    where = np.searchsorted(models, fmodel[group])
    for slot in range(lux.shape[0]):
        lux[slot, idx] = np.maximum(lux[slot, idx], got[slot, where])
    done[idx] = True
    return done


def _radiosity(lt: _Lighter, bsp: Bsp, emitted: np.ndarray, lux: np.ndarray, bounce: int,
               bouncescale: float, bounces_from: np.ndarray) -> int:
    """Patch radiosity (`--radiosity`): 64-unit patches pass on their light times their
    texture's colour, gathered on a half-resolution grid of the luxels."""
    sm, geo = lt.sm, lt.geo
    refl = texture_colors(bsp)
    face_refl = refl[np.clip(bsp.texinfo["miptex"][geo.f_texinfo], 0, len(refl) - 1)]
    ex = geo.extents[sm.faces]
    ccount = np.array([K.coarse_size(int(a) + 1) * K.coarse_size(int(b) + 1)
                       for a, b in ex], np.int64)
    cfirst = np.concatenate([[0], np.cumsum(ccount)[:-1]]).astype(np.int64)
    cpos = np.zeros((int(ccount.sum()), 3))
    K.pick_coarse(sm.faces, sm.lfirst, cfirst, geo.extents, sm.lpos, cpos)
    cnormal = point_normals(sm.faces, cfirst, ccount, cpos, geo, lt.smooth)
    incoming = emitted
    count = 0
    for b in range(bounce):
        ppos, plight, parea, pface = lt.patches(bounces_from, incoming, BOUNCE_BLOCK)
        rad = plight * face_refl[pface] * bouncescale
        P = lt.area_rows(ppos, rad, parea, pface, 0.5)
        count += len(P)
        coarse = np.zeros((1, len(cpos), 3))
        lt.gather(f"bounce {b + 1}", P, cfirst, ccount, cpos, cnormal, coarse, K.MODE_ADD,
                  0.5, np.zeros(0))
        got = np.zeros((sm.nlux, 3))
        K.upsample(sm.faces, sm.lfirst, cfirst, geo.extents, coarse[0], got)
        lux[0] += got
        incoming = got
    return count


def _soften(sm: Samples, geo: FaceGeometry, lux: np.ndarray, n: int) -> np.ndarray:
    """`-soft N`: each luxel becomes the mean of the (2N+1)^2 luxels around it on its face."""
    out = lux.copy()
    for j, f in enumerate(sm.faces):
        w, h = int(geo.extents[f, 0]) + 1, int(geo.extents[f, 1]) + 1
        a = lux[sm.lfirst[j]:sm.lfirst[j] + w * h].reshape(h, w, 3)
        pad = np.pad(a, ((n, n), (n, n), (0, 0)))
        ones = np.pad(np.ones((h, w)), n)
        acc = np.zeros_like(a)
        cnt = np.zeros((h, w))
        for dy in range(2 * n + 1):
            for dx in range(2 * n + 1):
                acc += pad[dy:dy + h, dx:dx + w]
                cnt += ones[dy:dy + h, dx:dx + w]
        out[sm.lfirst[j]:sm.lfirst[j] + w * h] = (acc / cnt[:, :, None]).reshape(-1, 3)
    return out


def finish_colors(lux: np.ndarray, rangescale: float, gamma: float) -> np.ndarray:
    """Light units to stored values: negatives cut, times `_range`, then worldspawn `_gamma`
    (above 1 brightens), not yet clamped."""
    col = np.maximum(lux, 0.0)
    col *= rangescale         # (in place: the same values, without a temporary the size
    if gamma != 1.0:          # of the level's lightmaps for each step)
        col /= 255.0
        np.power(col, 1.0 / gamma, out=col)
        col *= 255.0
    return col


def _assemble(bsp: Bsp, sm: Samples, lux: np.ndarray, styles: list[int], rangescale: float,
              gamma: float, reporter: Reporter, threads: int = 1) -> tuple[bytes, np.ndarray]:
    """Pick each face's styles, scale and clamp, lay out the lighting lump and the .lit.

    A style whose brightest luxel is below 1 is not stored, so a face that no light reaches
    gets no lightmap at all (engines draw it black); a face's styles go brightest first.
    Stored values are truncated, a colour brighter than 255 is scaled down with its hue kept,
    and the 8-bit map holds the brightest channel of the colour one, as ericw-tools writes
    them (engines that show both then agree on brightness).
    """
    nf = len(bsp.faces)
    bsp.faces["lightofs"] = -1
    bsp.faces["styles"] = 255
    if sm.nlux == 0:
        return b"", np.zeros((0, 3), np.uint8)
    nslots = len(styles)
    ng = len(sm.faces)
    maxb = np.zeros((nslots, ng))
    avgb = np.zeros((nslots, ng))
    cols: dict[int, tuple[np.ndarray, np.ndarray, bool]] = {}
    for slot in range(nslots):
        if gamma == 1.0:
            # each face's brightness from the light itself (finished on the way), in threads
            src = lux[slot]
            run_in_threads(lambda p, src=src, slot=slot: K.face_brightness(
                src, sm.lfirst[p], sm.lcount[p], float(rangescale), maxb[slot, p],
                avgb[slot, p]),
                split_by_weight(sm.lcount, threads))
            cols[slot] = (sm.lfirst, src, True)
            continue
        # each style's values only on the faces it reaches (most styles light a few faces)
        if slot == 0:
            cand = np.arange(ng)
            n = sm.lcount
            c = finish_colors(lux[0], rangescale, gamma)   # every face: the luxels in order
        else:
            # the faces with a luxel above 0 (the channels of a face's luxels are one run)
            hot = np.fmax.reduceat(lux[slot].reshape(-1), 3 * sm.lfirst) > 0.0
            cand = np.flatnonzero(hot)
            if len(cand) == 0:
                continue
            n = sm.lcount[cand]
            c = finish_colors(lux[slot, np.repeat(sm.lfirst[cand], n) + _ramp(n)],
                              rangescale, gamma)
        # the channels' mean and largest, summed in the order numpy's mean(axis=1) sums
        bright = (c[:, 0] + c[:, 1] + c[:, 2]) / 3.0
        starts = np.cumsum(n) - n
        maxb[slot, cand] = np.maximum.reduceat(bright, starts)
        avgb[slot, cand] = np.add.reduceat(bright, starts) / n
        where = np.full(ng, -1, np.int64)
        where[cand] = starts
        cols[slot] = (where, c, False)
    used = maxb >= 1.0
    # rank of each used slot among its face's styles, brightest first
    key = np.where(used, -avgb, np.inf)
    order = np.argsort(key, axis=0, kind="stable")
    rank_of = np.empty_like(order)
    np.put_along_axis(rank_of, order, np.arange(nslots)[:, None].repeat(len(sm.faces), 1),
                      axis=0)
    over = used.sum(axis=0) > MAX_STYLES
    if over.any():
        reporter.warning(f"{int(over.sum())} faces are reached by more than {MAX_STYLES} "
                         f"light styles; the faintest are left out")
    used &= rank_of < MAX_STYLES
    nstyles = used.sum(axis=0)
    sizes = sm.lcount * nstyles
    ofs = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    total = int(sizes.sum())
    out_mono = np.zeros(total, np.uint8)
    out_rgb = np.zeros((total, 3), np.uint8)
    face_styles = np.full((nf, 4), 255, np.uint8)
    for slot in range(nslots):
        faces_with = np.flatnonzero(used[slot])
        if len(faces_with) == 0:
            continue
        rank = rank_of[slot, faces_with]
        face_styles[sm.faces[faces_with], rank] = styles[slot]
        where, col, finish = cols[slot]
        # the faces' runs of luxels copied in threads (each writes only its own runs)
        run_in_threads(
            lambda p, col=col, where=where, faces=faces_with, rank=rank, finish=finish:
            K.pack_lightmaps(col, where, faces[p], rank[p], ofs, sm.lcount, finish,
                             float(rangescale), out_rgb, out_mono),
            split_by_weight(sm.lcount[faces_with], threads))
    bsp.faces["styles"] = face_styles
    lightofs = np.full(nf, -1, np.int64)
    has = nstyles > 0
    lightofs[sm.faces[has]] = ofs[has]
    bsp.faces["lightofs"] = lightofs
    return out_mono.tobytes(), out_rgb


def _ramp(n: np.ndarray) -> np.ndarray:
    """0..n[0]-1, 0..n[1]-1, ... concatenated."""
    if len(n) == 0:
        return np.zeros(0, np.int64)
    starts = np.repeat(np.cumsum(n) - n, n)
    return np.arange(int(n.sum()), dtype=np.int64) - starts


# Command line ----------------------------------------------------------------------------------
def add_options(parser) -> None:
    """light's options (also taken by `brushwork compile`), in ericw-tools' spelling too;
    the worldspawn keys light reads are options as well (`-dist 2`), as in ericw's light."""
    from brushwork.ericw import LIGHT_WORLDSPAWN

    parser.add_argument("-bounce", "--bounce", type=int, default=None, metavar="N",
                        help="bounces of light; -bounce alone is 1 (default: worldspawn "
                        "_bounce, else none)")
    parser.add_argument("-extra", "--extra", action="store_true",
                        help="2 x 2 samples a luxel, for smoother shadow edges")
    parser.add_argument("-extra4", "--extra4", action="store_true",
                        help="4 x 4 samples a luxel")
    parser.add_argument("-soft", "--soft", type=int, default=None, metavar="N",
                        help="average each luxel with those N around it (-soft alone: 1, "
                        "2 with -extra, 3 with -extra4)")
    parser.add_argument("-radiosity", "--radiosity", action="store_true",
                        help="bounce by patch radiosity (texture colours, physical falloff) "
                        "instead of the reference's face emitters")
    parser.add_argument("-glow", "--glow", choices=["points", "area"], default="points",
                        help="glowing textures as the reference's surface lights (points, "
                        "default) or as area emitters")
    parser.add_argument("-radlights", "--lights", dest="lights", metavar="FILE", default=None,
                        help="glowing textures file (default: lights.rad, then LEVEL.rad)")
    parser.add_argument("-lit", "--lit", action="store_true",
                        help="write LEVEL.lit (always done; taken for ericw's command lines)")
    group = parser
    if isinstance(parser, argparse.ArgumentParser):  # groups do not nest
        group = parser.add_argument_group("worldspawn keys, overriding the level's for this run")
    for name, (key, count) in LIGHT_WORLDSPAWN.items():
        group.add_argument(f"-{name}", dest=f"worldspawn_{name}", nargs=count, default=None,
                           metavar="N", help=f'"{key}"')


def worldspawn_from(args: argparse.Namespace) -> dict[str, str]:
    """The worldspawn keys given as options, as key -> value text."""
    from brushwork.ericw import LIGHT_WORLDSPAWN, is_number

    out = {}
    for name, (key, _) in LIGHT_WORLDSPAWN.items():
        values = getattr(args, f"worldspawn_{name}", None)
        if values is None:
            continue
        bad = [v for v in values if not is_number(v)]
        if bad:
            raise BrushworkError(f"-{name} takes numbers, not {bad[0]!r}")
        out[key] = " ".join(values)
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bsp", metavar="LEVEL.bsp", type=Path,
                        help="compiled level to light, in place (the .bsp may be left out)")
    add_options(parser)
    parser.add_argument("-threads", "--threads", type=int, default=None, metavar="N",
                        help="cores to use (default: all)")
    add_cluster_argument(parser)


def precheck(args: argparse.Namespace) -> None:
    """The level and its glowing-textures file checked as `light_bsp` checks them, before
    the kernels are compiled for it (a bad file's error must not wait for the compile)."""
    load_checked(Path(args.bsp), ignore=(Part.LIGHTING, Part.LIT))
    lights_for_level(Path(args.bsp), args.lights)


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    result = light_bsp(args.bsp, bounce=args.bounce, extra=args.extra, extra4=args.extra4,
                       lights_file=args.lights, threads=args.threads, reporter=reporter,
                       worldspawn=worldspawn_from(args), radiosity=args.radiosity,
                       glow_mode=args.glow, soft=args.soft, cluster=args.cluster)
    show = getattr(reporter, "summary", None)
    if callable(show):
        show(result.summary)
    reporter.info(f"wrote {result.bsp_path}, {result.lit_path}")
    return 0
