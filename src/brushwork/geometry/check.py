"""Validate a compiled level (BSP29, BSP2, 2PSB) from any tool, as `bsputil --check` does.

`check_data` and `check_file` return a `Report` whose `problems` list says everything found
wrong, as typed `Problem` records; `brushwork check` prints them, and vis, light and the viewer
call `load_checked` before any kernel sees a file: kernels trust indices, so every index,
count and number that reaches one is checked here first. It runs before every stage, so it
is vectorised numpy throughout (PVS rows go through bsputil's decoder, one call per distinct
row): d8_lq_e1m1 takes about 60 ms of CPU (bench/bench_check.py).

Tolerances are meant for real files: other compilers round vertices to float32, weld them and
add T-junction points, so a face may sit a fraction of a unit off its plane or bend a little
at a collinear point; only defects beyond what any sound compiler leaves are problems.
"""

from __future__ import annotations

import enum
import os
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from brushwork.errors import BrushworkError, read_input
from brushwork.formats import bspfile
from brushwork.formats.bspfile import HEADER, LUMP_NAMES, Bsp
from brushwork.formats.contents import TEX_SPECIAL
from brushwork.formats.litfile import decode_lit
from brushwork.formats.miptex import HEADER as MIPTEX_HEADER
from brushwork.formats.prtfile import PortalFile
from brushwork.geometry.bsputil import decode_row, lightmap_extents, ranges, row_bytes

# Tolerances and bounds -------------------------------------------------------------------------
MAX_COORD = 1.0e6          # no engine's world reaches this far: beyond it a number is garbage
NORMAL_TOLERANCE = 1e-3    # |length - 1| of a plane normal (float32 planes are within 1e-6)
ON_PLANE = 0.5             # units a face corner may lie off its plane
CONCAVE = 0.5              # units a corner may bend inwards (collinear T-junction points)
TINY_AREA = 0.1            # square units below which a face's winding is rounding noise
NESTED = 1.0               # units a child's box may stick out of its parent's
MODEL_SHRINK = 2.0         # qbsp writes a model's box 1 unit inside its faces' on each side,
                           # so a flat one (a water sheet) has mins up to 2 above its maxs
MAX_TEXTURE = 4096         # texels along a side of a miptex; 65536 is garbage
LIGHTMAP_UNITS = 2000      # the widest lightmap (in texels) engines accept on a lit face
CONTENTS_MIN, CONTENTS_MAX = -14, -1   # empty .. current_down, what engines know


class Part(str, enum.Enum):
    """Which part of the files a problem is in: a stage that rewrites a part ignores it."""

    HEADER = "header"
    ENTITIES = "entities"
    PLANES = "planes"
    TEXTURES = "textures"
    VERTICES = "vertices"
    VISIBILITY = "visibility"
    NODES = "nodes"
    TEXINFO = "texinfo"
    FACES = "faces"
    LIGHTING = "lighting"
    CLIPNODES = "clipnodes"
    LEAVES = "leaves"
    MARKSURFACES = "marksurfaces"
    EDGES = "edges"
    SURFEDGES = "surfedges"
    MODELS = "models"
    LIT = "lit"
    PORTALS = "portals"


class Kind(str, enum.Enum):
    """What sort of defect: one test per kind makes sure each is found."""

    LUMP_BOUNDS = "lump bounds"
    RECORD_SIZE = "record size"
    INDEX = "index out of range"
    NONFINITE = "not finite"
    PLANE = "plane normal"
    LOOP = "open edge loop"
    OFF_PLANE = "off its plane"
    CONCAVE = "not convex"
    WINDING = "wound backwards"
    CYCLE = "cycle"
    REACHED_TWICE = "reached twice"
    VISLEAVES = "world leaves"
    NESTING = "box not nested"
    VIS_ROW = "visibility row"
    LIGHTMAP = "lightmap"
    MIPTEX = "miptex"
    ENTITIES = "entities"
    CONTENTS = "contents"
    NODE_FACES = "node faces"
    COUNT = "count"


@dataclass(frozen=True)
class Problem:
    """One defect: where, what kind, how many records have it, and a sentence naming the
    first of them."""

    part: Part
    kind: Kind
    message: str
    count: int = 1

    def __str__(self) -> str:
        return f"{self.part.value}: {self.message}"


@dataclass
class Report:
    """What a check found: the level (None when it could not be decoded) and its problems."""

    path: str
    version: str = "?"
    counts: dict[str, int] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)
    bsp: Bsp | None = None

    @property
    def sound(self) -> bool:
        return not self.problems


class _Problems(list):
    """A list of Problem with helpers that count a mask and name its first record."""

    def add(self, part: Part, kind: Kind, message: str, count: int = 1) -> None:
        self.append(Problem(part, kind, message, int(count)))

    def mask(self, part: Part, kind: Kind, bad: np.ndarray, what: str,
             detail=None) -> bool:
        """Add a problem when `bad` (a mask over records) has any True; `what` names the
        records ('faces name a plane that does not exist'), `detail(i)` the first one.
        Returns True when something was wrong."""
        idx = np.flatnonzero(bad)
        if not len(idx):
            return False
        n = len(idx)
        first = int(idx[0])
        extra = f": {detail(first)}" if detail is not None else f" (first: {first})"
        self.add(part, kind, f"{n} {what}{extra}", n)
        return True


# Raw bytes: header, lumps, textures ------------------------------------------------------------
def _header(data: bytes, problems: _Problems) -> tuple[int, list[tuple[int, int]]] | None:
    if len(data) < HEADER.size:
        raise BrushworkError(f"not a BSP file: {len(data)} bytes, too short for a header")
    fields = HEADER.unpack_from(data, 0)
    version = fields[0]
    if version not in (bspfile.BSP29, bspfile.BSP2, bspfile.BSP2RMQ):
        raise BrushworkError(f"not a Quake BSP file (version {version}; expected 29 or BSP2)")
    layouts = bspfile._disk_layouts(version)
    lumps = []
    bad = False
    for i, lump in enumerate(LUMP_NAMES):
        ofs, length = fields[1 + 2 * i], fields[2 + 2 * i]
        lumps.append((ofs, length))
        if ofs < 0 or length < 0 or ofs + length > len(data):
            problems.add(Part.HEADER, Kind.LUMP_BOUNDS,
                         f"lump {lump} (offset {ofs}, {length} bytes) lies outside the file "
                         f"({len(data)} bytes)")
            bad = True
            continue
        if lump in layouts:
            size = layouts[lump].itemsize
            if length % size:
                problems.add(Part(lump), Kind.RECORD_SIZE,
                             f"{length} bytes is not a whole number of {size}-byte records")
                bad = True
    return None if bad else (version, lumps)


def _textures_raw(raw: bytes, problems: _Problems) -> int:
    """Check the textures lump's directory and every miptex in it; returns the texture
    count (0 when the directory itself is broken)."""
    if len(raw) == 0:
        return 0
    if len(raw) < 4:
        problems.add(Part.TEXTURES, Kind.LUMP_BOUNDS, f"{len(raw)} bytes, too short for a count")
        return 0
    (count,) = struct.unpack_from("<i", raw, 0)
    if count < 0 or 4 + 4 * count > len(raw):
        problems.add(Part.TEXTURES, Kind.COUNT,
                     f"the lump says it holds {count} textures, more than its "
                     f"{len(raw)} bytes can")
        return 0
    offsets = np.frombuffer(raw, "<i4", count, 4).astype(np.int64)
    present = offsets != -1
    outside = present & ((offsets < 4 + 4 * count) | (offsets + MIPTEX_HEADER.size > len(raw)))
    problems.mask(Part.TEXTURES, Kind.LUMP_BOUNDS, outside,
                  "textures lie outside the lump",
                  lambda i: f"texture {i} at offset {offsets[i]} of {len(raw)} bytes")
    for i in np.flatnonzero(present & ~outside):
        ofs = int(offsets[i])
        raw_name, width, height, *mips = MIPTEX_HEADER.unpack_from(raw, ofs)
        name = raw_name.split(b"\0", 1)[0].decode("latin-1")
        what = f"texture {i} ({name!r})"
        if not (0 < width <= MAX_TEXTURE and 0 < height <= MAX_TEXTURE):
            problems.add(Part.TEXTURES, Kind.MIPTEX,
                         f"{what} is {width}x{height} texels; sides lie in 1..{MAX_TEXTURE}")
            continue
        # sides that are not multiples of 16 are left alone: classic engines refuse them,
        # later ones take them, and real wads have a few
        if not any(mips):
            continue  # pixels kept in a wad, as some compilers leave them
        for level, mofs in enumerate(mips):
            size = max(1, width >> level) * max(1, height >> level)
            if mofs < MIPTEX_HEADER.size or ofs + mofs + size > len(raw):
                problems.add(Part.TEXTURES, Kind.MIPTEX,
                             f"{what}: mip level {level} ({size} bytes at {mofs}) lies "
                             "outside the textures lump")
                break
    return count


# The entities lump ----------------------------------------------------------------------------
_ENTITY_TOKEN = re.compile(r'\s*(?:(\{)|(\})|"([^"]*)"|(\S))', re.DOTALL)
_ENTITIES_OK = re.compile(r'\s*(?:\{\s*(?:"[^"]*"\s*"[^"]*"\s*)*\}\s*)+', re.DOTALL)
_CONTROL = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f]")
_WORLD_FIRST = re.compile(r'\s*\{\s*(?:"[^"]*"\s*"[^"]*"\s*)*?"classname"\s*"([^"]*)"')


def check_entities(text: str, problems: _Problems) -> None:
    """The entities lump as engines parse it: blocks of "key" "value" pairs, worldspawn
    first. One regular expression for a sound lump; a token walk says where a bad one
    goes wrong."""
    if not text.strip():
        problems.add(Part.ENTITIES, Kind.ENTITIES, "no entities (not even worldspawn)")
        return
    if _ENTITIES_OK.fullmatch(text) is None:
        problems.add(Part.ENTITIES, Kind.ENTITIES, _entities_error(text))
        return
    bad = _CONTROL.search(text)
    if bad is not None:
        line = text.count("\n", 0, bad.start()) + 1
        problems.add(Part.ENTITIES, Kind.ENTITIES,
                     f"line {line}: control character {bad.group(0)!r} in the text")
        return
    m = _WORLD_FIRST.match(text)
    # the first entity ends at its first '}' outside a quoted value ("}" may be a value)
    end = next((t.start(2) for t in _ENTITY_TOKEN.finditer(text) if t.group(2)), len(text))
    if m is None or m.end() > end or m.group(1) != "worldspawn":
        name = m.group(1) if m is not None and m.end() <= end else "without a classname"
        problems.add(Part.ENTITIES, Kind.ENTITIES, f"the first entity is {name}, not worldspawn")


def _entities_error(text: str) -> str:
    depth, pending = 0, 0
    for m in _ENTITY_TOKEN.finditer(text):
        where = f"line {text.count(chr(10), 0, m.end()) + 1}"
        if m.group(4) is not None:
            return f"{where}: found {m.group(4)!r} where a '{{', '}}' or a quoted string belongs"
        if m.group(1):
            if depth:
                return f"{where}: '{{' inside an entity"
            depth, pending = 1, 0
        elif m.group(2):
            if not depth:
                return f"{where}: '}}' without a '{{'"
            if pending % 2:
                return f"{where}: '}}' after a key with no value"
            depth = 0
        elif not depth:
            return f"{where}: a string outside an entity"
        else:
            pending += 1
    if depth:
        return "the last entity has no closing '}'"
    return "an unclosed quote"


# The decoded level ----------------------------------------------------------------------------
def _finite(problems: _Problems, part: Part, values: np.ndarray, what: str,
            one: str) -> np.ndarray:
    """Mask of records whose numbers are all finite and within MAX_COORD; adds a problem for
    the rest."""
    if len(values) == 0:
        return np.zeros(0, bool)
    v = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    with np.errstate(invalid="ignore"):
        bad = ~(np.isfinite(v) & (np.abs(v) <= MAX_COORD)).all(axis=1)
    problems.mask(part, Kind.NONFINITE, bad, f"{what} not finite or beyond {MAX_COORD:g}",
                  lambda i: f"{one} {i} is {v[i].tolist()}")
    return ~bad


def check_bsp(bsp: Bsp, lit: np.ndarray | None = None) -> list[Problem]:
    """Every problem of a decoded level (and of its .lit samples, when given)."""
    with np.errstate(all="ignore"):
        return _check_bsp(bsp, lit)


def _check_bsp(bsp: Bsp, lit: np.ndarray | None) -> list[Problem]:
    p = _Problems()
    np_, nv, ne = len(bsp.planes), len(bsp.vertices), len(bsp.edges)
    nse, nf, nti = len(bsp.surfedges), len(bsp.faces), len(bsp.texinfo)
    nn, nl, nm, nc = len(bsp.nodes), len(bsp.leaves), len(bsp.marksurfaces), len(bsp.clipnodes)
    nt = len(bsp.textures)

    # numbers ------------------------------------------------------------------------------
    planes_ok = _finite(p, Part.PLANES, np.column_stack(
        [bsp.planes["normal"].reshape(np_, 3), bsp.planes["dist"]]), "planes have numbers", "plane")
    normal = bsp.planes["normal"].astype(np.float64)
    length = np.linalg.norm(normal, axis=1) if np_ else np.zeros(0)
    with np.errstate(invalid="ignore"):
        p.mask(Part.PLANES, Kind.PLANE, planes_ok & (np.abs(length - 1) > NORMAL_TOLERANCE),
               "planes have a normal that is not of unit length",
               lambda i: f"plane {i}: {normal[i].tolist()} has length {length[i]:.6g}")
        ptype = bsp.planes["type"]
        axial_bad = (ptype < 3) & planes_ok
        ax = np.clip(ptype, 0, 2)
        axial_bad &= np.abs(normal[np.arange(np_), ax] - 1) > NORMAL_TOLERANCE if np_ else False
        p.mask(Part.PLANES, Kind.PLANE, (ptype < 0) | (ptype > 5) | axial_bad,
               "planes have a type that does not match their normal",
               lambda i: f"plane {i} has type {ptype[i]} and normal {normal[i].tolist()}")
    verts_ok = _finite(p, Part.VERTICES, bsp.vertices["point"], "vertices have coordinates",
                       "vertex")
    texinfo_ok = _finite(p, Part.TEXINFO, bsp.texinfo["vecs"], "texinfos have vectors",
                         "texinfo")
    _finite(p, Part.NODES, np.column_stack([bsp.nodes["mins"], bsp.nodes["maxs"]]),
            "nodes have bounds", "node")
    _finite(p, Part.LEAVES, np.column_stack([bsp.leaves["mins"], bsp.leaves["maxs"]]),
            "leaves have bounds", "leaf")
    models_ok = _finite(p, Part.MODELS, np.column_stack(
        [bsp.models["mins"], bsp.models["maxs"], bsp.models["origin"]]), "models have bounds",
        "model")

    # indices ----------------------------------------------------------------------------
    ev = bsp.edges["v"].astype(np.int64)
    edges_ok = not p.mask(Part.EDGES, Kind.INDEX, (ev >= nv).any(axis=1),
                          "edges name a vertex that does not exist",
                          lambda i: f"edge {i} names {ev[i].tolist()} of {nv} vertices")
    se = bsp.surfedges.astype(np.int64)
    surf_ok = not p.mask(Part.SURFEDGES, Kind.INDEX, np.abs(se) >= ne,
                         "surfedges name an edge that does not exist",
                         lambda i: f"surfedge {i} names edge {se[i]} of {ne}")
    ti_miptex = bsp.texinfo["miptex"].astype(np.int64)
    p.mask(Part.TEXINFO, Kind.INDEX, (ti_miptex < 0) | (ti_miptex >= max(nt, 0)),
           "texinfos name a texture that does not exist",
           lambda i: f"texinfo {i} names texture {ti_miptex[i]} of {nt}")

    f = bsp.faces
    fplane = f["planenum"].astype(np.int64)
    fside, fti = f["side"].astype(np.int64), f["texinfo"].astype(np.int64)
    ffirst, fcount = f["firstedge"].astype(np.int64), f["numedges"].astype(np.int64)
    flight = f["lightofs"].astype(np.int64)
    bad_plane = (fplane < 0) | (fplane >= np_)
    bad_ti = (fti < 0) | (fti >= nti)
    bad_edges = (fcount < 3) | (ffirst < 0) | (ffirst + fcount > nse)
    p.mask(Part.FACES, Kind.INDEX, bad_plane, "faces name a plane that does not exist",
           lambda i: f"face {i} names plane {fplane[i]} of {np_}")
    p.mask(Part.FACES, Kind.INDEX, (fside < 0) | (fside > 1), "faces have a side other "
           "than 0 or 1", lambda i: f"face {i} has side {fside[i]}")
    p.mask(Part.FACES, Kind.INDEX, bad_ti, "faces name a texinfo that does not exist",
           lambda i: f"face {i} names texinfo {fti[i]} of {nti}")
    p.mask(Part.FACES, Kind.INDEX, bad_edges,
           "faces have edges outside the surfedges lump (or fewer than 3)",
           lambda i: f"face {i} takes {fcount[i]} from surfedge {ffirst[i]} of {nse}")
    p.mask(Part.LIGHTING, Kind.LIGHTMAP, flight < -1, "faces have a negative lightmap offset",
           lambda i: f"face {i} at {flight[i]}")

    mark = bsp.marksurfaces.astype(np.int64)
    p.mask(Part.MARKSURFACES, Kind.INDEX, mark >= nf, "marksurfaces name a face that does "
           "not exist", lambda i: f"marksurface {i} names face {mark[i]} of {nf}")
    lf = bsp.leaves
    lfirst = lf["firstmarksurface"].astype(np.int64)
    lcount = lf["nummarksurfaces"].astype(np.int64)
    lcontents = lf["contents"].astype(np.int64)
    p.mask(Part.LEAVES, Kind.INDEX, lfirst + lcount > nm, "leaves have marksurfaces outside "
           "the lump", lambda i: f"leaf {i} takes {lcount[i]} from {lfirst[i]} of {nm}")
    p.mask(Part.LEAVES, Kind.CONTENTS,
           (lcontents < CONTENTS_MIN) | (lcontents > CONTENTS_MAX),
           "leaves have contents no engine knows",
           lambda i: f"leaf {i} has contents {lcontents[i]}")

    nd = bsp.nodes
    nplane = nd["planenum"].astype(np.int64)
    nch = nd["children"].astype(np.int64)
    p.mask(Part.NODES, Kind.INDEX, (nplane < 0) | (nplane >= np_),
           "nodes name a plane that does not exist",
           lambda i: f"node {i} names plane {nplane[i]} of {np_}")
    bad_child = ((nch >= nn) | ((nch < 0) & (-(nch + 1) >= nl))).any(axis=1)
    nodes_ok = not p.mask(Part.NODES, Kind.INDEX, bad_child,
                          "nodes have a child that does not exist",
                          lambda i: f"node {i} has children {nch[i].tolist()} ({nn} nodes, "
                          f"{nl} leaves)")
    nff, nfc = nd["firstface"].astype(np.int64), nd["numfaces"].astype(np.int64)
    p.mask(Part.NODES, Kind.INDEX, nff + nfc > nf, "nodes have faces outside the faces lump",
           lambda i: f"node {i} takes {nfc[i]} from face {nff[i]} of {nf}")

    cn = bsp.clipnodes
    cplane = cn["planenum"].astype(np.int64)
    cch = cn["children"].astype(np.int64)
    p.mask(Part.CLIPNODES, Kind.INDEX, (cplane < 0) | (cplane >= np_),
           "clip nodes name a plane that does not exist",
           lambda i: f"clip node {i} names plane {cplane[i]} of {np_}")
    clip_ok = not p.mask(Part.CLIPNODES, Kind.INDEX,
                         ((cch >= nc) | (cch < CONTENTS_MIN)).any(axis=1),
                         "clip nodes have a child that is neither a clip node nor contents",
                         lambda i: f"clip node {i} has children {cch[i].tolist()} of {nc}")

    md = bsp.models
    mhead = md["headnode"].astype(np.int64)
    mff, mfc = md["firstface"].astype(np.int64), md["numfaces"].astype(np.int64)
    if len(md) == 0:
        p.add(Part.MODELS, Kind.COUNT, "no models (not even the world)")
    p.mask(Part.MODELS, Kind.INDEX, (mhead[:, 0] < 0) | (mhead[:, 0] >= nn),
           "models have a head node that does not exist",
           lambda i: f"model {i} starts at node {mhead[i, 0]} of {nn}")
    clip_heads = mhead[:, 1:3]
    no_clip = (clip_heads == 0) & (nc == 0)    # what -noclip writes
    p.mask(Part.MODELS, Kind.INDEX, ((clip_heads >= nc) | (clip_heads < CONTENTS_MIN))
           .any(axis=1) & ~no_clip.all(axis=1), "models have a clip hull that does not exist",
           lambda i: f"model {i} has clip heads {mhead[i, 1:3].tolist()} of {nc}")
    p.mask(Part.MODELS, Kind.INDEX, (mff < 0) | (mfc < 0) | (mff + mfc > nf),
           "models have faces outside the faces lump",
           lambda i: f"model {i} takes {mfc[i]} from face {mff[i]} of {nf}")
    visleafs = int(md["visleafs"][0]) if len(md) else 0
    if len(md) and not 0 <= visleafs < max(nl, 1):
        p.add(Part.MODELS, Kind.VISLEAVES,
              f"the world has {visleafs} vis leaves but the level {nl} leaves")
        visleafs = -1

    # faces: loops, planes, convexity, winding, lightmaps ----------------------------------
    faces_ok = not (bad_plane | bad_ti | bad_edges).any() and edges_ok and surf_ok
    if faces_ok and nf:
        _face_geometry(p, bsp, lit, verts_ok, texinfo_ok)

    node_faces_ok = not (nff + nfc > nf).any() and not bad_plane.any()
    if node_faces_ok and nn and nf:
        _node_faces(p, bsp, verts_ok if faces_ok else None)

    # node trees -----------------------------------------------------------------------------
    heads_ok = len(md) and ((mhead[:, 0] >= 0) & (mhead[:, 0] < nn)).all()
    if nodes_ok and heads_ok:
        _node_trees(p, bsp, visleafs)
    clip_heads_ok = len(md) and (((clip_heads >= CONTENTS_MIN) & (clip_heads < max(nc, 1)))
                                 .all())
    if clip_ok and clip_heads_ok:
        _clip_trees(p, bsp)
    if visleafs >= 0 and len(md):
        _visibility(p, bsp, visleafs)
    if models_ok.all() and len(md):
        mins, maxs = md["mins"].astype(np.float64), md["maxs"].astype(np.float64)
        p.mask(Part.MODELS, Kind.NESTING, (mins > maxs + MODEL_SHRINK).any(axis=1) & (mfc > 0),
               "models have mins above maxs", lambda i: f"model {i}")
    check_entities(bsp.entities, p)
    return list(p)


def distinct(a: np.ndarray) -> np.ndarray:
    """The sorted distinct values of an integer array, as np.unique gives them. np.unique
    imports numpy.ma to ask whether its input is masked (some 10 ms of every stage's start,
    where nothing else needs numpy.ma)."""
    a = np.sort(np.ravel(a))
    if len(a) < 2:
        return a
    keep = np.empty(len(a), bool)
    keep[0] = True
    np.not_equal(a[1:], a[:-1], out=keep[1:])
    return a[keep]


def _face_geometry(p: _Problems, bsp: Bsp, lit, verts_ok, texinfo_ok) -> None:
    f = bsp.faces
    nf = len(f)
    count = f["numedges"].astype(np.int64)
    first = np.cumsum(count) - count
    idx = ranges(f["firstedge"], count)
    se = bsp.surfedges[idx].astype(np.int64)
    ev = bsp.edges["v"].astype(np.int64)
    forward = se >= 0
    e = np.abs(se)
    start = np.where(forward, ev[e, 0], ev[e, 1])
    end = np.where(forward, ev[e, 1], ev[e, 0])
    fid = np.repeat(np.arange(nf), count)
    nxt = np.arange(len(idx)) + 1
    last = first + count - 1
    nxt[last] = first
    open_loop = np.bincount(fid, weights=end != start[nxt], minlength=nf) > 0
    p.mask(Part.FACES, Kind.LOOP, open_loop, "faces have edges that do not join up",
           lambda i: f"face {i}'s edge loop is open")
    corner_ok = verts_ok[start] if len(start) else np.zeros(0, bool)
    face_ok = ~open_loop & (np.bincount(fid, weights=~corner_ok, minlength=nf) == 0)
    ti = f["texinfo"].astype(np.int64)
    face_ok &= texinfo_ok[ti]
    if not face_ok.any():
        return
    pos = bsp.vertices["point"][start].astype(np.float64)
    pos = np.where(face_ok[fid, None], pos, 0.0)
    plane = f["planenum"].astype(np.int64)
    n = bsp.planes["normal"].astype(np.float64)[plane]
    d = bsp.planes["dist"].astype(np.float64)[plane]
    flip = np.where(f["side"] != 0, -1.0, 1.0)
    n_face = n * flip[:, None]
    with np.errstate(invalid="ignore", over="ignore"):
        off = np.abs(np.einsum("ij,ij->i", pos, n[fid]) - d[fid])
        worst = np.maximum.reduceat(off, first)
        p.mask(Part.FACES, Kind.OFF_PLANE, face_ok & (worst > ON_PLANE),
               f"faces have corners more than {ON_PLANE} units off their plane",
               lambda i: f"face {i}, {worst[i]:.3g} units off plane {plane[i]}")
        # area vector about the first corner: Quake winds faces clockwise seen from the front
        rel = pos - pos[first][fid]
        rel_next = rel[nxt]
        area = np.add.reduceat(_cross(rel, rel_next), first, axis=0) * 0.5
        facing = np.einsum("ij,ij->i", area, n_face)
        size = np.linalg.norm(area, axis=1)
        # reversed: the area vector points along the normal. A sliver with its corners on
        # one line, or a crumb of float32 rounding (the C++ qbsp leaves both where planes
        # meet), has an area vector of rounding noise, pointing anywhere: only one of a face
        # above TINY_AREA, within 60 degrees of the normal, counts
        backwards = (face_ok & (size > TINY_AREA) & (facing > 0.5 * size)
                     & (worst <= ON_PLANE))
        p.mask(Part.FACES, Kind.WINDING, backwards,
               "faces are wound anticlockwise seen from their front (engines cull them)",
               lambda i: f"face {i}")
        # convex: every corner turns the same way as the whole face (whichever way that is:
        # the winding is judged above, and a sliver's is noise); a bend inwards of more than
        # CONCAVE units (the corner's distance from the line through its neighbours)
        prv = np.empty_like(nxt)
        prv[nxt] = np.arange(len(nxt))
        edge = rel_next - rel                       # corner i to corner i + 1
        edge_in = edge[prv]                         # corner i - 1 to corner i
        sense = np.where(facing > 0, -1.0, 1.0)[:, None] * n_face
        turn = np.einsum("ij,ij->i", _cross(edge_in, edge), sense[fid])
        span = edge_in + edge
        chord = np.sqrt(np.einsum("ij,ij->i", span, span))
        bend = turn / np.maximum(chord, 1e-9)   # > 0: bends against the face's own turning
        inward = np.maximum.reduceat(bend, first)
        p.mask(Part.FACES, Kind.CONCAVE, face_ok & ~backwards & (inward > CONCAVE)
               & (worst <= ON_PLANE), "faces are not convex",
               lambda i: f"face {i} bends {inward[i]:.3g} units inwards at a corner")
        # lightmaps ------------------------------------------------------------------------
        vecs = bsp.texinfo["vecs"].astype(np.float64)[ti]
        cv = vecs[fid]
        st = np.einsum("cij,cj->ci", cv[:, :, :3], pos) + cv[:, :, 3]
        lo = np.minimum.reduceat(st, first, axis=0)
        hi = np.maximum.reduceat(st, first, axis=0)
    lo[~face_ok] = 0
    hi[~face_ok] = 0
    lmins = np.zeros((nf, 2), np.int64)
    lsize = np.zeros((nf, 2), np.int64)
    lightmap_extents(lo, hi, lmins, lsize)
    lsize += 1
    special = (bsp.texinfo["flags"][ti] & TEX_SPECIAL) != 0
    lit_face = face_ok & ~special
    wide = lit_face & ((lsize - 1) * 16 > LIGHTMAP_UNITS).any(axis=1)
    p.mask(Part.FACES, Kind.LIGHTMAP, wide,
           f"faces need lightmaps wider than engines accept ({LIGHTMAP_UNITS} texels)",
           lambda i: f"face {i}: {int((lsize[i].max() - 1) * 16)} texels")
    styles = f["styles"]
    nstyles = np.argmax(np.column_stack([styles == 255, np.ones(nf, bool)]), axis=1)
    ofs = f["lightofs"].astype(np.int64)
    has = lit_face & ~wide & (ofs >= 0) & (nstyles > 0)
    need = np.where(has, lsize[:, 0] * lsize[:, 1] * nstyles, 0).astype(np.int64)
    nlight = len(bsp.lighting)
    p.mask(Part.LIGHTING, Kind.LIGHTMAP, has & (ofs + need > nlight),
           "faces have lightmaps that run past the end of the lighting lump",
           lambda i: f"face {i}: {need[i]} bytes at {ofs[i]} of {nlight}")
    if lit is not None and len(lit) != nlight:
        p.add(Part.LIT, Kind.LIGHTMAP,
              f"the .lit holds {len(lit)} colour samples but the lighting lump {nlight} "
              "(a .lit from another compile?)")


def _node_faces(p: _Problems, bsp: Bsp, verts_ok: np.ndarray | None) -> None:
    """Engines draw a face from the node it lies on: no face on two nodes, and each on its
    node's plane. (A face on no node is only never drawn; hand-made test levels have them.)
    A face may name another plane and still lie on its node's: the C++ qbsp leaves such
    slivers (collinear corners where two planes meet on the node), and engines draw them
    right, so when the faces' corners can be read (`verts_ok`) they decide."""
    nf = len(bsp.faces)
    first = bsp.nodes["firstface"].astype(np.int64)
    count = bsp.nodes["numfaces"].astype(np.int64)
    faces = ranges(first, count)
    on = np.bincount(faces, minlength=nf)
    p.mask(Part.FACES, Kind.NODE_FACES, on > 1, "faces lie on two nodes",
           lambda i: f"face {i}, on {on[i]}")
    node = np.repeat(np.arange(len(count)), count)
    wrong = bsp.faces["planenum"][faces] != bsp.nodes["planenum"][node]
    if wrong.any() and verts_ok is not None:
        wrong[wrong] = _off_node_plane(bsp, faces[wrong], node[wrong], verts_ok)
    if wrong.any():
        k = int(np.flatnonzero(wrong)[0])
        p.add(Part.FACES, Kind.NODE_FACES, f"{int(wrong.sum())} faces are not on their node's "
              f"plane: face {faces[k]} (plane {bsp.faces['planenum'][faces[k]]}) on node "
              f"{node[k]} (plane {bsp.nodes['planenum'][node[k]]})", int(wrong.sum()))


def _off_node_plane(bsp: Bsp, faces: np.ndarray, nodes: np.ndarray,
                    verts_ok: np.ndarray) -> np.ndarray:
    """Whether each face has a corner more than ON_PLANE units off its node's plane (or a
    corner that is not a finite point)."""
    f = bsp.faces[faces]
    count = f["numedges"].astype(np.int64)
    first = np.cumsum(count) - count
    se = bsp.surfedges[ranges(f["firstedge"], count)].astype(np.int64)
    ev = bsp.edges["v"].astype(np.int64)
    corner = np.where(se >= 0, ev[np.abs(se), 0], ev[np.abs(se), 1])
    fid = np.repeat(np.arange(len(faces)), count)
    plane = bsp.nodes["planenum"].astype(np.int64)[nodes][fid]
    pos = np.where(verts_ok[corner, None],
                   bsp.vertices["point"][corner].astype(np.float64), np.inf)
    with np.errstate(invalid="ignore", over="ignore"):
        off = np.abs(np.einsum("ij,ij->i", pos, bsp.planes["normal"][plane].astype(np.float64))
                     - bsp.planes["dist"][plane].astype(np.float64))
    return ~(np.maximum.reduceat(off, first) <= ON_PLANE)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (n, 3) arrays (np.cross is slower on long arrays)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _node_trees(p: _Problems, bsp: Bsp, visleafs: int) -> None:
    """Walk every model's node tree at once, level by level: acyclic, every node and leaf
    (but the shared solid leaf 0) in one place, world leaves 1..visleafs, boxes nested."""
    nn, nl = len(bsp.nodes), len(bsp.leaves)
    ch = bsp.nodes["children"].astype(np.int64)
    heads = bsp.models["headnode"][:, 0].astype(np.int64)
    seen = np.zeros(nn, bool)
    node_model = np.full(nn, -1, np.int64)
    leaf_model = np.full(nl, -1, np.int64)
    leaf_hits = np.zeros(nl, np.int64)
    twice = []
    frontier = heads
    model = np.arange(len(heads))
    parents_n, children_n, parents_l, children_l = [], [], [], []
    while len(frontier):
        order = np.argsort(frontier, kind="stable")
        fr, mo = frontier[order], model[order]
        dup = np.zeros(len(fr), bool)
        dup[1:] = fr[1:] == fr[:-1]
        dup |= seen[fr]
        if dup.any():
            twice.append(fr[dup])
        fr, mo = fr[~dup], mo[~dup]
        seen[fr] = True
        node_model[fr] = mo
        c = ch[fr]                                  # (k, 2)
        par = np.repeat(fr, 2)
        cm = np.repeat(mo, 2)
        c = c.reshape(-1)
        is_node = c >= 0
        leaf = -(c[~is_node] + 1)
        parents_l.append(par[~is_node])
        children_l.append(leaf)
        leaf_hits += np.bincount(leaf, minlength=nl)
        lm = cm[~is_node]
        first_time = leaf_model[leaf] < 0
        leaf_model[leaf[first_time]] = lm[first_time]
        other = (leaf_model[leaf] != lm) & (leaf != 0)
        if other.any():
            k = int(np.flatnonzero(other)[0])
            p.add(Part.LEAVES, Kind.REACHED_TWICE,
                  f"{int(other.sum())} leaves belong to the trees of two models: leaf "
                  f"{leaf[k]} to models {leaf_model[leaf[k]]} and {lm[k]}", int(other.sum()))
        parents_n.append(par[is_node])
        children_n.append(c[is_node])
        frontier, model = c[is_node], cm[is_node]
    if twice:
        t = distinct(np.concatenate(twice))
        p.add(Part.NODES, Kind.CYCLE, f"{len(t)} nodes are reached twice from the models' head "
              f"nodes (a cycle or a shared subtree): first node {t[0]}", len(t))
    hits = leaf_hits.copy()
    hits[0] = min(hits[0], 1)
    p.mask(Part.LEAVES, Kind.REACHED_TWICE, hits > 1, "leaves are the child of two nodes",
           lambda i: f"leaf {i}, {leaf_hits[i]} times")
    if visleafs >= 0:
        world = leaf_model == 0
        lid = np.arange(nl)
        p.mask(Part.LEAVES, Kind.VISLEAVES, world & (lid > visleafs),
               f"leaves of the world's tree lie beyond its {visleafs} vis leaves",
               lambda i: f"leaf {i}")
        p.mask(Part.LEAVES, Kind.VISLEAVES, (leaf_model > 0) & (lid >= 1) & (lid <= visleafs),
               "leaves of sub-models lie among the world's vis leaves",
               lambda i: f"leaf {i} of model {leaf_model[i]}")
    # boxes: a child inside its parent
    mins, maxs = bsp.nodes["mins"].astype(np.float64), bsp.nodes["maxs"].astype(np.float64)
    lmins, lmaxs = bsp.leaves["mins"].astype(np.float64), bsp.leaves["maxs"].astype(np.float64)
    pn = np.concatenate(parents_n) if parents_n else np.zeros(0, np.int64)
    cn = np.concatenate(children_n) if children_n else np.zeros(0, np.int64)
    pl = np.concatenate(parents_l) if parents_l else np.zeros(0, np.int64)
    cl = np.concatenate(children_l) if children_l else np.zeros(0, np.int64)
    keep = (cl != 0) & (lmins[cl] <= lmaxs[cl]).all(axis=1)
    pl, cl = pl[keep], cl[keep]
    with np.errstate(invalid="ignore"):
        out_n = ((mins[cn] < mins[pn] - NESTED) | (maxs[cn] > maxs[pn] + NESTED)).any(axis=1)
        out_l = ((lmins[cl] < mins[pl] - NESTED) | (lmaxs[cl] > maxs[pl] + NESTED)).any(axis=1)
    if out_n.any() or out_l.any():
        k = int(out_n.sum() + out_l.sum())
        if out_n.any():
            i = int(np.flatnonzero(out_n)[0])
            first = f"node {cn[i]} sticks out of its parent node {pn[i]}"
        else:
            i = int(np.flatnonzero(out_l)[0])
            first = f"leaf {cl[i]} sticks out of its parent node {pl[i]}"
        p.add(Part.NODES, Kind.NESTING, f"{k} boxes are not inside their parent's: {first} "
              f"(by more than {NESTED:g} unit)", k)


def _clip_trees(p: _Problems, bsp: Bsp) -> None:
    """Clip hulls 1 and 2 of every model: no cycles. Sharing a subtree is allowed (it is
    still a finite hull); only a node reachable from itself is a defect."""
    nc = len(bsp.clipnodes)
    if nc == 0:
        return
    ch = bsp.clipnodes["children"].astype(np.int64)
    heads = bsp.models["headnode"][:, 1:3].astype(np.int64).reshape(-1)
    frontier = distinct(heads[heads >= 0])
    seen = np.zeros(nc, bool)
    revisit = False
    while len(frontier):
        if seen[frontier].any():
            revisit = True
        frontier = frontier[~seen[frontier]]
        seen[frontier] = True
        c = ch[frontier].reshape(-1)
        frontier = distinct(c[c >= 0])
    if not revisit:
        return
    # a node seen twice: look for a real cycle, depth first (only on odd files)
    state = np.zeros(nc, np.int8)   # 0 new, 1 on the path, 2 done
    for h in distinct(heads[heads >= 0]):
        stack = [(int(h), 0)]
        state[h] = 1
        while stack:
            node, k = stack[-1]
            if k == 2:
                state[node] = 2
                stack.pop()
                continue
            stack[-1] = (node, k + 1)
            child = int(ch[node, k])
            if child < 0 or state[child] == 2:
                continue
            if state[child] == 1:
                p.add(Part.CLIPNODES, Kind.CYCLE,
                      f"clip node {child} can be reached from itself (a hull that never ends)")
                return
            state[child] = 1
            stack.append((child, 0))


def _visibility(p: _Problems, bsp: Bsp, visleafs: int) -> None:
    """Every world leaf's PVS row starts inside the lump and decodes before it ends."""
    vis = np.frombuffer(bsp.visibility, np.uint8)
    vis.flags.writeable = False  # one kernel signature, whether the lump is bytes or not
    ofs = bsp.leaves["visofs"].astype(np.int64)
    world = np.zeros(len(ofs), bool)
    world[1:visleafs + 1] = True
    p.mask(Part.VISIBILITY, Kind.INDEX, ((ofs < -1) | (ofs >= len(vis))) & world,
           "leaves have a PVS offset outside the visibility lump",
           lambda i: f"leaf {i} at {ofs[i]} of {len(vis)} bytes")
    rows = np.flatnonzero(world & (ofs >= 0) & (ofs < len(vis)))
    if not len(rows):
        return
    out = np.zeros(row_bytes(visleafs), np.uint8)
    starts = distinct(ofs[rows])
    broken = [int(s) for s in starts if decode_row(vis, int(s), out) < 0]
    if broken:
        bad = np.isin(ofs, broken) & world
        i = int(np.flatnonzero(bad)[0])
        p.add(Part.VISIBILITY, Kind.VIS_ROW,
              f"{int(bad.sum())} leaves' PVS rows run past the end of the lump: first leaf "
              f"{i} (row at {ofs[i]} of {len(vis)} bytes)", int(bad.sum()))


# Portal files -------------------------------------------------------------------------------
def check_prt(prt: PortalFile, bsp: Bsp | None) -> list[Problem]:
    """A portal file against its level: leaf counts, numbers in range and finite."""
    p = _Problems()
    if bsp is not None and len(bsp.models):
        visleafs = int(bsp.models[0]["visleafs"])
        if prt.num_leafs != visleafs:
            p.add(Part.PORTALS, Kind.COUNT,
                  f"the portal file has {prt.num_leafs} leaves but the level has {visleafs} (it "
                  "belongs to another compile of the map)")
    nodes = prt.num_nodes
    for i, (a, b, w) in enumerate(prt.portals):
        w = np.asarray(w, dtype=np.float64)
        if not (0 <= a < nodes and 0 <= b < nodes):
            p.add(Part.PORTALS, Kind.INDEX, f"portal {i} joins {a} and {b}, outside "
                  f"0..{nodes - 1}")
            break
        if not (np.isfinite(w).all() and (np.abs(w) <= MAX_COORD).all()):
            p.add(Part.PORTALS, Kind.NONFINITE,
                  f"portal {i} has a point not finite or beyond {MAX_COORD:g}")
            break
    if prt.leaf_clusters is not None:
        lc = np.asarray(prt.leaf_clusters, dtype=np.int64)
        if len(lc) != prt.num_leafs or (len(lc) and (lc.min() < 0 or lc.max() >= nodes)):
            p.add(Part.PORTALS, Kind.INDEX, "leaf clusters out of range")
    return list(p)


# Files --------------------------------------------------------------------------------------
def check_data(data: bytes, name: str = "<bytes>", lit: bytes | None = None) -> Report:
    """Check a BSP file's bytes (and its .lit's). A file that is not a BSP at all raises
    BrushworkError; anything else wrong comes back in the report. Garbage numbers are
    expected here, so numpy's warnings about them are silenced (a stage prints one line)."""
    with np.errstate(all="ignore"):
        return _check_data(data, name, lit)


def _check_data(data: bytes, name: str, lit: bytes | None) -> Report:
    report = Report(path=name)
    problems = _Problems()
    try:
        head = _header(data, problems)
    except BrushworkError as exc:
        raise BrushworkError(exc.message, name) from None
    version = HEADER.unpack_from(data, 0)[0]
    report.version = {bspfile.BSP29: "BSP29", bspfile.BSP2: "BSP2",
                      bspfile.BSP2RMQ: "2PSB"}[version]
    if head is None:
        report.problems = list(problems)
        return report
    ofs, length = head[1][LUMP_NAMES.index("textures")]
    ntex = _textures_raw(data[ofs:ofs + length], problems)
    if problems:
        report.problems = list(problems)
        return report
    bsp = bspfile.decode_bsp(data, name)
    if len(bsp.textures) != ntex:
        problems.add(Part.TEXTURES, Kind.COUNT, "textures lump could not be read")
    ent_ofs, ent_len = head[1][0]
    raw_ent = data[ent_ofs:ent_ofs + ent_len]
    if b"\0" in raw_ent.rstrip(b"\0"):
        problems.add(Part.ENTITIES, Kind.ENTITIES, "a NUL byte inside the entities text")
    samples = None
    if lit is not None:
        try:
            samples = decode_lit(lit, name)
        except BrushworkError as exc:
            problems.add(Part.LIT, Kind.LIGHTMAP, exc.message)
    problems.extend(_check_bsp(bsp, samples))
    report.bsp = bsp
    report.problems = list(problems)
    report.counts = {lump: _count(bsp, lump) for lump in LUMP_NAMES}
    return report


def _count(bsp: Bsp, lump: str) -> int:
    value = getattr(bsp, lump)
    return len(value)


def check_file(path: str | os.PathLike, lit_path: str | os.PathLike | None = None) -> Report:
    """Check LEVEL.bsp and, when present (or named), the LEVEL.lit beside it."""
    path = Path(path)
    bspfile.finish_replacing(bspfile.level_files(path))   # as read_bsp does
    data = read_input(path, "level")
    lit = None
    lp = Path(lit_path) if lit_path is not None else path.with_suffix(".lit")
    if lit_path is not None or lp.is_file():
        lit = read_input(lp, ".lit file")
    return check_data(data, str(path), lit)


# Defects that no stage's kernels or engines trip over: a stage reading a level warns of
# them and goes on (a backwards sliver is culled by engines, and lit all the same), while
# `brushwork check` still lists them.
HARMLESS = frozenset({Kind.WINDING})


def load_checked(path: str | os.PathLike, *, ignore: tuple[Part, ...] = (),
                 lit: bool = False, warn: Callable[[str], None] | None = None) -> Bsp:
    """Read a level for a stage, refusing it (BrushworkError naming the file and the first
    problem) unless it is sound. `ignore` names the parts the stage rewrites (vis the
    visibility, light the lighting); `lit` checks the .lit beside it too; the HARMLESS kinds
    go to `warn` instead."""
    path = Path(path)
    if lit:
        report = check_file(path)
    else:
        bspfile.finish_replacing(bspfile.level_files(path))   # as read_bsp does
        report = check_data(read_input(path, "level"), str(path))
    problems = [q for q in report.problems if q.part not in ignore]
    for q in [q for q in problems if q.kind in HARMLESS]:
        if warn is not None:
            warn(f"{path.name}: {q}")
        problems.remove(q)
    if problems:
        first = problems[0]
        where = path.with_suffix(".lit") if first.part == Part.LIT else path
        more = f" (and {len(problems) - 1} more: brushwork check lists them)" \
            if len(problems) > 1 else ""
        raise BrushworkError(f"{first}{more}", str(where))
    assert report.bsp is not None
    return report.bsp


# brushwork check --------------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument("level", type=Path, help="the .bsp to check (LEVEL.lit and LEVEL.prt "
                        "beside it are checked too when present)")
    parser.add_argument("--lit", type=Path, default=None, metavar="FILE",
                        help="the .lit to check with it (default: LEVEL.lit when present)")
    parser.add_argument("--quiet", "-q", action="store_true",
                        help="print only the problems, no summary")


def run(args, reporter) -> int:
    """Print a summary and every problem; exit 0 when sound, 1 when not."""
    from brushwork.cli import find_input
    from brushwork.formats.prtfile import read_prt
    from brushwork.progress import Summary

    path = find_input(Path(args.level), ".bsp")   # the .bsp may be left out, as elsewhere
    report = check_file(path, args.lit)
    problems = [(str(path), q) for q in report.problems]
    prt_path = path.with_suffix(".prt")
    if prt_path.is_file():
        try:
            prt = read_prt(prt_path)
        except BrushworkError as exc:
            problems.append((str(prt_path), Problem(Part.PORTALS, Kind.COUNT, exc.message)))
        else:
            problems += [(str(prt_path), q) for q in check_prt(prt, report.bsp)]
    show = getattr(reporter, "summary", None)
    if callable(show) and not args.quiet:
        summary = Summary(f"check: {path.name}")
        summary.add("version", report.version)
        for lump, n in report.counts.items():
            summary.add(lump if lump not in ("entities", "visibility", "lighting")
                        else f"{lump} bytes", n)
        summary.add("problems", len(problems))
        show(summary)
    for where, q in problems:
        print(f"{where}: {q}")
    if not problems:
        print(f"{path}: sound")
        return 0
    print(f"{path}: {len(problems)} problem{'s' if len(problems) > 1 else ''}")
    return 1
