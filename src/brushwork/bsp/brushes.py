"""The brushes stage: map brushes to convex solids with windings, and the tables they share.

Every side's plane goes into one `PlaneTable` (planes come in pairs: 2k faces the positive
way, 2k+1 is the same plane flipped), every texture projection into the texinfo table, every
texture name into the texture list. Brushes that are not closed convex solids are dropped
with a warning naming their entity and brush number, as qbsp does.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from brushwork.errors import BrushworkError
from brushwork.formats import contents as C
from brushwork.formats.contents import KIND_CONTENTS
from brushwork.formats.keyvalues import key_number, key_vector
from brushwork.formats.mapfile import MapBrush, MapEntity, MapFace, MapFile
from brushwork.formats.miptex import MipTexture
from brushwork.formats.texinfoflags import DEFAULT_PHONG_ANGLE, NO_PHONG, Phong
from brushwork.geometry.winding import brush_windings, split_sides
from brushwork.progress import Reporter

NORMAL_EPSILON = 1e-5
DIST_EPSILON = 0.01
BRUSH_EPSILON = 0.01
# Texels per world unit a visible face may have (1 / its texture scale). Lightmaps follow the
# texture, and a face is cut so no lightmap is more than 16 luxels wide: at a scale of 0.001 a
# wall would be cut into millions of faces. Released levels stay under 10.
MAX_TEXELS_PER_UNIT = 16

# Plane types as the BSP file stores them
PLANE_X, PLANE_Y, PLANE_Z, PLANE_ANYX, PLANE_ANYY, PLANE_ANYZ = range(6)


class PlaneTable:
    """Unique planes. Index 2k is the plane whose dominant normal component is positive,
    2k+1 the same plane facing the other way; `i ^ 1` flips a plane."""

    def __init__(self) -> None:
        self.normals: list[tuple[float, float, float]] = []
        self.dists: list[float] = []
        self.types: list[int] = []
        self._buckets: dict[int, list[int]] = {}
        self._arr = np.empty((64, 4))  # the same planes as rows (nx, ny, nz, dist)

    def __len__(self) -> int:
        return len(self.dists)

    @property
    def normal_array(self) -> np.ndarray:
        return self._arr[:len(self.dists), :3]

    @property
    def dist_array(self) -> np.ndarray:
        return self._arr[:len(self.dists), 3]

    def normal(self, i: int) -> np.ndarray:
        return self._arr[i, :3]

    def rows(self) -> np.ndarray:
        """Every plane as a row (nx, ny, nz, dist), for the kernels: the distances as
        `dist` gives them (0.0 where the row store may hold -0.0, which would reach the
        output through the points of polygons cut on the plane)."""
        out = self._arr[:len(self.dists)].copy()
        out[:, 3] = self.dists
        return out

    def dist(self, i: int) -> float:
        return self.dists[i]

    def find(self, normal: np.ndarray, dist: float) -> int:
        """The index of this plane, adding it (and its flip) when new."""
        nx, ny, nz = _snap_normal(normal)
        if nx * nx == 1.0 or ny * ny == 1.0 or nz * nz == 1.0:
            # an axial plane's distance is a coordinate: round off the noise of the points.
            # A slanted plane through whole-unit points rarely has a whole distance, and
            # moving it would open a gap where it meets its neighbours at a corner.
            r = round(dist)
            if abs(dist - r) < DIST_EPSILON:
                dist = float(r)
        key = math.floor(dist)
        for k in (key, key - 1, key + 1):
            for i in self._buckets.get(k, ()):
                ox, oy, oz = self.normals[i]
                if (abs(ox - nx) < NORMAL_EPSILON and abs(oy - ny) < NORMAL_EPSILON
                        and abs(oz - nz) < NORMAL_EPSILON
                        and abs(self.dists[i] - dist) < DIST_EPSILON):
                    return i
        # new pair: positive orientation first
        ptype = _plane_type(nx, ny, nz)
        axis = ptype % 3
        comp = (nx, ny, nz)[axis]
        flip = comp < 0
        pos = (-nx, -ny, -nz, -dist) if flip else (nx, ny, nz, dist)
        neg = (-pos[0], -pos[1], -pos[2], -pos[3])
        base = len(self.dists)
        if base + 2 > len(self._arr):
            grown = np.empty((2 * len(self._arr), 4))
            grown[:base] = self._arr[:base]
            self._arr = grown
        for n4 in (pos, neg):
            idx = len(self.dists)
            self.normals.append((n4[0] + 0.0, n4[1] + 0.0, n4[2] + 0.0))
            self.dists.append(n4[3] + 0.0)
            self.types.append(ptype)
            self._arr[idx] = n4
            self._buckets.setdefault(math.floor(n4[3]), []).append(idx)
        return base + 1 if flip else base


def _snap_normal(n) -> tuple[float, float, float]:
    out = [float(n[0]), float(n[1]), float(n[2])]
    for i in range(3):
        if abs(out[i] - 1.0) < NORMAL_EPSILON:
            out = [0.0, 0.0, 0.0]
            out[i] = 1.0
            break
        if abs(out[i] + 1.0) < NORMAL_EPSILON:
            out = [0.0, 0.0, 0.0]
            out[i] = -1.0
            break
    return out[0], out[1], out[2]


def _plane_type(nx: float, ny: float, nz: float) -> int:
    if nx == 1.0 or nx == -1.0:
        return PLANE_X
    if ny == 1.0 or ny == -1.0:
        return PLANE_Y
    if nz == 1.0 or nz == -1.0:
        return PLANE_Z
    ax, ay, az = abs(nx), abs(ny), abs(nz)
    if ax >= ay and ax >= az:
        return PLANE_ANYX
    if ay >= ax and ay >= az:
        return PLANE_ANYY
    return PLANE_ANYZ


@dataclass
class TexInfoTable:
    """Unique texture projections and the texture names they use."""

    vecs: list[tuple[float, ...]] = field(default_factory=list)
    miptex: list[int] = field(default_factory=list)
    flags: list[int] = field(default_factory=list)
    phong: list[Phong] = field(default_factory=list)   # light's smoothing (texinfoflags)
    names: list[str] = field(default_factory=list)
    textures: list[MipTexture] = field(default_factory=list)
    _lookup: dict = field(default_factory=dict)
    _names: dict = field(default_factory=dict)

    def texture_index(self, name: str, texture_set) -> int:
        key = name.lower()
        idx = self._names.get(key)
        if idx is None:
            idx = len(self.names)
            self._names[key] = idx
            if texture_set is not None:
                tex, _found = texture_set.get(name)
            else:
                from brushwork.formats.miptex import stand_in
                tex = stand_in(name)
            self.names.append(tex.name)
            self.textures.append(tex)
        return idx

    def add_animation_frames(self, texture_set, reporter: Reporter | None = None) -> int:
        """Make every animated sequence used (`+0name`, `+1name`, ... and the alternate
        `+aname` ...) whole, as engines require at load: frames from 0 up to the highest one
        used (or the highest a wad has), all spelt as the engine matches them (the frame
        letter in any case, the rest of the name exactly), the missing ones as stand-ins of
        the sequence's size. A `+` name with no frame letter loses its `+` (engines refuse
        it). Returns the frames added."""
        from brushwork.formats.miptex import stand_in

        seqs: dict[tuple[str, bool], list[int]] = {}   # (base, alternate) -> used indices
        spelling: dict[str, str] = {}                   # base lowered -> first spelling
        for idx, name in enumerate(self.names):
            if not name.startswith("+"):
                continue
            frame = name[1:2].lower()
            if len(name) < 3 or not (frame.isdigit() or "a" <= frame <= "j"):
                fixed = "_" + name[1:]
                if reporter is not None:
                    reporter.warning(f"texture '{name}' starts with '+' but names no "
                                     f"animation frame: written as '{fixed}'")
                self._rename(idx, fixed)
                continue
            base = spelling.setdefault(name[2:].lower(), name[2:])
            alt = not frame.isdigit()
            seqs.setdefault((base, alt), []).append(idx)
        added = 0
        for (base, alt), used in seqs.items():
            chars = "abcdefghij" if alt else "0123456789"
            frames = {}
            for idx in used:
                k = chars.index(self.names[idx][1].lower())
                frames.setdefault(k, idx)
                self._rename(idx, f"+{self.names[idx][1]}{base}")
            last = max(frames)
            if texture_set is not None:  # frames the wads have beyond the highest one used
                last = max([last] + [k for k in range(10)
                                     if f"+{chars[k]}{base}".lower() in texture_set.textures])
            sizes = [(self.textures[i].width, self.textures[i].height) for i in used
                     if texture_set is None or texture_set.get(self.names[i])[1]]
            width, height = sizes[0] if sizes else (64, 64)
            stand_ins = [self.names[i] for i in used
                         if texture_set is not None and not texture_set.get(self.names[i])[1]]
            for k in range(last + 1):
                if k in frames:
                    continue
                name = f"+{chars[k]}{base}"
                tex = None
                if texture_set is not None and name.lower() in texture_set.textures:
                    tex = texture_set.get(name)[0]
                if tex is None:
                    tex = stand_in(name, width, height)
                    stand_ins.append(name)
                self._names[name.lower()] = len(self.names)
                self.names.append(name)
                self.textures.append(tex)
                added += 1
            if stand_ins and reporter is not None:
                first = f"+{chars[0]}{base}"
                stand_ins.sort(key=lambda n: chars.index(n[1].lower()))
                reporter.warning(f"animated texture {first}: frames {', '.join(stand_ins)} "
                                 f"are stand-ins ({width} x {height})")
        return added

    def _rename(self, idx: int, name: str) -> None:
        """Write texture `idx` under another spelling (the lookup stays as it was)."""
        if self.names[idx] != name:
            self.names[idx] = name
            self.textures[idx] = dataclasses.replace(self.textures[idx], name=name)

    def find(self, vecs: np.ndarray, miptex: int, flags: int, phong: Phong = NO_PHONG) -> int:
        """The texinfo of a projection; faces that light smooths differently get texinfos
        of their own, which is how their settings reach light (formats/texinfoflags)."""
        flat = tuple(round(float(v), 6) + 0.0 for v in vecs.reshape(-1))
        key = (flat, miptex, flags, phong)
        idx = self._lookup.get(key)
        if idx is None:
            idx = len(self.vecs)
            self._lookup[key] = idx
            self.vecs.append(flat)
            self.miptex.append(miptex)
            self.flags.append(flags)
            self.phong.append(phong)
        return idx

    def vec_array(self, i: int) -> np.ndarray:
        return np.array(self.vecs[i]).reshape(2, 4)


@dataclass
class Side:
    """One side of a brush: its plane, projection, polygon and what it means."""

    planenum: int
    texinfo: int
    winding: np.ndarray
    kind: str          # texture_kind of its texture: 'solid', 'skip', 'hint', 'sky', 'water' ...
    visible: bool      # can become a face


@dataclass
class Brush:
    """A convex solid: the intersection of the back half-spaces of its sides' planes."""

    sides: list[Side]
    contents: int
    mins: np.ndarray
    maxs: np.ndarray
    entity: int
    number: int        # brush number within its entity, as editors count (from 0)
    detail: bool = False
    hint: bool = False
    clip: bool = False


@dataclass
class BrushSet:
    """What the brushes stage hands on: the brushes of each model and the shared tables."""

    planes: PlaneTable
    texinfo: TexInfoTable
    models: list[list[Brush]]           # models[0] is the world
    model_entities: list[int]           # entity index of each model
    model_origins: list[np.ndarray]     # origin brush centre (zero when none)
    entities: list[MapEntity]
    brush_count: int = 0
    dropped: int = 0


# Entities whose brushes join the world (model 0); the entities lump leaves them out.
WORLD_CLASSES = ("worldspawn", "func_group", "func_detail", "func_detail_wall",
                 "func_detail_fence", "func_detail_illusionary")

# Base axes for Quake's standard texture projection: (normal, s axis, t axis).
BASE_AXES = (
    ((0, 0, 1), (1, 0, 0), (0, -1, 0)),    # floor
    ((0, 0, -1), (1, 0, 0), (0, -1, 0)),   # ceiling
    ((1, 0, 0), (0, 1, 0), (0, 0, -1)),    # west wall
    ((-1, 0, 0), (0, 1, 0), (0, 0, -1)),   # east wall
    ((0, 1, 0), (1, 0, 0), (0, 0, -1)),    # south wall
    ((0, -1, 0), (1, 0, 0), (0, 0, -1)),   # north wall
)


def quake_texture_vecs(normal: np.ndarray, face: MapFace) -> np.ndarray:
    """Texture vectors for a Quake standard face: the base axis nearest the normal,
    rotated and scaled, as the original qbsp computes them."""
    best, best_i = 0.0, 0
    for i, (n, _s, _t) in enumerate(BASE_AXES):
        d = normal[0] * n[0] + normal[1] * n[1] + normal[2] * n[2]
        if d > best:
            best, best_i = d, i
    _n, s_axis, t_axis = BASE_AXES[best_i]
    vecs = [list(map(float, s_axis)), list(map(float, t_axis))]
    rot = face.rotation
    if rot == 0:
        sinv, cosv = 0.0, 1.0
    elif rot == 90:
        sinv, cosv = 1.0, 0.0
    elif rot == 180:
        sinv, cosv = 0.0, -1.0
    elif rot == 270:
        sinv, cosv = -1.0, 0.0
    else:
        ang = math.radians(rot)
        sinv, cosv = math.sin(ang), math.cos(ang)
    sv = 0 if vecs[0][0] else (1 if vecs[0][1] else 2)
    tv = 0 if vecs[1][0] else (1 if vecs[1][1] else 2)
    for v in vecs:
        ns = cosv * v[sv] - sinv * v[tv]
        nt = sinv * v[sv] + cosv * v[tv]
        v[sv], v[tv] = ns, nt
    out = np.zeros((2, 4))
    for i in range(2):
        scale = face.scale[i] or 1.0
        out[i, :3] = np.array(vecs[i]) / scale
        out[i, 3] = face.offset[i]
    return out


def valve_texture_vecs(face: MapFace) -> np.ndarray:
    """Texture vectors for a Valve 220 face: its own axes over its scale, plus offsets."""
    out = np.zeros((2, 4))
    for i, axis in enumerate((face.uaxis, face.vaxis)):
        scale = face.scale[i] or 1.0
        out[i, :3] = np.array(axis, dtype=np.float64) / scale
        out[i, 3] = face.offset[i]
    return out


def _is_liquid_skip(name: str) -> bool:
    """`*waterskip`, `*slimeskip`, `*lavaskip`: liquid you cannot see the surface of."""
    return name.lower() in ("*waterskip", "*slimeskip", "*lavaskip")


def make_brush(mb: MapBrush, ent_index: int, number: int, planes: PlaneTable,
               texinfo: TexInfoTable, texture_set, reporter: Reporter, path: str,
               classname: str, origin: np.ndarray | None = None,
               phong: Phong = NO_PHONG) -> Brush | None:
    """One map brush to a Brush, or None (with a warning) when it is not a closed solid."""
    where = f"entity {ent_index} ({classname}), brush {number}"
    if len(mb.faces) < 4:
        reporter.warning(f"{path}:{mb.line}: {where}: fewer than 4 sides, dropped")
        return None
    pts = np.array([f.points for f in mb.faces], dtype=np.float64)  # (sides, 3 points, 3)
    normals = np.cross(pts[:, 0] - pts[:, 1], pts[:, 2] - pts[:, 1])
    lengths = np.sqrt((normals * normals).sum(axis=1))
    if (lengths < 1e-9).any():
        i = int(np.argmax(lengths < 1e-9))
        reporter.warning(f"{path}:{mb.faces[i].line}: {where}: side {i} has three points on "
                         f"a line, dropped the brush")
        return None
    normals /= lengths[:, None]
    dists = (normals * pts[:, 1]).sum(axis=1)
    if origin is not None:
        dists -= normals @ origin
    points, counts = brush_windings(normals, dists, BRUSH_EPSILON)
    if (counts >= 3).sum() < 4:
        reporter.warning(f"{path}:{mb.line}: {where}: not a closed convex solid, dropped")
        return None
    kinds = [C.texture_kind(f.texture) for f in mb.faces]
    sides: list[Side] = []
    for i, (f, w) in enumerate(zip(mb.faces, split_sides(points, counts))):
        if len(w) < 3:
            continue
        pn = planes.find(normals[i], dists[i])
        kind = kinds[i]
        if f.uaxis is not None and f.vaxis is not None:
            vecs = valve_texture_vecs(f)
        else:
            vecs = quake_texture_vecs(planes.normal(pn), f)
        if origin is not None:
            # keep the texture where it was when the brush moves to its entity's origin
            vecs[:, 3] += vecs[:, :3] @ origin
        mt = texinfo.texture_index(f.texture, texture_set)
        flags = C.TEX_SPECIAL if kind in ("sky", "water", "slime", "lava") else 0
        visible = kind not in ("skip", "hint", "clip", "origin") and not _is_liquid_skip(f.texture)
        density = float(np.abs(vecs[:, :3]).max())
        if visible and density > MAX_TEXELS_PER_UNIT:
            raise BrushworkError(f"the texture scale ({f.scale[0]:g} {f.scale[1]:g}) puts "
                                 f"{density:g} texels in a unit; at most {MAX_TEXELS_PER_UNIT} "
                                 "(a scale of 1/16)", path, f.line, f.column)
        ti = texinfo.find(vecs, mt, flags, phong)
        sides.append(Side(planenum=pn, texinfo=ti, winding=w, kind=kind, visible=visible))
    # check that the sides close: the points bound a volume
    mins = points.min(axis=0)
    maxs = points.max(axis=0)
    if np.any(maxs - mins < 0.01):
        reporter.warning(f"{path}:{mb.line}: {where}: has no volume, dropped")
        return None
    # What the brush is made of: the first side (in file order) whose texture gives
    # contents, as qbsp reads it; hint sides give none. A brush with mixed textures is thus
    # a wall when its first side is, even if another side says clip, sky or water.
    brush_hint = "hint" in kinds
    first = next((k for k in kinds if k != "hint"), "solid")
    brush_clip = not brush_hint and first == "clip"
    if brush_hint:
        contents = C.EMPTY
    else:
        contents = KIND_CONTENTS.get(first, C.SOLID)
    detail = classname.lower().startswith("func_detail")
    return Brush(sides=sides, contents=contents, mins=mins, maxs=maxs, entity=ent_index,
                 number=number, detail=detail, hint=brush_hint, clip=brush_clip)


def load_brushes(mapfile: MapFile, texture_set, reporter: Reporter) -> BrushSet:
    """Turn every brush of the map into a Brush, grouped into models."""
    planes = PlaneTable()
    texinfo = TexInfoTable()
    models: list[list[Brush]] = [[]]
    model_entities = [0]
    model_origins = [np.zeros(3)]
    total = sum(len(e.brushes) for e in mapfile.entities)
    reporter.begin("brushes", total)
    dropped = 0
    count = 0
    for ei, ent in enumerate(mapfile.entities):
        if not ent.brushes:
            continue
        classname = ent.keys.get("classname", "")
        in_world = ei == 0 or classname.lower() in WORLD_CLASSES
        origin = None
        if not in_world:
            origin = origin_brush_center(ent)
            if origin is None:
                value = key_vector(ent.keys, "origin", path=mapfile.path)
                origin = None if value is None else np.array(value)
        phong = entity_phong(ent.keys, mapfile.entities[0].keys, mapfile.path, reporter)
        brushes: list[Brush] = []
        for bi, mb in enumerate(ent.brushes):
            reporter.advance()
            if any(C.texture_kind(f.texture) == "origin" for f in mb.faces):
                continue  # it only marks the entity's origin
            b = make_brush(mb, ei, bi, planes, texinfo, texture_set, reporter, mapfile.path,
                           classname, origin, phong)
            if b is None:
                dropped += 1
                continue
            count += 1
            brushes.append(b)
        if in_world:
            models[0].extend(brushes)
        else:
            models.append(brushes)
            model_entities.append(ei)
            model_origins.append(origin if origin is not None else np.zeros(3))
    texinfo.add_animation_frames(texture_set, reporter)
    reporter.end()
    return BrushSet(planes=planes, texinfo=texinfo, models=models,
                    model_entities=model_entities, model_origins=model_origins,
                    entities=mapfile.entities, brush_count=count, dropped=dropped)


def _whole_number(keys, key: str, path: str, reporter: Reporter) -> float:
    """A smoothing key as a number; text that is none reads as 0, as qbsp's atoi reads it
    (a released level has `"_phong" "a"`), with a warning at the value."""
    try:
        return key_number(keys, key, 0.0, path=path)
    except BrushworkError as e:
        reporter.warning(f"{str(e).replace(': error: ', ': ', 1)}; taken as 0")
        return 0.0


def entity_phong(keys, world, path: str, reporter: Reporter) -> Phong:
    """What `_phong`, `_phong_angle`, `_phong_angle_concave` and `_phong_group` ask of an
    entity's faces, as ericw-tools' qbsp reads them: `_phong 1` smooths up to 89 degrees
    unless `_phong_angle` says otherwise; an entity without `_phong` or `_phong_angle`
    takes worldspawn's; angles are held to 0-360."""
    def get(key: str) -> float:
        src = keys if keys.get(key, "").strip() or not world.get(key, "").strip() else world
        return _whole_number(src, key, path, reporter)

    phong = int(get("_phong"))
    angle = get("_phong_angle")
    if phong and angle == 0:
        angle = DEFAULT_PHONG_ANGLE
    concave = _whole_number(keys, "_phong_angle_concave", path, reporter)
    group = int(_whole_number(keys, "_phong_group", path, reporter))
    return Phong(min(max(angle, 0.0), 360.0), min(max(concave, 0.0), 360.0), group)


def origin_brush_center(ent: MapEntity) -> np.ndarray | None:
    """The centre of the entity's `origin` brush, which becomes its origin."""
    for mb in ent.brushes:
        if not any(C.texture_kind(f.texture) == "origin" for f in mb.faces):
            continue
        normals, dists = [], []
        for f in mb.faces:
            p0, p1, p2 = (np.array(p, dtype=np.float64) for p in f.points)
            n = np.cross(p0 - p1, p2 - p1)
            ln = np.linalg.norm(n)
            if ln < 1e-9:
                return None
            n /= ln
            normals.append(n)
            dists.append(float(n @ p1))
        pts, _counts = brush_windings(np.array(normals), np.array(dists), BRUSH_EPSILON)
        if len(pts) == 0:
            return None
        return (pts.min(axis=0) + pts.max(axis=0)) / 2
    return None
