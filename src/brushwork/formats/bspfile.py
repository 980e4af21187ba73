"""Quake BSP29 and BSP2 files: read and write every lump.

In memory every lump is a numpy structured array in the wide BSP2 form (32-bit indices,
float bounds), whatever the file's version, so a stage never cares which one it came from.
The writer narrows to BSP29 when asked and refuses, with the name of the limit, when a value
does not fit; `choose_version` tells which version a level needs.
"""

from __future__ import annotations

import os
import struct
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from brushwork.errors import BrushworkError, read_input
from brushwork.formats.keyvalues import EntityKeys
from brushwork.formats.miptex import MipTexture

BSP29 = 29
BSP2 = struct.unpack("<i", b"BSP2")[0]
BSP2RMQ = struct.unpack("<i", b"2PSB")[0]

LUMP_NAMES = ("entities", "planes", "textures", "vertices", "visibility", "nodes", "texinfo",
              "faces", "lighting", "clipnodes", "leaves", "marksurfaces", "edges",
              "surfedges", "models")
NUM_LUMPS = len(LUMP_NAMES)
HEADER = struct.Struct("<i" + "ii" * NUM_LUMPS)

# In-memory (wide) record layouts ------------------------------------------------------------
PLANE = np.dtype([("normal", "<f4", 3), ("dist", "<f4"), ("type", "<i4")])
VERTEX = np.dtype([("point", "<f4", 3)])
NODE = np.dtype([("planenum", "<i4"), ("children", "<i4", 2), ("mins", "<f4", 3),
                 ("maxs", "<f4", 3), ("firstface", "<u4"), ("numfaces", "<u4")])
TEXINFO = np.dtype([("vecs", "<f4", (2, 4)), ("miptex", "<i4"), ("flags", "<i4")])
FACE = np.dtype([("planenum", "<i4"), ("side", "<i4"), ("firstedge", "<i4"),
                 ("numedges", "<i4"), ("texinfo", "<i4"), ("styles", "u1", 4),
                 ("lightofs", "<i4")])
CLIPNODE = np.dtype([("planenum", "<i4"), ("children", "<i4", 2)])
LEAF = np.dtype([("contents", "<i4"), ("visofs", "<i4"), ("mins", "<f4", 3),
                 ("maxs", "<f4", 3), ("firstmarksurface", "<u4"),
                 ("nummarksurfaces", "<u4"), ("ambient", "u1", 4)])
MARKSURFACE = np.dtype("<u4")
EDGE = np.dtype([("v", "<u4", 2)])
SURFEDGE = np.dtype("<i4")
MODEL = np.dtype([("mins", "<f4", 3), ("maxs", "<f4", 3), ("origin", "<f4", 3),
                  ("headnode", "<i4", 4), ("visleafs", "<i4"), ("firstface", "<i4"),
                  ("numfaces", "<i4")])

# On-disk layouts of the lumps that differ between the versions ------------------------------
DISK29 = {
    "nodes": np.dtype([("planenum", "<i4"), ("children", "<i2", 2), ("mins", "<i2", 3),
                       ("maxs", "<i2", 3), ("firstface", "<u2"), ("numfaces", "<u2")]),
    "faces": np.dtype([("planenum", "<i2"), ("side", "<i2"), ("firstedge", "<i4"),
                       ("numedges", "<i2"), ("texinfo", "<i2"), ("styles", "u1", 4),
                       ("lightofs", "<i4")]),
    "clipnodes": np.dtype([("planenum", "<i4"), ("children", "<i2", 2)]),
    "leaves": np.dtype([("contents", "<i4"), ("visofs", "<i4"), ("mins", "<i2", 3),
                        ("maxs", "<i2", 3), ("firstmarksurface", "<u2"),
                        ("nummarksurfaces", "<u2"), ("ambient", "u1", 4)]),
    "marksurfaces": np.dtype("<u2"),
    "edges": np.dtype([("v", "<u2", 2)]),
}
DISK2RMQ = dict(DISK29)
DISK2RMQ.update({
    "nodes": np.dtype([("planenum", "<i4"), ("children", "<i4", 2), ("mins", "<i2", 3),
                       ("maxs", "<i2", 3), ("firstface", "<u4"), ("numfaces", "<u4")]),
    "faces": FACE, "clipnodes": CLIPNODE,
    "leaves": np.dtype([("contents", "<i4"), ("visofs", "<i4"), ("mins", "<i2", 3),
                        ("maxs", "<i2", 3), ("firstmarksurface", "<u4"),
                        ("nummarksurfaces", "<u4"), ("ambient", "u1", 4)]),
    "marksurfaces": MARKSURFACE, "edges": EDGE,
})
WIDE = {"planes": PLANE, "vertices": VERTEX, "nodes": NODE, "texinfo": TEXINFO, "faces": FACE,
        "clipnodes": CLIPNODE, "leaves": LEAF, "marksurfaces": MARKSURFACE, "edges": EDGE,
        "surfedges": SURFEDGE, "models": MODEL}


def empty(name: str, count: int = 0) -> np.ndarray:
    """A zeroed array of `count` records of lump `name` in the wide layout."""
    return np.zeros(count, dtype=WIDE[name])


@dataclass
class Bsp:
    """A whole level as the engine sees it. Lumps are numpy arrays in the wide layout."""

    version: int = BSP29
    entities: str = ""
    planes: np.ndarray = field(default_factory=lambda: empty("planes"))
    textures: list[MipTexture | None] = field(default_factory=list)
    vertices: np.ndarray = field(default_factory=lambda: empty("vertices"))
    visibility: bytes = b""
    nodes: np.ndarray = field(default_factory=lambda: empty("nodes"))
    texinfo: np.ndarray = field(default_factory=lambda: empty("texinfo"))
    faces: np.ndarray = field(default_factory=lambda: empty("faces"))
    lighting: bytes = b""
    clipnodes: np.ndarray = field(default_factory=lambda: empty("clipnodes"))
    leaves: np.ndarray = field(default_factory=lambda: empty("leaves"))
    marksurfaces: np.ndarray = field(default_factory=lambda: empty("marksurfaces"))
    edges: np.ndarray = field(default_factory=lambda: empty("edges"))
    surfedges: np.ndarray = field(default_factory=lambda: empty("surfedges"))
    models: np.ndarray = field(default_factory=lambda: empty("models"))

    @property
    def version_name(self) -> str:
        return {BSP29: "BSP29", BSP2: "BSP2", BSP2RMQ: "2PSB"}.get(self.version, str(self.version))

    def face_vertices(self, face_index: int) -> np.ndarray:
        """The face's polygon as an (n, 3) array, in the order the engine draws it."""
        return self.face_polygons(np.array([face_index]))[0]

    def face_polygons(self, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Several faces' polygons at once: their corners one face after another (each in
        the order the engine draws it) as (n, 3), and each face's corner count."""
        fa = self.faces[np.asarray(faces, dtype=np.int64)]
        count = fa["numedges"].astype(np.int64)
        first = fa["firstedge"].astype(np.int64)
        se = self.surfedges[np.repeat(first - (np.cumsum(count) - count), count)
                            + np.arange(int(count.sum()))].astype(np.int64)
        v = self.edges["v"][np.abs(se)]
        idx = np.where(se >= 0, v[:, 0], v[:, 1])
        return self.vertices["point"][idx].astype(np.float64), count

    def entity_list(self, path: str | os.PathLike | None = None) -> list[EntityKeys]:
        """The entities lump parsed into key/value dictionaries; `path`, the file, is what
        an error about a value names."""
        return parse_entities(self.entities, None if path is None else os.fspath(path))


def parse_entities(text: str, path: str | None = None) -> list[EntityKeys]:
    """Parse the entities lump: `{ "key" "value" ... }` blocks."""
    ents: list[EntityKeys] = []
    current: EntityKeys | None = None
    i, n = 0, len(text)
    pending_key: str | None = None
    while i < n:
        c = text[i]
        if c == "{":
            current = EntityKeys(path=path, entity=len(ents))
            pending_key = None
            i += 1
        elif c == "}":
            if current is not None:
                ents.append(current)
            current = None
            i += 1
        elif c == '"':
            j = text.find('"', i + 1)
            if j < 0:
                break
            s = text[i + 1:j]
            i = j + 1
            if current is None:
                continue
            if pending_key is None:
                pending_key = s
            else:
                current[pending_key] = s
                pending_key = None
        else:
            i += 1
    return ents


def unparse_entities(ents: list[dict[str, str]]) -> str:
    """The entities lump text for a list of key/value dictionaries."""
    out = []
    for ent in ents:
        out.append("{\n")
        for k, v in ent.items():
            out.append(f'"{k}" "{v}"\n')
        out.append("}\n")
    return "".join(out)


# Reading -------------------------------------------------------------------------------------
def _disk_layouts(version: int) -> dict[str, np.dtype]:
    if version == BSP29:
        return {**WIDE, **DISK29}
    if version == BSP2:
        return dict(WIDE)
    if version == BSP2RMQ:
        return {**WIDE, **DISK2RMQ}
    raise ValueError(version)


def read_bsp(path: str | os.PathLike) -> Bsp:
    """Read a BSP29, BSP2 or 2PSB file (first finishing a replacement of it that a kill
    interrupted: see replace_together)."""
    finish_replacing(level_files(path))
    return decode_bsp(read_input(path, "level"), os.fspath(path))


def decode_bsp(data: bytes, name: str = "<bytes>") -> Bsp:
    if len(data) < HEADER.size:
        raise BrushworkError("not a BSP file: too short for a header", name)
    fields = HEADER.unpack_from(data, 0)
    version = fields[0]
    if version not in (BSP29, BSP2, BSP2RMQ):
        raise BrushworkError(f"not a Quake BSP file (version {version}; expected 29 or BSP2)",
                             name)
    layouts = _disk_layouts(version)
    bsp = Bsp(version=version)
    for i, lump in enumerate(LUMP_NAMES):
        ofs, length = fields[1 + 2 * i], fields[2 + 2 * i]
        if ofs < 0 or length < 0 or ofs + length > len(data):
            raise BrushworkError(f"lump {lump} lies outside the file", name)
        raw = data[ofs:ofs + length]
        if lump == "entities":
            bsp.entities = raw.split(b"\0", 1)[0].decode("latin-1")
        elif lump == "visibility":
            bsp.visibility = bytes(raw)
        elif lump == "lighting":
            bsp.lighting = bytes(raw)
        elif lump == "textures":
            bsp.textures = _decode_textures(raw, name)
        else:
            disk = layouts[lump]
            if length % disk.itemsize:
                raise BrushworkError(f"lump {lump} has a size ({length}) that is not a multiple "
                                     f"of its record size ({disk.itemsize})", name)
            arr = np.frombuffer(raw, dtype=disk).copy()
            setattr(bsp, lump, _widen(lump, arr))
    return bsp


def _widen(lump: str, arr: np.ndarray) -> np.ndarray:
    wide = WIDE[lump]
    if arr.dtype == wide:
        return arr
    out = np.zeros(arr.shape, dtype=wide)
    if arr.dtype.names is None:
        out[:] = arr
        return out
    for fname in wide.names:
        out[fname] = arr[fname]
    if lump == "nodes" and arr.dtype["children"].base == np.dtype("<i2"):
        # BSP29 children are signed shorts; values beyond 32767 wrap (engines read them as
        # unsigned leaf numbers): keep them as they read.
        out["children"] = arr["children"].astype(np.int32)
    return out


def _decode_textures(raw: bytes, name: str) -> list[MipTexture | None]:
    if len(raw) < 4:
        return []
    (count,) = struct.unpack_from("<i", raw, 0)
    if count < 0 or 4 + 4 * count > len(raw):
        raise BrushworkError("textures lump is corrupt", name)
    offsets = struct.unpack_from(f"<{count}i", raw, 4)
    out: list[MipTexture | None] = []
    for ofs in offsets:
        if ofs < 0 or ofs + 40 > len(raw):
            out.append(None)
        else:
            out.append(MipTexture.decode(raw, ofs))
    return out


def _encode_textures(textures: list[MipTexture | None]) -> bytes:
    head = struct.pack("<i", len(textures))
    body = bytearray()
    offsets = []
    base = 4 + 4 * len(textures)
    for tex in textures:
        if tex is None:
            offsets.append(-1)
            continue
        offsets.append(base + len(body))
        enc = tex.encode()
        body += enc
        body += b"\0" * (-len(body) % 4)
    return head + struct.pack(f"<{len(offsets)}i", *offsets) + bytes(body)


# Limits and writing --------------------------------------------------------------------------
BSP29_ENGINE_LEAVES = 32767
BSP29_LIMITS = (
    # (lump, field, lowest, highest, what the limit is)
    ("nodes", "children", -32768, 32767, "node children (32767 nodes or leaves)"),
    ("nodes", "mins", -32768, 32767, "world bounds (32767 units)"),
    ("nodes", "maxs", -32768, 32767, "world bounds (32767 units)"),
    ("nodes", "firstface", 0, 65535, "faces (65535)"),
    ("nodes", "numfaces", 0, 65535, "faces on one node (65535)"),
    ("faces", "planenum", -32768, 32767, "planes (32767)"),
    ("faces", "numedges", -32768, 32767, "edges of one face (32767)"),
    ("faces", "texinfo", -32768, 32767, "texture projections (32767)"),
    ("clipnodes", "children", -32768, 32767, "clip nodes (32767)"),
    ("leaves", "mins", -32768, 32767, "world bounds (32767 units)"),
    ("leaves", "maxs", -32768, 32767, "world bounds (32767 units)"),
    ("leaves", "firstmarksurface", 0, 65535, "marksurfaces (65535)"),
    ("leaves", "nummarksurfaces", 0, 65535, "marksurfaces of one leaf (65535)"),
    ("marksurfaces", None, 0, 65535, "faces (65535)"),
    ("edges", "v", 0, 65535, "vertices (65535)"),
)


def bsp29_overflow(bsp: Bsp) -> str | None:
    """The first BSP29 limit this level exceeds, or None when it fits BSP29."""
    if len(bsp.leaves) > BSP29_ENGINE_LEAVES:
        # the format would take one more, but Quakespasm refuses a BSP29 level with it
        return f"leaves ({BSP29_ENGINE_LEAVES}, as engines load them)"
    for lump, fname, lo, hi, what in BSP29_LIMITS:
        arr = getattr(bsp, lump)
        if len(arr) == 0:
            continue
        vals = arr if fname is None else arr[fname]
        if fname in ("mins",):
            vals = np.floor(vals)
        elif fname in ("maxs",):
            vals = np.ceil(vals)
        if vals.min() < lo or vals.max() > hi:
            return what
    return None


def choose_version(bsp: Bsp) -> tuple[int, str | None]:
    """BSP29 when everything fits, else BSP2 with the reason."""
    reason = bsp29_overflow(bsp)
    return (BSP29, None) if reason is None else (BSP2, reason)


def _narrow(lump: str, arr: np.ndarray, disk: np.dtype) -> bytes:
    if arr.dtype == disk:
        return arr.tobytes()
    out = np.zeros(arr.shape, dtype=disk)
    if disk.names is None:
        out[:] = arr
    else:
        for fname in disk.names:
            vals = arr[fname]
            if fname == "mins":
                vals = np.floor(vals)
            elif fname == "maxs":
                vals = np.ceil(vals)
            out[fname] = vals
    return out.tobytes()


def encode_bsp(bsp: Bsp) -> bytes:
    """The file's bytes. Lumps are laid out in the classic order, each 4-byte aligned."""
    if bsp.version == BSP29:
        reason = bsp29_overflow(bsp)
        if reason is not None:
            raise BrushworkError(f"level exceeds the BSP29 limit on {reason}; write BSP2")
    layouts = _disk_layouts(bsp.version)
    blobs: dict[str, bytes] = {}
    for lump in LUMP_NAMES:
        if lump == "entities":
            blobs[lump] = bsp.entities.encode("latin-1") + b"\0"
        elif lump == "visibility":
            blobs[lump] = bytes(bsp.visibility)
        elif lump == "lighting":
            blobs[lump] = bytes(bsp.lighting)
        elif lump == "textures":
            blobs[lump] = _encode_textures(bsp.textures) if bsp.textures else b""
        else:
            blobs[lump] = _narrow(lump, getattr(bsp, lump), layouts[lump])
    # Same order as the classic tools write, so offsets look familiar in a hex dump.
    order = ("planes", "leaves", "vertices", "nodes", "texinfo", "faces", "clipnodes",
             "marksurfaces", "surfedges", "edges", "models", "lighting", "visibility",
             "entities", "textures")
    pos = HEADER.size
    offsets: dict[str, tuple[int, int]] = {}
    chunks = []
    for lump in order:
        blob = blobs[lump]
        offsets[lump] = (pos, len(blob))
        pad = b"\0" * (-len(blob) % 4)
        chunks.append(blob + pad)
        pos += len(blob) + len(pad)
    header_fields = [bsp.version]
    for lump in LUMP_NAMES:
        header_fields.extend(offsets[lump])
    return HEADER.pack(*header_fields) + b"".join(chunks)


def atomic_write(path: str | os.PathLike, data: bytes, sync: bool = False) -> None:
    """Write to a temporary file beside `path`, then rename: never a half-written file.
    With `sync`, the data is on disk before the rename (it then survives a power cut too)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            if sync:
                fh.flush()
                os.fsync(fh.fileno())
        # mkstemp makes the file private; give it the mode any new file would get
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


# Files replaced together -----------------------------------------------------------------------
# The light stage rewrites LEVEL.lit and LEVEL.bsp, whose lightmap offsets the .lit follows; a
# kill between two plain renames would leave a new .lit beside the old .bsp. So each new file is
# first written whole (and synced) as `.NAME.new` beside its target, the .bsp last: once
# `.LEVEL.bsp.new` exists the replacement is decided. Then the files are renamed over their
# targets, the .bsp last. The recovery rule, applied by read_bsp before every read: if
# `.LEVEL.bsp.new` exists, rename the `.new` files still there over their targets (the .bsp
# last); if only `.LEVEL.lit.new` exists, the run was stopped before it decided: delete it.
def level_files(bsp_path: str | os.PathLike) -> list[Path]:
    """The files of a level replaced together, the deciding one (the .bsp) last."""
    path = Path(bsp_path)
    return [path.with_suffix(".lit"), path]


def pending_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.new")


def replace_together(files: list[tuple[Path, bytes]]) -> None:
    """Replace every (path, data) so that a kill at any moment leaves all the old files or,
    after finish_replacing, all the new ones. The last file decides (see above)."""
    paths = [Path(p) for p, _ in files]
    finish_replacing(paths)
    try:
        for path, data in files:
            atomic_write(pending_name(Path(path)), data, sync=True)
    except BaseException:
        if not pending_name(paths[-1]).exists():  # not decided: the old files stay
            for path in paths:
                _unlink(pending_name(path))
        raise
    finish_replacing(paths)


def finish_replacing(paths: list[Path]) -> None:
    """Complete (or, when it was not decided, undo) an interrupted replace_together."""
    paths = [Path(p) for p in paths]
    if not any(pending_name(p).exists() for p in paths):
        return
    try:
        if pending_name(paths[-1]).exists():
            for path in paths:
                if pending_name(path).exists():
                    os.replace(pending_name(path), path)
        else:
            for path in paths[:-1]:
                _unlink(pending_name(path))
    except OSError:
        pass  # a folder we may not write: leave it to a run that can


def _unlink(path: Path) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def write_bsp(path: str | os.PathLike, bsp: Bsp) -> None:
    """Encode and write atomically."""
    atomic_write(path, encode_bsp(bsp))
