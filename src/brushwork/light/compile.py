"""The light stage: lightmaps from light entities, the sun, glowing textures and radiosity.

`light_bsp(LEVEL.bsp)` computes one sample per 16 texture units over every face (as engines
size lightmaps), gathers what every light that can reach it adds (a ray through the BSP tree
for each), bounces the result off the level's textures, and writes the 8-bit lighting lump
into the BSP and the colour one into LEVEL.lit (QLIT version 1).

Light units follow Quake's tools: a `light` 300 entity adds 300 at its own position (less
with distance by its `delay` formula), the result is multiplied by worldspawn `_range`
(default 0.5) and clamped to 255 when it is stored. The 8-bit lightmap is the brightest
channel of the colour one, as ericw-tools writes it.

Keys read. Light entities (`light*`): `light` (300), `wait`, `delay` 0 linear, 1 inverse,
2 inverse square, 3 none, 4 local minimum light, 5 inverse square offset by 128 units (as
ericw-tools defines them), `_color`, `style` (and switchable lights with a `targetname`
get styles from 32 up, as id's tool did), spotlights by `target` or `mangle` with `angle`
(40) and `_softangle`, `_anglescale`, `_sun 1`. Worldspawn: `_sunlight`,
`_sunlight_mangle` (or `_sun_mangle`, default straight down), `_sunlight_color`, `_sunlight2`
(a dome of 64 suns over the upper hemisphere), `light` (minimum light), `_minlight_color`,
`_range`, `_dist`, `_anglescale`, `_bounce`, `_bouncescale`.

Shadows come from rays through the BSP tree (brushwork.geometry.raytrace); the PVS, when the level
has one, decides which lights a face considers. Radiosity cuts faces into 64-unit patches
that pass on their light times their texture's average colour, gathered on a half-resolution
grid of each face's luxels and spread back over them.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import Bsp, read_bsp, unparse_entities, write_bsp
from brushwork.formats.contents import LAVA, SLIME, SOLID, TEX_SPECIAL, WATER
from brushwork.formats.litfile import write_lit
from brushwork.formats.radfile import GlowTexture, lights_for_level
from brushwork.geometry.bsputil import load_palette, palette_colors, tree_arrays
from brushwork.light import kernels as K
from brushwork.progress import Reporter, Summary

MAX_STYLES = 4
GATE = 0.1            # light units below which a light's share at a sample is not traced
GLOW_GATE = 0.1
BOUNCE_GATE = 0.5
GLOW_BLOCK = 2        # glowing faces emit from patches of 2 x 2 luxels (32 units)
BOUNCE_BLOCK = 4      # bounce patches of 4 x 4 luxels (64 units)
DOME_SUNS = 64        # `_sunlight2`: the sky dome is this many suns over the hemisphere
CHUNKS = 24           # progress-bar steps per pass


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


# Entity keys -----------------------------------------------------------------------------------
def _floats(text: str | None, count: int | None = None) -> list[float] | None:
    if text is None:
        return None
    try:
        vals = [float(x) for x in text.split()]
    except ValueError:
        return None
    if count is not None and len(vals) < count:
        return None
    return vals


def _float(ent: dict[str, str], key: str, default: float) -> float:
    vals = _floats(ent.get(key))
    return vals[0] if vals else default


def _color(text: str | None) -> tuple[float, float, float] | None:
    vals = _floats(text, 3)
    if vals is None:
        return None
    r, g, b = vals[:3]
    if max(r, g, b) > 1.0:
        r, g, b = r / 255.0, g / 255.0, b / 255.0
    return (max(r, 0.0), max(g, 0.0), max(b, 0.0))


def vec_from_mangle(yaw: float, pitch: float) -> np.ndarray:
    """Direction from Quake `mangle` angles (degrees; pitch 90 is straight up)."""
    y, p = math.radians(yaw), math.radians(pitch)
    return np.array([math.cos(y) * math.cos(p), math.sin(y) * math.cos(p), math.sin(p)])


def dome_directions(n: int) -> np.ndarray:
    """n directions spread evenly over the upper hemisphere (a spiral), pointing up."""
    k = np.arange(n) + 0.5
    z = 1.0 - k / n                      # evenly in z: evenly in solid angle
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _fadedist(formula: int, value: float, atten: float) -> float:
    v = abs(value)
    if v <= 0:
        return 0.0
    if formula == K.F_LINEAR:
        return v / atten
    if formula == K.F_INVERSE:
        return K.LF_SCALE * v / (GATE * atten)
    if formula == K.F_INVERSE2:
        return K.LF_SCALE * math.sqrt(v / GATE) / atten
    if formula == K.F_INVERSE2A:
        return max(K.LF_SCALE * (math.sqrt(v / GATE) - 1.0), 0.0) / atten
    return 1e9


@dataclass
class LevelLights:
    rows: list[np.ndarray]              # L table rows (style number in L_SLOT for now)
    suns: list[np.ndarray]              # sun rows (style number in slot column)
    minlight: float
    minlight_color: tuple[float, float, float]
    rangescale: float
    gamma: float
    bouncescale: float
    bounce_key: int | None
    entities_changed: bool


def parse_lights(ents: list[dict[str, str]], reporter: Reporter) -> LevelLights:
    """Light entities and worldspawn keys, with Quake's meaning of each key."""
    world = ents[0] if ents and ents[0].get("classname") == "worldspawn" else {}
    scaledist = _float(world, "_dist", 1.0) or 1.0
    anglescale = _float(world, "_anglescale", _float(world, "_anglesense", 0.5))
    anglescale = min(max(anglescale, 0.0), 1.0)
    by_name: dict[str, dict[str, str]] = {}
    for ent in ents:
        if "targetname" in ent:
            by_name.setdefault(ent["targetname"], ent)
    # Switchable lights (a targetname and no style) get a style of their own from 32 up, as
    # id's light tool did; the style is written back so the game's code finds it.
    changed = False
    switch_styles: dict[str, int] = {}
    for ent in ents:
        if not ent.get("classname", "").startswith("light") or "targetname" not in ent:
            continue
        if int(_float(ent, "style", 0)) != 0:
            continue
        name = ent["targetname"]
        if name not in switch_styles:
            switch_styles[name] = 32 + len(switch_styles)
        ent["style"] = str(switch_styles[name])
        changed = True
    rows = []
    suns_from_ents: list[np.ndarray] = []
    for ent in ents:
        if not ent.get("classname", "").startswith("light"):
            continue
        origin = _floats(ent.get("origin"), 3)
        if origin is None:
            reporter.warning(f"{ent.get('classname')} without an origin ignored")
            continue
        row = np.zeros(K.L_COLS)
        row[0:3] = origin[:3]
        lv = _floats(ent.get("light", ent.get("_light")))
        color = _color(ent.get("_color"))
        value = 300.0
        if lv:
            if len(lv) >= 4:       # Half-Life form: "r g b intensity"
                color = _color(" ".join(str(x) for x in lv[:3]))
                value = lv[3]
            else:
                value = lv[0]
        if value == 0:
            continue
        color = color or (1.0, 1.0, 1.0)
        row[K.L_R:K.L_B + 1] = color
        row[K.L_VALUE] = value
        wait = _float(ent, "wait", 1.0)
        if wait <= 0:
            wait = 1.0
        row[K.L_ATTEN] = wait * scaledist
        row[K.L_ANGLESCALE] = min(max(_float(ent, "_anglescale",
                                             _float(ent, "_anglesense", anglescale)), 0), 1)
        formula = int(_float(ent, "delay", 0))
        if formula not in (0, 1, 2, 3, 4, 5):
            reporter.warning(f"light at {ent.get('origin')}: unknown delay {formula}, "
                             f"using linear")
            formula = K.F_LINEAR
        row[K.L_FORMULA] = formula
        row[K.L_FADEDIST] = _fadedist(formula, value, row[K.L_ATTEN])
        style = int(_float(ent, "style", 0))
        if not 0 <= style <= 254:
            reporter.warning(f"light at {ent.get('origin')}: style {style} out of range")
            style = 0
        row[K.L_SLOT] = style
        spot = None
        if "target" in ent and ent["target"] in by_name:
            tgt = _floats(by_name[ent["target"]].get("origin"), 3)
            if tgt is not None:
                spot = np.array(tgt[:3]) - np.array(origin[:3])
        elif "mangle" in ent:
            m = _floats(ent["mangle"], 2)
            if m is not None:
                spot = vec_from_mangle(m[0], m[1])
        if _float(ent, "_sun", 0.0) == 1.0:
            # ericw-tools' sun entity: a light with `_sun 1` shines like the sky's sun
            travel = spot if spot is not None and np.linalg.norm(spot) > 0 \
                else np.array([0.0, 0.0, -1.0])
            toward = -travel / np.linalg.norm(travel)
            suns_from_ents.append(np.array([*toward, value, *color, anglescale,
                                            float(style)]))
            continue
        if spot is not None and np.linalg.norm(spot) > 0:
            spot = spot / np.linalg.norm(spot)
            angle = _float(ent, "angle", 40.0)
            if angle <= 0:
                angle = 40.0
            soft = _float(ent, "_softangle", 0.0)
            if soft <= 0 or soft > angle:
                soft = angle
            row[K.L_SPOT] = 1.0
            row[K.L_SPOTX:K.L_SPOTZ + 1] = spot
            row[K.L_SPOTFALLOFF] = -math.cos(math.radians(angle) / 2)
            row[K.L_SPOTFALLOFF2] = -math.cos(math.radians(soft) / 2)
        rows.append(row)
    suns = suns_from_ents
    sunlight = _float(world, "_sunlight", 0.0)
    if sunlight != 0:
        mangle = _floats(world.get("_sunlight_mangle", world.get("_sun_mangle")), 2) \
            or [0.0, -90.0]
        toward = -vec_from_mangle(mangle[0], mangle[1])
        scolor = _color(world.get("_sunlight_color")) or (1.0, 1.0, 1.0)
        suns.append(np.array([*toward, sunlight, *scolor, anglescale, 0.0]))
    dome = _float(world, "_sunlight2", 0.0)
    if dome != 0:
        dcolor = _color(world.get("_sunlight_color2", world.get("_sunlight2_color"))) \
            or (1.0, 1.0, 1.0)
        for toward in dome_directions(DOME_SUNS):
            suns.append(np.array([*toward, dome / DOME_SUNS, *dcolor, anglescale, 0.0]))
    minlight = _float(world, "light", _float(world, "_minlight", 0.0))
    mcolor = _color(world.get("_minlight_color")) or (1.0, 1.0, 1.0)
    bounce_key = int(_float(world, "_bounce", -1))
    return LevelLights(rows=rows, suns=suns, minlight=minlight, minlight_color=mcolor,
                       rangescale=_float(world, "_range", 0.5),
                       gamma=_float(world, "_gamma", 1.0) or 1.0,
                       bouncescale=_float(world, "_bouncescale", 1.0),
                       bounce_key=bounce_key if bounce_key >= 0 else None,
                       entities_changed=changed)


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


def texture_names(bsp: Bsp) -> list[str]:
    return [t.name if t is not None else "" for t in bsp.textures]


# The stage -------------------------------------------------------------------------------------
def _csr_lists(kernel, args: tuple, ng: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run a list kernel twice, counting then filling, into CSR (start, count, items)."""
    count = np.zeros(ng, np.int64)
    kernel(*args, np.zeros(ng, np.int64), count, np.zeros(0, np.int64), False)
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    idx = np.zeros(int(count.sum()), np.int64)
    kernel(*args, start, count, idx, True)
    return start, count, idx


class _Lighter:
    """One level's worth of prepared arrays and the passes over them."""

    def __init__(self, bsp: Bsp, reporter: Reporter, oversample: int) -> None:
        self.bsp = bsp
        self.reporter = reporter
        self.os = oversample
        self.tree = tree_arrays(bsp)
        self.head = int(bsp.models[0]["headnode"][0]) if len(bsp.models) else 0
        self.rays = 0
        self.rng = np.random.default_rng(1)

    # geometry -------------------------------------------------------------------------------
    def setup(self) -> None:
        bsp = self.bsp
        fa = bsp.faces
        nf = len(fa)
        self.normal = np.zeros((nf, 3))
        self.fdist = np.zeros(nf)
        self.centroid = np.zeros((nf, 3))
        self.area = np.zeros(nf)
        self.texmins = np.zeros((nf, 2), np.int64)
        self.extents = np.zeros((nf, 2), np.int64)
        self.mid = np.zeros((nf, 2))
        self.inv = np.zeros((nf, 3, 3))
        valid = np.zeros(nf, np.int32)
        self.tex_vecs = np.ascontiguousarray(bsp.texinfo["vecs"], dtype=np.float64)
        self.f_texinfo = np.ascontiguousarray(fa["texinfo"], dtype=np.int64)
        self.f_firstedge = np.ascontiguousarray(fa["firstedge"], dtype=np.int64)
        self.f_numedges = np.ascontiguousarray(fa["numedges"], dtype=np.int64)
        self.surfedges = np.ascontiguousarray(bsp.surfedges, dtype=np.int64)
        self.edge_v = np.ascontiguousarray(bsp.edges["v"], dtype=np.int64)
        self.verts = np.ascontiguousarray(bsp.vertices["point"], dtype=np.float64)
        if nf:
            K.face_geometry(np.ascontiguousarray(fa["planenum"], dtype=np.int64),
                            np.ascontiguousarray(fa["side"], dtype=np.int64),
                            self.f_firstedge, self.f_numedges, self.f_texinfo, self.surfedges,
                            self.edge_v, self.verts, self.tree[2], self.tree[3],
                            self.tex_vecs,
                            np.ascontiguousarray(bsp.texinfo["flags"], dtype=np.int64),
                            TEX_SPECIAL, self.normal, self.fdist, self.centroid, self.area,
                            self.texmins, self.extents, self.mid, self.inv, valid)
        bad = np.flatnonzero(valid == 2)
        if len(bad):
            self.reporter.warning(f"{len(bad)} faces have texture axes in their own plane and "
                                  f"get no lightmap")
        too_big = np.flatnonzero((valid == 1) & (self.extents.max(axis=1) > 17))
        if len(too_big):
            self.reporter.warning(f"{len(too_big)} faces have lightmaps wider than 18 luxels, "
                                  f"which classic engines refuse")
        self.faces = np.flatnonzero((valid == 1) & (self.f_numedges >= 3)).astype(np.int64)
        self.valid = valid
        ex = self.extents[self.faces]
        self.lcount = (ex[:, 0] + 1) * (ex[:, 1] + 1)
        self.lfirst = np.concatenate([[0], np.cumsum(self.lcount)[:-1]]).astype(np.int64) \
            if len(self.faces) else np.zeros(0, np.int64)
        self.nlux = int(self.lcount.sum())
        self.lpos = np.zeros((self.nlux, 3))
        fixed = np.zeros(len(self.faces), np.int64)
        K.sample_points(self.faces, self.lfirst, self.texmins, self.extents, self.mid, self.inv,
                        self.fdist, self.normal, self.tex_vecs, self.f_texinfo, 1, self.tree,
                        self.head, self.lpos, fixed)
        if self.os > 1:
            self.scount = self.lcount * self.os * self.os
            self.sfirst = self.lfirst * self.os * self.os
            self.spos = np.zeros((int(self.scount.sum()), 3))
            K.sample_points(self.faces, self.sfirst, self.texmins, self.extents, self.mid,
                            self.inv, self.fdist, self.normal, self.tex_vecs, self.f_texinfo,
                            self.os, self.tree, self.head, self.spos, fixed)
        else:
            self.scount, self.sfirst, self.spos = self.lcount, self.lfirst, self.lpos
        self.inside = np.zeros(self.nlux, np.uint8)
        K.inside_face(self.faces, self.lfirst, self.texmins, self.extents, self.f_firstedge,
                      self.f_numedges, self.f_texinfo, self.surfedges, self.edge_v, self.verts,
                      self.tex_vecs, self.inside)
        # bounding boxes of each face's samples (for range tests), a little padded
        self.bmin = np.zeros((len(self.faces), 3))
        self.bmax = np.zeros((len(self.faces), 3))
        if self.nlux:
            self.bmin = np.minimum.reduceat(self.lpos, self.lfirst, axis=0) - 8.0
            self.bmax = np.maximum.reduceat(self.lpos, self.lfirst, axis=0) + 8.0
        self.g_normal = np.ascontiguousarray(self.normal[self.faces])
        self.g_dist = np.ascontiguousarray(self.fdist[self.faces])
        self.world_face = np.zeros(len(bsp.faces), bool)
        if len(bsp.models):
            m0 = bsp.models[0]
            self.world_face[int(m0["firstface"]):int(m0["firstface"]) + int(m0["numfaces"])] \
                = True
            size = np.asarray(m0["maxs"], float) - np.asarray(m0["mins"], float)
            self.skydist = float(np.linalg.norm(size)) * 2 + 1024.0
        else:
            self.skydist = 65536.0

    def visibility(self) -> None:
        bsp = self.bsp
        self.liquid_leaf = np.isin(bsp.leaves["contents"], (WATER, SLIME, LAVA))
        self.nvis = int(bsp.models[0]["visleafs"]) if len(bsp.models) else 0
        ng = len(self.faces)
        if bsp.visibility and self.nvis > 0 and ng:
            sleaf = np.zeros(self.nlux, np.int64)
            K.sample_leaves(self.lpos, self.tree, self.head, sleaf)
            self.vbits = np.zeros((ng, (len(bsp.leaves) + 8) // 8), np.uint8)
            self.vall = np.zeros(ng, np.uint8)
            self.has_vis = True
            K.face_visibility(self.lfirst, self.lcount, sleaf,
                              np.frombuffer(bsp.visibility, np.uint8),
                              np.ascontiguousarray(bsp.leaves["visofs"], dtype=np.int64),
                              self.nvis, self.vbits, self.vall)
            # Quake's PVS does not see through liquid surfaces (portals join only leaves of
            # the same contents), but light does: faces in liquid consider every light.
            liquid = self.liquid_leaf[sleaf].astype(np.uint8)
            if len(liquid):
                self.vall |= np.maximum.reduceat(liquid, self.lfirst)
        else:
            self.has_vis = False
            self.vbits = np.zeros((max(ng, 1), 1), np.uint8)
            self.vall = np.ones(max(ng, 1), np.uint8)

    def leaf_of(self, points: np.ndarray) -> np.ndarray:
        out = np.zeros(len(points), np.int64)
        if len(points):
            K.sample_leaves(np.ascontiguousarray(points, dtype=np.float64), self.tree,
                            self.head, out)
        return out

    # passes ---------------------------------------------------------------------------------
    def light_lists(self, L: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """CSR lists (start, count, light indices) of the lights that may reach each face."""
        ng = len(self.faces)
        if len(L) == 0 or ng == 0:
            return np.zeros(ng, np.int64), np.zeros(ng, np.int64), np.zeros(0, np.int64)
        if self.has_vis:
            leaf = L[:, K.L_LEAF].astype(np.int64)
            # lights in liquid are seen past the PVS, as faces in liquid see past it
            inside = (leaf > 0) & (leaf <= self.nvis) & ~self.liquid_leaf[leaf]
            always = np.flatnonzero(~inside).astype(np.int64)
            sel = np.flatnonzero(inside)
            items = sel[np.argsort(leaf[sel], kind="stable")].astype(np.int64)
            leaf_start = np.searchsorted(leaf[items], np.arange(self.nvis + 2)).astype(np.int64)
            args = (self.bmin, self.bmax, self.g_normal, self.g_dist, self.vbits, self.vall,
                    self.nvis, L, leaf_start, items, always)
            return _csr_lists(K.light_lists_pvs, args, ng)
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
        args = (self.bmin, self.bmax, self.g_normal, self.g_dist, self.vbits, self.vall,
                self.nvis, L, lo, csize, dims, cell_start, items, rmax)
        return _csr_lists(K.light_lists, args, ng)

    def _chunks(self, step: str, work: np.ndarray):
        """Yield shuffled chunks of group indices, with a progress bar over them."""
        order = np.flatnonzero(work > 0)
        # heaviest first in shuffled chunks: both threads get a mix of big and small faces
        self.rng.shuffle(order)
        nchunks = max(1, min(CHUNKS, len(order)))
        parts = np.array_split(order, nchunks) if len(order) else []
        self.reporter.begin(step, total=len(parts))
        try:
            for part in parts:
                yield np.ascontiguousarray(part, dtype=np.int64)
                self.reporter.advance(1)
        finally:
            self.reporter.end()

    def gather(self, step: str, L: np.ndarray, first: np.ndarray, count: np.ndarray,
               pos: np.ndarray, out: np.ndarray, mode: int, gate: float) -> None:
        start, lcount, idx = self.light_lists(L)
        rays = np.zeros(len(self.faces), np.int64)
        for part in self._chunks(step, lcount * count if len(L) else lcount):
            K.gather(part, first, count, self.faces, self.normal, pos, start, lcount, idx, L,
                     self.tree, self.head, mode, gate, out, rays)
        self.rays += int(rays.sum())

    def gather_sun(self, step: str, suns: np.ndarray, out: np.ndarray) -> None:
        rays = np.zeros(len(self.faces), np.int64)
        for part in self._chunks(step, self.scount):
            K.gather_sun(part, self.sfirst, self.scount, self.faces, self.normal, self.spos,
                         suns, self.skydist, self.tree, self.head, out, rays)
        self.rays += int(rays.sum())

    def patches(self, faces_mask: np.ndarray, light: np.ndarray, block: int):
        """Patches over the chosen groups: (positions, light, area, face ids)."""
        sel = np.flatnonzero(faces_mask)
        if len(sel) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64)
        faces = self.faces[sel]
        lfirst = self.lfirst[sel]
        ex = self.extents[faces]
        maxp = int((((ex[:, 0] + block) // block) * ((ex[:, 1] + block) // block)).sum()) + 1
        pos = np.zeros((maxp, 3))
        plight = np.zeros((maxp, 3))
        parea = np.zeros(maxp)
        pface = np.zeros(maxp, np.int64)
        n = K.make_patches(faces, lfirst, self.extents, self.lpos, self.inside,
                           np.ascontiguousarray(light), self.area, self.centroid, self.normal,
                           block, pos, plight, parea, pface)
        return pos[:n], plight[:n], parea[:n], pface[:n]

    def glow_patches(self, face_ids: np.ndarray, rgb: np.ndarray):
        """Emitting patches over glowing faces, lit or not (lava and water have no lightmap
        but can glow): sample grids of their own, cut into GLOW_BLOCK patches."""
        ex = self.extents[face_ids]
        cnt = (ex[:, 0] + 1) * (ex[:, 1] + 1)
        first = np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.int64)
        pos = np.zeros((int(cnt.sum()), 3))
        fixed = np.zeros(len(face_ids), np.int64)
        K.sample_points(face_ids, first, self.texmins, self.extents, self.mid, self.inv,
                        self.fdist, self.normal, self.tex_vecs, self.f_texinfo, 1, self.tree,
                        self.head, pos, fixed)
        inside = np.zeros(len(pos), np.uint8)
        K.inside_face(face_ids, first, self.texmins, self.extents, self.f_firstedge,
                      self.f_numedges, self.f_texinfo, self.surfedges, self.edge_v,
                      self.verts, self.tex_vecs, inside)
        light = np.repeat(rgb, cnt, axis=0)
        maxp = int((((ex[:, 0] + GLOW_BLOCK) // GLOW_BLOCK)
                    * ((ex[:, 1] + GLOW_BLOCK) // GLOW_BLOCK)).sum()) + 1
        ppos = np.zeros((maxp, 3))
        plight = np.zeros((maxp, 3))
        parea = np.zeros(maxp)
        pface = np.zeros(maxp, np.int64)
        n = K.make_patches(face_ids, first, self.extents, pos, inside, light, self.area,
                           self.centroid, self.normal, GLOW_BLOCK, ppos, plight, parea, pface)
        return ppos[:n], plight[:n], parea[:n], pface[:n]

    def area_rows(self, pos, radiosity, area, face, gate) -> np.ndarray:
        """Light-table rows for emitting patches."""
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
        L[:, K.L_NX:K.L_NZ + 1] = self.normal[face]
        L[:, K.L_AREA] = area
        L[:, K.L_LEAF] = self.leaf_of(pos)
        return L


def light_bsp(bsp_path: str | os.PathLike, *, bounce: int | None = None, extra: bool = False,
              lights_file: str | os.PathLike | None = None, threads: int | None = None,
              reporter: Reporter | None = None, extra4: bool = False,
              worldspawn: dict[str, str] | None = None) -> LightResult:
    """Light a compiled level in place: lighting lump, face styles and offsets, LEVEL.lit.

    `bounce` is the number of radiosity passes (None: worldspawn `_bounce`, else 1);
    `extra` takes four samples a luxel (`extra4` sixteen); `lights_file` names the glowing
    textures (else lights.rad beside the level, then LEVEL.rad); `threads` caps the cores
    used; `worldspawn` keys override the level's for this run (ericw's `-dist 2`).
    """
    reporter = reporter or Reporter()
    bsp_path = Path(bsp_path)
    t_start = time.perf_counter()
    bsp = read_bsp(bsp_path)
    if len(bsp.models) == 0:
        raise BrushworkError("level has no models (not a compiled level?)", str(bsp_path))
    glow = lights_for_level(bsp_path, lights_file)
    if threads is not None and threads < 1:
        raise BrushworkError(f"--threads must be at least 1, not {threads}")
    if bounce is not None and bounce < 0:
        raise BrushworkError(f"--bounce must be 0 or more, not {bounce}")
    before = numba.get_num_threads()
    if threads is not None:
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        return _light(bsp, bsp_path, glow, bounce, 4 if extra4 else 2 if extra else 1,
                      reporter, t_start, worldspawn or {})
    finally:
        numba.set_num_threads(before)


def _light(bsp: Bsp, bsp_path: Path, glow: dict[str, GlowTexture], bounce: int | None,
           oversample: int, reporter: Reporter, t_start: float,
           worldspawn: dict[str, str]) -> LightResult:
    ents = bsp.entity_list()
    world = dict(ents[0]) if ents else {}
    if ents and worldspawn:
        ents[0].update(worldspawn)
    lv = parse_lights(ents, reporter)
    if ents:
        ents[0] = world  # the overrides are for this run, not written into the level
    if bounce is None:
        bounce = lv.bounce_key if lv.bounce_key is not None else 1
    bounce = max(bounce, 0)
    if lv.entities_changed:
        bsp.entities = unparse_entities(ents)

    times: dict[str, float] = {}
    t0 = time.perf_counter()
    lt = _Lighter(bsp, reporter, oversample)
    reporter.begin("sample points")
    lt.setup()
    lt.visibility()
    reporter.end()
    times["setup"] = time.perf_counter() - t0

    # Style slots: 0 is style 0; others in order of first use.
    styles = [0]
    for st in [int(r[K.L_SLOT]) for r in lv.rows] + [int(r[8]) for r in lv.suns]:
        if st not in styles:
            styles.append(st)
    slot_of = {st: i for i, st in enumerate(styles)}
    for row in lv.rows:
        row[K.L_SLOT] = slot_of[int(row[K.L_SLOT])]
    for row in lv.suns:
        row[8] = slot_of[int(row[8])]
    nslots = len(styles)
    nsamp = int(lt.scount.sum())
    direct = np.zeros((nslots, nsamp, 3))

    positive = [r for r in lv.rows if r[K.L_VALUE] > 0 and r[K.L_FORMULA] != K.F_LOCALMIN]
    negative = [r for r in lv.rows if r[K.L_VALUE] < 0 and r[K.L_FORMULA] != K.F_LOCALMIN]
    localmin = [r for r in lv.rows if r[K.L_FORMULA] == K.F_LOCALMIN and r[K.L_VALUE] > 0]

    def table(rows: list[np.ndarray]) -> np.ndarray:
        if not rows:
            return np.zeros((0, K.L_COLS))
        L = np.array(rows)
        L[:, K.L_LEAF] = lt.leaf_of(L[:, 0:3])
        return L

    if lv.rows:
        where = lt.leaf_of(np.array(lv.rows)[:, 0:3])
        stuck = int((bsp.leaves["contents"][where] == SOLID).sum())
        if stuck:
            reporter.warning(f"{stuck} lights are inside solid and light nothing")

    t0 = time.perf_counter()
    lt.gather("direct light", table(positive), lt.sfirst, lt.scount, lt.spos, direct,
              K.MODE_ADD, GATE)
    if lv.suns:
        lt.gather_sun("sunlight", np.array(lv.suns), direct)
    # glowing textures: any face with a usable texture projection, lightmapped or not
    names = texture_names(bsp)
    lit_index = np.full(len(bsp.faces), -1, np.int64)
    lit_index[lt.faces] = np.arange(len(lt.faces))
    glow_ids, glow_rgb_list = [], []
    for f in np.flatnonzero((lt.valid != 2) & (lt.f_numedges >= 3)):
        mt = int(bsp.texinfo["miptex"][lt.f_texinfo[f]])
        name = names[mt].lower() if 0 <= mt < len(names) else ""
        g: GlowTexture | None = glow.get(name)
        if g is not None and g.intensity > 0:
            glow_ids.append(f)
            glow_rgb_list.append(np.array(g.color) * g.intensity)
    nglow = 0
    if glow_ids:
        gids = np.array(glow_ids, np.int64)
        grgb = np.array(glow_rgb_list)
        gpos, glight, garea, gface = lt.glow_patches(gids, grgb)
        G = lt.area_rows(gpos, glight, garea, gface, GLOW_GATE)
        nglow = len(G)
        lt.gather("glowing surfaces", G, lt.sfirst, lt.scount, lt.spos, direct, K.MODE_ADD,
                  GLOW_GATE)
    times["direct"] = time.perf_counter() - t0

    if lt.os > 1:
        lux = np.zeros((nslots, lt.nlux, 3))
        K.downsample(lt.faces, lt.sfirst, lt.lfirst, lt.extents, lt.os, direct, lux)
    else:
        lux = direct
    # What bounces: direct light of style 0 before any minimum is applied.
    emitted = lux[0].copy()

    # minimum light, glowing faces' own light, local minlights, negative lights
    if glow_ids:
        # a glowing face is at least as bright as its own light
        own = lit_index[gids]
        for j, rgb in zip(own, grgb):
            if j >= 0:
                seg = lux[0, lt.lfirst[j]:lt.lfirst[j] + lt.lcount[j]]
                np.maximum(seg, rgb, out=seg)
    if lv.minlight > 0:
        np.maximum(lux[0], lv.minlight * np.array(lv.minlight_color), out=lux[0])
    if localmin:
        lt.gather("local minimum light", table(localmin), lt.lfirst, lt.lcount, lt.lpos, lux,
                  K.MODE_MAX, 0.0)
    if negative:
        lt.gather("negative lights", table(negative), lt.lfirst, lt.lcount, lt.lpos, lux,
                  K.MODE_ADD, GATE)

    # radiosity
    nbounce_patches = 0
    if bounce > 0 and lt.nlux:
        t0 = time.perf_counter()
        refl = texture_colors(bsp)
        face_refl = refl[np.clip(bsp.texinfo["miptex"][lt.f_texinfo], 0, len(refl) - 1)]
        world = lt.world_face[lt.faces]
        ex = lt.extents[lt.faces]
        ccount = np.array([K.coarse_size(int(a) + 1) * K.coarse_size(int(b) + 1)
                           for a, b in ex], np.int64)
        cfirst = np.concatenate([[0], np.cumsum(ccount)[:-1]]).astype(np.int64)
        cpos = np.zeros((int(ccount.sum()), 3))
        K.pick_coarse(lt.faces, lt.lfirst, cfirst, lt.extents, lt.lpos, cpos)
        incoming = emitted
        for b in range(bounce):
            ppos, plight, parea, pface = lt.patches(world, incoming, BOUNCE_BLOCK)
            radiosity = plight * face_refl[pface] * lv.bouncescale
            P = lt.area_rows(ppos, radiosity, parea, pface, BOUNCE_GATE)
            nbounce_patches += len(P)
            coarse = np.zeros((1, len(cpos), 3))
            lt.gather(f"bounce {b + 1}", P, cfirst, ccount, cpos, coarse, K.MODE_ADD,
                      BOUNCE_GATE)
            got = np.zeros((lt.nlux, 3))
            K.upsample(lt.faces, lt.lfirst, cfirst, lt.extents, coarse[0], got)
            lux[0] += got
            incoming = got
        times["bounce"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    reporter.begin("write")
    lighting, lit = _assemble(bsp, lt, lux, styles, lv.rangescale, lv.gamma, reporter)
    bsp.lighting = lighting
    lit_path = bsp_path.with_suffix(".lit")
    write_lit(lit_path, lit)
    write_bsp(bsp_path, bsp)
    reporter.end()
    times["write"] = time.perf_counter() - t0
    times["total"] = time.perf_counter() - t_start

    summary = Summary("light")
    summary.add("faces lit", f"{len(lt.faces)} of {len(bsp.faces)}")
    summary.add("luxels", lt.nlux)
    if lt.os > 1:
        summary.add("samples (-extra)", nsamp)
    summary.add("lights", len(lv.rows) + len(lv.suns))
    if nglow:
        summary.add("glowing patches", nglow)
    summary.add("bounces", bounce)
    if bounce:
        summary.add("bounce patches", nbounce_patches)
    summary.add("rays", f"{lt.rays:,}")
    for name, secs in times.items():
        summary.add(f"time {name}", f"{secs:.2f} s")
    summary.add("lighting lump", f"{len(lighting):,} bytes")
    return LightResult(bsp_path=bsp_path, lit_path=lit_path, faces=len(bsp.faces),
                       lit_faces=len(lt.faces), luxels=lt.nlux, rays=lt.rays,
                       lights=len(lv.rows) + len(lv.suns), glow_patches=nglow,
                       bounce_patches=nbounce_patches, bounces=bounce, pass_times=times,
                       warnings=list(reporter.warnings), summary=summary)


def finish_colors(lux: np.ndarray, rangescale: float, gamma: float) -> np.ndarray:
    """Light units to stored values: negatives cut, times `_range`, then worldspawn `_gamma`
    (above 1 brightens), not yet clamped."""
    col = np.maximum(lux, 0.0) * rangescale
    if gamma != 1.0:
        col = np.power(col / 255.0, 1.0 / gamma) * 255.0
    return col


def _assemble(bsp: Bsp, lt: _Lighter, lux: np.ndarray, styles: list[int], rangescale: float,
              gamma: float, reporter: Reporter) -> tuple[bytes, np.ndarray]:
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
    if lt.nlux == 0:
        return b"", np.zeros((0, 3), np.uint8)
    nslots = len(styles)
    col = finish_colors(lux, rangescale, gamma)           # (slots, luxels, 3)
    bright = col.mean(axis=2)
    maxb = np.maximum.reduceat(bright, lt.lfirst, axis=1)
    avgb = np.add.reduceat(bright, lt.lfirst, axis=1) / lt.lcount
    used = maxb >= 1.0
    # rank of each used slot among its face's styles, brightest first
    key = np.where(used, -avgb, np.inf)
    order = np.argsort(key, axis=0, kind="stable")
    rank_of = np.empty_like(order)
    np.put_along_axis(rank_of, order, np.arange(nslots)[:, None].repeat(len(lt.faces), 1),
                      axis=0)
    over = used.sum(axis=0) > MAX_STYLES
    if over.any():
        reporter.warning(f"{int(over.sum())} faces are reached by more than {MAX_STYLES} "
                         f"light styles; the faintest are left out")
    used &= rank_of < MAX_STYLES
    nstyles = used.sum(axis=0)
    sizes = lt.lcount * nstyles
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
        face_styles[lt.faces[faces_with], rank] = styles[slot]
        n = lt.lcount[faces_with]
        src = np.repeat(lt.lfirst[faces_with], n) + _ramp(n)
        dst = np.repeat(ofs[faces_with] + rank * lt.lcount[faces_with], n) + _ramp(n)
        c = col[slot, src]
        peak = c.max(axis=1, keepdims=True)
        c = np.where(peak > 255.0, c * (255.0 / np.maximum(peak, 1e-9)), c) + 1e-4
        out_rgb[dst] = np.clip(c, 0, 255).astype(np.uint8)
        out_mono[dst] = np.clip(c.max(axis=1), 0, 255).astype(np.uint8)
    bsp.faces["styles"] = face_styles
    lightofs = np.full(nf, -1, np.int64)
    has = nstyles > 0
    lightofs[lt.faces[has]] = ofs[has]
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
                        help="radiosity passes; -bounce alone is 1 (default: worldspawn "
                        "_bounce, else 1)")
    parser.add_argument("-extra", "--extra", action="store_true",
                        help="four samples a luxel, for smoother shadow edges")
    parser.add_argument("-extra4", "--extra4", action="store_true",
                        help="sixteen samples a luxel")
    parser.add_argument("-radlights", "--lights", dest="lights", metavar="FILE", default=None,
                        help="glowing textures file (default: lights.rad, then LEVEL.rad)")
    parser.add_argument("-lit", "--lit", action="store_true",
                        help="write LEVEL.lit (always done; taken for ericw's command lines)")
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


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    result = light_bsp(args.bsp, bounce=args.bounce, extra=args.extra, extra4=args.extra4,
                       lights_file=args.lights, threads=args.threads, reporter=reporter,
                       worldspawn=worldspawn_from(args))
    show = getattr(reporter, "summary", None)
    if callable(show):
        show(result.summary)
    reporter.info(f"wrote {result.bsp_path}, {result.lit_path}")
    return 0
