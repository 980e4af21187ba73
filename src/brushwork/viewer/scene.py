"""A compiled level turned into arrays a GPU can draw, with no GPU in sight.

Everything here is plain numpy so tests can check it without a GL context: textures in the
palette's colours (or from image files beside the level), the lightmaps packed into one
atlas, and one vertex per face corner with its texture and lightmap coordinates. Triangles
are sorted by texture so the renderer draws each texture's visible faces with one call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import Bsp
from brushwork.formats.contents import TEX_SPECIAL, texture_kind
from brushwork.formats.keyvalues import key_number, key_vector
from brushwork.formats.litfile import read_lit
from brushwork.geometry.bsputil import LUXEL, lightmap_extents, load_palette, ranges
from brushwork.progress import Reporter

FULLBRIGHT = 128  # the lightmap value that leaves a texture exactly as painted
FIRST_FULLBRIGHT = 224  # palette entries from here on glow: drawn without the lightmap
FULLBRIGHT_ALPHA = 127  # just under half, so the shader reads it as wholly glowing
HIDDEN_KINDS = ("clip", "skip", "trigger", "hint", "origin")

# Draw kinds: how the shader treats a texture.
KIND_NORMAL, KIND_SKY, KIND_LIQUID, KIND_FENCE = 0, 1, 2, 3


@dataclass
class TextureImage:
    """One texture ready to upload. `width`/`height` are the sizes texture coordinates are
    measured in (the BSP's), which an image file replacing it need not share."""

    name: str
    kind: int
    width: int
    height: int
    rgba: np.ndarray  # (h, w, 4) uint8; for sky the back layer
    front: np.ndarray | None = None  # sky only: the front layer, alpha 0 where see-through
    source: str = "bsp"  # 'bsp', an image file's path, or 'missing'

    @property
    def average(self) -> np.ndarray:
        """Mean RGB in 0..1, e.g. for a flat sky colour."""
        return self.rgba[..., :3].reshape(-1, 3).mean(axis=0) / 255.0


@dataclass
class Lightmaps:
    """All faces' lightmaps in one RGB atlas. `rects[f]` = (x, y, w, h), luxels."""

    atlas: np.ndarray  # (H, W, 3) uint8; 128 = texture as painted, 255 = twice as bright
    rects: np.ndarray  # (faces, 4) int32
    own: np.ndarray  # (faces,) bool: the face has a lightmap of its own in the atlas
    lit: bool  # False when the level has no light data at all (drawn full bright)
    coloured: bool  # True when the colours came from a .lit file
    bad_faces: int = 0  # faces whose lightmap lies outside the lighting data (drawn black)


@dataclass
class Scene:
    """GPU-ready arrays for a level. Vertices are per face corner; triangles by texture."""

    positions: np.ndarray  # (V, 3) float32, world units
    tex_uv: np.ndarray  # (V, 2) float32, in texture repeats
    light_uv: np.ndarray  # (V, 2) float32, 0..1 over the atlas
    triangles: np.ndarray  # (T, 3) uint32 vertex indices, sorted by group then face
    tri_face: np.ndarray  # (T,) int32
    tri_group: np.ndarray  # (T,) int32, index into `textures`
    face_group: np.ndarray  # (F,) int32; -1 for faces never drawn
    face_model: np.ndarray  # (F,) int32
    face_mins: np.ndarray  # (F, 3) float32
    face_maxs: np.ndarray  # (F, 3) float32
    textures: list[TextureImage]
    lightmaps: Lightmaps
    model_faces: list[np.ndarray] = field(default_factory=list)  # drawn bmodel faces by model
    camera_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    camera_yaw: float = 0.0

    @property
    def drawn_faces(self) -> int:
        return int((self.face_group >= 0).sum())


# Textures ------------------------------------------------------------------------------------
def _checker(name: str, size: int = 64) -> np.ndarray:
    y, x = np.mgrid[0:size, 0:size]
    on = ((x // 8) + (y // 8)) % 2 == 0
    img = np.zeros((size, size, 4), dtype=np.uint8)
    img[on] = (200, 200, 200, 255)
    img[~on] = (200, 0, 200, 255)
    return img


def _is_stand_in(tex) -> bool:
    from brushwork.formats.miptex import stand_in

    if not tex.mips or tex.width % 8 or tex.height % 8:
        return False
    return tex.mips[0] == stand_in(tex.name, tex.width, tex.height).mips[0]


def _tinted_checker(name: str, width: int, height: int) -> np.ndarray:
    import colorsys
    import zlib

    hue = (zlib.crc32(name.lower().encode("latin-1")) % 360) / 360.0
    light = np.array(colorsys.hsv_to_rgb(hue, 0.55, 0.85)) * 255
    dark = light * 0.6
    y, x = np.mgrid[0:height, 0:width]
    on = ((x // 8) + (y // 8)) % 2 == 0
    img = np.empty((height, width, 4), dtype=np.uint8)
    img[..., :3] = np.where(on[..., None], light, dark).astype(np.uint8)
    img[..., 3] = 255
    return img


def _override_candidates(level_dir: Path, level_name: str, name: str) -> list[Path]:
    # Engines that take replacement textures spell a leading '*' as '#' in file names.
    names = {name, name.lower(), name.replace("*", "#"), name.lower().replace("*", "#")}
    out = []
    for folder in (level_dir / "textures" / level_name, level_dir / "textures"):
        for n in sorted(names):
            for ext in (".png", ".tga", ".PNG", ".TGA"):
                out.append(folder / (n + ext))
    return out


def _load_image(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGBA"), dtype=np.uint8).copy()
    except OSError as exc:
        raise BrushworkError(f"cannot read texture image: {exc}", str(path)) from None


def build_textures(bsp: Bsp, palette: np.ndarray, level_dir: Path | None = None,
                   level_name: str = "") -> list[TextureImage]:
    """One TextureImage per entry of the textures lump (a checkerboard where one is missing)."""
    out: list[TextureImage] = []
    for i, tex in enumerate(bsp.textures):
        name = tex.name if tex is not None else f"missing{i}"
        kind_name = texture_kind(name)
        kind = {"sky": KIND_SKY, "water": KIND_LIQUID, "slime": KIND_LIQUID,
                "lava": KIND_LIQUID}.get(kind_name, KIND_NORMAL)
        if name.startswith("{"):
            kind = KIND_FENCE
        width = tex.width if tex is not None and tex.width > 0 else 64
        height = tex.height if tex is not None and tex.height > 0 else 64
        rgba = None
        source = "bsp"
        if level_dir is not None:
            for cand in _override_candidates(level_dir, level_name, name):
                if cand.is_file():
                    rgba = _load_image(cand)
                    if kind != KIND_FENCE:
                        rgba[..., 3] = 255
                    source = str(cand)
                    break
        front = None
        if rgba is None and tex is not None and tex.mips:
            idx = np.frombuffer(tex.mips[0], dtype=np.uint8)
            if len(idx) >= width * height:
                idx = idx[:width * height].reshape(height, width)
                pal = palette
                if tex.palette is not None and len(tex.palette) >= 768:
                    pal = np.frombuffer(tex.palette[:768], dtype=np.uint8).reshape(256, 3)
                rgba = np.empty((height, width, 4), dtype=np.uint8)
                rgba[..., :3] = pal[idx]
                # Alpha tells the shader how a texel takes light: 255 lit, FULLBRIGHT_ALPHA
                # glowing (Quake's last 32 colours ignore the lightmap), 0 see-through.
                rgba[..., 3] = np.where(idx >= FIRST_FULLBRIGHT, FULLBRIGHT_ALPHA, 255)
                if kind == KIND_FENCE:
                    rgba[..., 3] = np.where(idx == 255, 0, 255)
                if kind == KIND_SKY and width >= 2:
                    # Quake sky: the right half is the far layer, the left half the near one
                    # with colour 0 see-through (255 too, as newer skies and engines use it).
                    half = width // 2
                    front = rgba[:, :half].copy()
                    near = idx[:, :half]
                    front[..., 3] = np.where((near == 0) | (near == 255), 0, 255)
                    rgba = rgba[:, half:2 * half].copy()
        if rgba is None:
            rgba = _checker(name)
            source = "missing"
        elif source == "bsp" and tex is not None and _is_stand_in(tex):
            # The compiler's checkerboard for a texture no wad had: tint it by name so the
            # surfaces of different textures can be told apart.
            rgba = _tinted_checker(name, width, height)
            source = "stand-in"
        if kind == KIND_SKY and front is None:
            front = rgba.copy()
            front[..., 3] = 0
        out.append(TextureImage(name=name, kind=kind, width=width, height=height, rgba=rgba,
                                front=front, source=source))
    return out


# Face geometry -------------------------------------------------------------------------------
def face_corners(bsp: Bsp) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All faces' polygons at once: (corner positions float64, corner face ids, first corner
    of each face)."""
    n = bsp.faces["numedges"].astype(np.int64)
    se_idx = ranges(bsp.faces["firstedge"], n)
    if len(se_idx) and (se_idx.max() >= len(bsp.surfedges) or se_idx.min() < 0):
        raise BrushworkError("a face's edges lie outside the surfedges lump")
    se = bsp.surfedges[se_idx].astype(np.int64)
    ev = bsp.edges["v"]
    if len(se) and np.abs(se).max() >= len(ev):
        raise BrushworkError("a surfedge names an edge that does not exist")
    vi = np.where(se >= 0, ev[np.abs(se), 0], ev[np.abs(se), 1]).astype(np.int64)
    if len(vi) and vi.max() >= len(bsp.vertices):
        raise BrushworkError("an edge names a vertex that does not exist")
    pos = bsp.vertices["point"][vi].astype(np.float64)
    fid = np.repeat(np.arange(len(n)), n)
    first = np.cumsum(n) - n
    return pos, fid, first


def face_extents(bsp: Bsp, pos: np.ndarray, fid: np.ndarray, first: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per corner texture coordinates (s, t) in texels, and per face the lightmap's origin in
    luxels and its size in luxels (`bsputil.lightmap_extents`, plus one)."""
    ti = bsp.faces["texinfo"].astype(np.int64)
    ti = np.clip(ti, 0, max(len(bsp.texinfo) - 1, 0))
    vecs = bsp.texinfo["vecs"].astype(np.float64)[ti]  # (F, 2, 4)
    cv = vecs[fid]  # (C, 2, 4)
    st = np.einsum("cij,cj->ci", cv[:, :, :3], pos) + cv[:, :, 3]
    nonempty = bsp.faces["numedges"] > 0
    F = len(bsp.faces)
    lo = np.zeros((F, 2))
    hi = np.zeros((F, 2))
    if len(st):
        starts = np.minimum(first, len(st) - 1)
        lo[:] = np.minimum.reduceat(st, starts, axis=0)
        hi[:] = np.maximum.reduceat(st, starts, axis=0)
    lo[~nonempty] = 0
    hi[~nonempty] = 0
    origin = np.zeros((F, 2), np.int64)
    extents = np.zeros((F, 2), np.int64)
    lightmap_extents(lo, hi, origin, extents)
    return st, origin, extents + 1


# Lightmaps -----------------------------------------------------------------------------------
def pack_shelves(widths: np.ndarray, heights: np.ndarray, atlas_width: int,
                 gutter: int = 1) -> tuple[np.ndarray, np.ndarray, int]:
    """Place rectangles on shelves, tallest first: (x, y, atlas height). Shelf packing wastes
    a little room but is quick and predictable, which is what a viewer wants."""
    n = len(widths)
    xs = np.zeros(n, dtype=np.int64)
    ys = np.zeros(n, dtype=np.int64)
    order = np.lexsort((-widths, -heights))
    x = y = shelf_h = 0
    for i in order.tolist():
        w = int(widths[i]) + gutter
        h = int(heights[i]) + gutter
        if x + w > atlas_width and x > 0:
            y += shelf_h
            x = 0
            shelf_h = 0
        xs[i] = x
        ys[i] = y
        x += w
        shelf_h = max(shelf_h, h)
    return xs, ys, y + shelf_h


def build_lightmaps(bsp: Bsp, origin: np.ndarray, size: np.ndarray,
                    lit_rgb: np.ndarray | None = None, fullbright: bool = False) -> Lightmaps:
    """Pack every lit face's lightmap, its styles summed at their normal value, in one atlas.

    Faces that are not lit (sky, liquids, or the whole level when it has no light data) point
    at a block of FULLBRIGHT; lit-level faces without samples point at a black block.
    """
    F = len(bsp.faces)
    if lit_rgb is not None:
        samples = lit_rgb
    else:
        samples = np.frombuffer(bsp.lighting, dtype=np.uint8).reshape(-1, 1)
    level_lit = len(samples) > 0 and not fullbright
    styles = bsp.faces["styles"]
    nstyles = np.zeros(F, dtype=np.int64)
    for k in range(4):  # styles are used from the front; the first 255 ends the list
        nstyles += np.all(styles[:, :k + 1] != 255, axis=1)
    ti = np.clip(bsp.faces["texinfo"].astype(np.int64), 0, max(len(bsp.texinfo) - 1, 0))
    special = (bsp.texinfo["flags"][ti] & TEX_SPECIAL) != 0 if len(bsp.texinfo) else \
        np.zeros(F, bool)
    w = size[:, 0].clip(1)
    h = size[:, 1].clip(1)
    ofs = bsp.faces["lightofs"].astype(np.int64)
    has = level_lit & ~special & (ofs >= 0) & (nstyles > 0)
    too_far = has & (ofs + w * h * nstyles > len(samples))
    bad = int(too_far.sum())
    has &= ~too_far

    # Two reserved 2x2 blocks first: full bright and black.
    widths = np.concatenate([[2, 2], w[has]])
    heights = np.concatenate([[2, 2], h[has]])
    area = int(((widths + 1) * (heights + 1)).sum())
    atlas_w = 64
    while atlas_w * atlas_w < area * 1.15 and atlas_w < 8192:
        atlas_w *= 2
    xs, ys, atlas_h = pack_shelves(widths, heights, atlas_w)
    atlas_h = max(4, 1 << max(0, math.ceil(math.log2(max(atlas_h, 1)))))
    atlas = np.zeros((atlas_h, atlas_w, 3), dtype=np.uint8)
    atlas[ys[0]:ys[0] + 2, xs[0]:xs[0] + 2] = FULLBRIGHT
    rects = np.zeros((F, 4), dtype=np.int32)
    unlit_block = 0 if not level_lit else 1
    rects[:, 0] = xs[unlit_block]
    rects[:, 1] = ys[unlit_block]
    rects[:, 2:] = 2
    # Faces a lit level does not light (special textures) stay full bright.
    rects[special, 0] = xs[0]
    rects[special, 1] = ys[0]
    lit_faces = np.nonzero(has)[0]
    rects[lit_faces, 0] = xs[2:]
    rects[lit_faces, 1] = ys[2:]
    rects[lit_faces, 2] = w[has]
    rects[lit_faces, 3] = h[has]

    if len(lit_faces):
        fw, fh, fo, fn = w[has], h[has], ofs[has], nstyles[has]
        count = fw * fh
        local = ranges(np.zeros(len(count), np.int64), count)
        owner = np.repeat(np.arange(len(count)), count)
        ax = xs[2:][owner] + local % fw[owner]
        ay = ys[2:][owner] + local // fw[owner]
        total = np.zeros((len(local), 3), dtype=np.int32)
        base = fo[owner] + local
        for k in range(4):
            use = fn[owner] > k
            if not use.any():
                break
            src = samples[base[use] + k * count[owner][use]].astype(np.int32)
            total[use] += src  # broadcasts mono (n, 1) to RGB
        atlas[ay, ax] = np.clip(total, 0, 255).astype(np.uint8)
    return Lightmaps(atlas=atlas, rects=rects, own=has, lit=level_lit, coloured=lit_rgb is not None,
                     bad_faces=bad)


# Scene ---------------------------------------------------------------------------------------
def _entity_origin(ent: dict[str, str]) -> np.ndarray:
    return np.array(key_vector(ent, "origin") or (0.0, 0.0, 0.0))


def start_camera(bsp: Bsp, path: Path | None = None) -> tuple[np.ndarray, float]:
    """Where a player would stand: info_player_start's origin at eye height, facing its angle.
    A level without one starts at the centre of the world's bounds."""
    ents = bsp.entity_list(path)
    for cls in ("info_player_start", "info_player_deathmatch", "info_player_coop",
                "info_player_start2"):
        for ent in ents:
            if ent.get("classname") == cls and "origin" in ent:
                yaw = key_number(ent, "angle", 0.0)
                return _entity_origin(ent) + (0.0, 0.0, 22.0), yaw
    if len(bsp.models):
        m = bsp.models[0]
        return (m["mins"].astype(np.float64) + m["maxs"]) / 2, 0.0
    return np.zeros(3), 0.0


def _model_offsets(bsp: Bsp, path: Path | None) -> tuple[dict[int, np.ndarray], set[int]]:
    """Which brush models entities place (and where) and which are never drawn (triggers)."""
    placed: dict[int, np.ndarray] = {}
    hidden: set[int] = set()
    for ent in bsp.entity_list(path):
        model = ent.get("model", "")
        if not model.startswith("*"):
            continue
        try:
            mi = int(model[1:])
        except ValueError:
            continue
        cls = ent.get("classname", "")
        if cls.startswith("trigger_") or cls in ("func_illusionary_hidden",):
            hidden.add(mi)
        placed[mi] = _entity_origin(ent)
    return placed, hidden


def build_scene(bsp: Bsp, *, palette: np.ndarray | None = None, level_path: Path | None = None,
                lit: bool = True, fullbright: bool = False,
                reporter: Reporter | None = None) -> Scene:
    """Turn a level into drawable arrays. `level_path` locates LEVEL.lit and textures/."""
    reporter = reporter or Reporter()
    palette = load_palette() if palette is None else palette
    level_dir = level_path.parent if level_path is not None else None
    level_name = level_path.stem if level_path is not None else ""

    reporter.begin("textures", None)
    textures = build_textures(bsp, palette, level_dir, level_name)
    missing_group = len(textures)
    textures.append(TextureImage(name="(missing)", kind=KIND_NORMAL, width=64, height=64,
                                 rgba=_checker("missing"), source="missing"))
    reporter.end()

    reporter.begin("faces", None)
    pos, fid, first = face_corners(bsp)
    st, origin, size = face_extents(bsp, pos, fid, first)
    F = len(bsp.faces)

    # Which faces are drawn, and with which texture.
    ti = bsp.faces["texinfo"].astype(np.int64)
    ok_ti = (ti >= 0) & (ti < len(bsp.texinfo))
    miptex = np.full(F, -1, dtype=np.int64)
    miptex[ok_ti] = bsp.texinfo["miptex"][ti[ok_ti]]
    group = np.where((miptex >= 0) & (miptex < len(bsp.textures)), miptex, missing_group)
    hidden_tex = np.array([texture_kind(t.name) in HIDDEN_KINDS for t in textures] + [False])
    group = np.where(hidden_tex[group], -1, group)
    group[bsp.faces["numedges"] < 3] = -1

    face_model = np.full(F, -1, dtype=np.int64)
    placed, hidden_models = _model_offsets(bsp, level_path)
    offsets = np.zeros((F, 3))
    model_faces: list[np.ndarray] = []
    for mi, m in enumerate(bsp.models):
        a, n = int(m["firstface"]), int(m["numfaces"])
        sel = np.arange(max(a, 0), min(a + n, F))
        face_model[sel] = mi
        if mi > 0:
            if mi in hidden_models or mi not in placed:
                group[sel] = -1
            else:
                offsets[sel] = placed[mi]
        model_faces.append(sel[group[sel] >= 0] if mi > 0 else sel)
    group[face_model < 0] = -1
    reporter.end()

    reporter.begin("lightmaps", None)
    lit_rgb = None
    if lit and level_path is not None and bsp.lighting:
        lit_path = level_path.with_suffix(".lit")
        if lit_path.is_file():
            lit_rgb = read_lit(lit_path)
            if len(lit_rgb) != len(bsp.lighting):
                lit_rgb = None
                reporter.warning(f"{lit_path.name} does not match the level's light data; "
                                 "using the grey lightmaps")
    lightmaps = build_lightmaps(bsp, origin, size, lit_rgb, fullbright=fullbright)
    if lightmaps.bad_faces:
        reporter.warning(f"{lightmaps.bad_faces} faces have lightmaps outside the light data; "
                         "they are drawn black")
    reporter.end()

    # Per-corner vertex data.
    tw = np.array([t.width for t in textures], dtype=np.float64)
    th = np.array([t.height for t in textures], dtype=np.float64)
    g = np.where(group >= 0, group, missing_group)[fid]
    tex_uv = np.stack([st[:, 0] / tw[g], st[:, 1] / th[g]], axis=1)
    rect = lightmaps.rects[fid]
    lu = st / LUXEL - origin[fid]
    H, W = lightmaps.atlas.shape[:2]
    own = lightmaps.own[fid]
    # Luxel i covers texture-space [16 i, 16 (i + 1)); its sample sits at the texel centre.
    atlas_x = np.where(own, rect[:, 0] + np.clip(lu[:, 0], 0, rect[:, 2] - 1) + 0.5,
                       rect[:, 0] + 1.0)
    atlas_y = np.where(own, rect[:, 1] + np.clip(lu[:, 1], 0, rect[:, 3] - 1) + 0.5,
                       rect[:, 1] + 1.0)
    light_uv = np.stack([atlas_x / W, atlas_y / H], axis=1)
    positions = pos + offsets[fid]

    # Triangles: a fan per face, sorted by texture group.
    n = bsp.faces["numedges"].astype(np.int64)
    draw = group >= 0
    ntri = np.where(draw, np.maximum(n - 2, 0), 0)
    order = np.argsort(np.where(draw, group, 1 << 30), kind="stable")
    order = order[draw[order]]
    tri_face = np.repeat(order, ntri[order])
    k = ranges(np.ones(len(order), np.int64), ntri[order])
    base = first[tri_face]
    triangles = np.stack([base, base + k, base + k + 1], axis=1).astype(np.uint32)

    fmins = np.zeros((F, 3))
    fmaxs = np.zeros((F, 3))
    if len(positions):
        starts = np.minimum(first, len(positions) - 1)
        fmins[:] = np.minimum.reduceat(positions, starts, axis=0)
        fmaxs[:] = np.maximum.reduceat(positions, starts, axis=0)
    cam, yaw = start_camera(bsp, level_path)
    return Scene(positions=positions.astype(np.float32), tex_uv=tex_uv.astype(np.float32),
                 light_uv=light_uv.astype(np.float32), triangles=triangles,
                 tri_face=tri_face.astype(np.int32),
                 tri_group=group[tri_face].astype(np.int32), face_group=group.astype(np.int32),
                 face_model=face_model.astype(np.int32), face_mins=fmins.astype(np.float32),
                 face_maxs=fmaxs.astype(np.float32), textures=textures, lightmaps=lightmaps,
                 model_faces=model_faces, camera_pos=cam, camera_yaw=yaw)


# Overlays: portals and leak trail ------------------------------------------------------------
def portal_geometry(prt_path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A .prt file's portals as triangles (n, 3) and outline segments (m, 3) for drawing."""
    from brushwork.formats.prtfile import read_prt

    prt = read_prt(prt_path)
    tris: list[np.ndarray] = []
    lines: list[np.ndarray] = []
    for _, _, w in prt.portals:
        w = np.asarray(w, dtype=np.float64)
        if len(w) < 3:
            continue
        for k in range(1, len(w) - 1):
            tris.append(np.stack([w[0], w[k], w[k + 1]]))
        lines.append(np.stack([w, np.roll(w, -1, axis=0)], axis=1).reshape(-1, 3))
    t = np.concatenate(tris).astype(np.float32) if tris else np.zeros((0, 3), np.float32)
    ln = np.concatenate(lines).astype(np.float32) if lines else np.zeros((0, 3), np.float32)
    return t, ln
