"""WAD2 (Quake) and WAD3 (Half-Life) texture files: read, write, find, look up.

A map names its wads in worldspawn's "wad" key with paths from the author's own disk, so
`find_wads` tries the path, then the file name beside the map, then the file name in the
user's wad folders. `TextureSet` then answers every texture name, with a stand-in where no
wad has it, so that a missing texture costs a warning rather than the compile.
"""

from __future__ import annotations

import dataclasses
import os
import struct
import tempfile
from collections.abc import Iterable
from pathlib import Path

from brushwork.errors import BrushworkError, read_input
from brushwork.formats import miptex
from brushwork.formats.miptex import MipTexture
from brushwork.progress import Reporter

HEADER = struct.Struct("<4sii")          # magic, number of lumps, offset of the directory
ENTRY = struct.Struct("<iiiBBxx16s")     # filepos, disksize, size, type, compression, name

TYPE_PALETTE = 0x40
TYPE_QPIC = 0x42
TYPE_MIPTEX_WAD3 = 0x43
TYPE_MIPTEX = 0x44
MIPTEX_TYPES = (TYPE_MIPTEX, TYPE_MIPTEX_WAD3)

MAX_SIZE = 8192  # larger textures than this mean a corrupt header, not a real picture


def _decode_lump(data: bytes, name: str, path: str) -> MipTexture:
    """One miptex lump, checked against its own length; WAD3 lumps also carry a palette."""
    if len(data) < miptex.HEADER.size:
        raise BrushworkError(f"texture '{name}' is cut short ({len(data)} bytes, a mip "
                             f"texture header needs {miptex.HEADER.size})", path)
    _, width, height, *offsets = miptex.HEADER.unpack_from(data, 0)
    if not (0 < width <= MAX_SIZE and 0 < height <= MAX_SIZE):
        raise BrushworkError(f"texture '{name}' has an impossible size {width}x{height}", path)
    end = miptex.HEADER.size
    if any(offsets):
        for level, ofs in enumerate(offsets):
            size = max(1, width >> level) * max(1, height >> level)
            if ofs <= 0 or ofs + size > len(data):
                raise BrushworkError(f"texture '{name}': mip level {level} lies outside its "
                                     f"lump (offset {ofs}, {size} bytes, lump {len(data)} "
                                     "bytes)", path)
            end = max(end, ofs + size)
    texture = MipTexture.decode(data)
    texture.name = name
    if any(offsets) and len(data) >= end + 2:
        (count,) = struct.unpack_from("<H", data, end)
        if 0 < count <= 256 and len(data) >= end + 2 + 3 * count:
            palette = bytes(data[end + 2:end + 2 + 3 * count])
            texture.palette = palette.ljust(768, b"\0")
    return texture


def read_wad(path: str | os.PathLike[str]) -> dict[str, MipTexture]:
    """All mip textures of a WAD2 or WAD3 file, keyed by lower-case name.

    Other lumps (palettes, pictures) and compressed lumps are skipped; the first of two
    lumps with the same name wins, as in the engines' own lookup.
    """
    name = os.fspath(path)
    data = read_input(name, "wad")
    if len(data) < HEADER.size:
        raise BrushworkError(f"not a wad: the file is {len(data)} bytes, shorter than a wad "
                             "header", name)
    magic, count, table = HEADER.unpack_from(data, 0)
    if magic not in (b"WAD2", b"WAD3"):
        raise BrushworkError(f"not a WAD2 or WAD3 file (it starts with {magic!r})", name)
    if count < 0 or table < HEADER.size or table + count * ENTRY.size > len(data):
        raise BrushworkError(f"the wad is truncated or corrupt: its directory of {count} "
                             f"entries at offset {table} runs past the end of the file "
                             f"({len(data)} bytes)", name)
    textures: dict[str, MipTexture] = {}
    for i in range(count):
        filepos, disksize, _size, kind, compression, raw = ENTRY.unpack_from(
            data, table + i * ENTRY.size)
        lump_name = raw.split(b"\0", 1)[0].decode("latin-1")
        if (kind & 0xFF) not in MIPTEX_TYPES or compression != 0:
            continue
        if filepos < 0 or disksize < 0 or filepos + disksize > len(data):
            raise BrushworkError(f"the wad is truncated or corrupt: texture '{lump_name}' "
                                 f"({disksize} bytes at offset {filepos}) runs past the end "
                                 f"of the file ({len(data)} bytes)", name)
        texture = _decode_lump(data[filepos:filepos + disksize], lump_name, name)
        textures.setdefault(lump_name.lower(), texture)
    return textures


def write_wad(path: str | os.PathLike[str], textures: list[MipTexture],
              version: int = 2) -> None:
    """Write textures as a WAD2 (Quake) or WAD3 (Half-Life, palette per texture) file.

    The file is written beside its final name and then renamed over it, so a failed write
    never leaves a half-written wad where a good one was.
    """
    if version not in (2, 3):
        raise ValueError(f"wad version must be 2 or 3, not {version}")
    name = os.fspath(path)
    kind = TYPE_MIPTEX if version == 2 else TYPE_MIPTEX_WAD3
    lumps: list[tuple[bytes, bytes]] = []
    seen: set[str] = set()
    for texture in textures:
        raw = texture.name.encode("latin-1")
        if not raw or len(raw) > 15:
            raise BrushworkError(f"texture name {texture.name!r} must be 1 to 15 characters "
                                 "to fit a wad", name)
        if texture.name.lower() in seen:
            raise BrushworkError(f"texture '{texture.name}' is given twice", name)
        seen.add(texture.name.lower())
        if version == 2:
            body = dataclasses.replace(texture, palette=None).encode()
        else:
            if texture.palette is None or len(texture.palette) != 768:
                raise BrushworkError(f"texture '{texture.name}' has no 768-byte palette, "
                                     "which a WAD3 texture needs", name)
            body = texture.encode()
        lumps.append((raw, body))

    out = bytearray(HEADER.size)
    directory = bytearray()
    for raw, body in lumps:
        filepos = len(out)
        out += body
        out += b"\0" * (-len(out) % 4)
        directory += ENTRY.pack(filepos, len(body), len(body), kind, 0, raw.ljust(16, b"\0"))
    table = len(out)
    out += directory
    HEADER.pack_into(out, 0, b"WAD%d" % version, len(lumps), table)

    folder = os.path.dirname(os.path.abspath(name))
    fd, temp = tempfile.mkstemp(prefix=".wad-", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(out)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, name)
    except BaseException:
        try:
            os.unlink(temp)
        except OSError:
            pass
        raise


def _find_in(folder: Path, filename: str, listings: dict[Path, dict[str, str]]) -> Path | None:
    """`filename` in `folder`, exactly or else ignoring case (maps come from Windows)."""
    exact = folder / filename
    if exact.is_file():
        return exact
    if folder not in listings:
        try:
            listings[folder] = {p.lower(): p for p in sorted(os.listdir(folder))}
        except OSError:
            listings[folder] = {}
    match = listings[folder].get(filename.lower())
    if match is not None and (folder / match).is_file():
        return folder / match
    return None


def find_wads(wad_key: str, map_dir: Path,
              wadpath: Iterable[Path]) -> tuple[list[Path], list[str]]:
    """Resolve worldspawn's "wad" key to files: (found paths in key order, warnings)."""
    map_dir = Path(map_dir)
    folders = [Path(p) for p in wadpath]
    listings: dict[Path, dict[str, str]] = {}
    found: list[Path] = []
    warnings: list[str] = []
    for entry in wad_key.replace(",", ";").split(";"):
        entry = entry.strip()
        if not entry:
            continue
        given = entry.replace("\\", "/")
        filename = given.rstrip("/").rsplit("/", 1)[-1]
        candidate: Path | None = None
        direct = map_dir / given
        if direct.is_file():
            candidate = direct
        if candidate is None and filename:
            candidate = _find_in(map_dir, filename, listings)
            for folder in folders:
                if candidate is not None:
                    break
                candidate = _find_in(folder, filename, listings)
        if candidate is None:
            where = ", ".join(str(p) for p in [map_dir, *folders])
            warnings.append(f"wad '{entry}' not found (looked for '{filename}' in {where})")
            continue
        if any(candidate.resolve() == p.resolve() for p in found):
            continue
        found.append(candidate)
    return found, warnings


class TextureSet:
    """Texture lookup over a map's wads in order; the first wad that has a name wins.

    With a reporter, an unreadable wad and each missing texture become warnings (the
    compile goes on with stand-ins); without one, an unreadable wad raises BrushworkError.
    """

    def __init__(self, wads: list[Path], reporter: Reporter | None = None) -> None:
        self.reporter = reporter
        self.textures: dict[str, MipTexture] = {}
        self.missing: list[str] = []
        self._missing: set[str] = set()
        self._odd: set[str] = set()
        self._cache: dict[str, MipTexture] = {}
        for wad in wads:
            try:
                contents = read_wad(wad)
            except BrushworkError as err:
                if reporter is None:
                    raise
                # A broken wad should not stop a compile: its textures get stand-ins.
                reporter.warning(str(err))
                continue
            for key, texture in contents.items():
                self.textures.setdefault(key, texture)

    def get(self, name: str) -> tuple[MipTexture, bool]:
        """(texture named exactly as asked, whether a wad had it); a stand-in if none did."""
        if name in self._cache:
            return self._cache[name], name.lower() not in self._missing
        key = name.lower()
        texture = self.textures.get(key)
        found = texture is not None
        if texture is None:
            texture = miptex.stand_in(name)
            if key not in self._missing:
                self._missing.add(key)
                self.missing.append(name)
                if self.reporter is not None:
                    self.reporter.warning(
                        f"texture '{name}' is in none of the wads: using a stand-in")
        else:
            if (texture.width % 16 or texture.height % 16) and key not in self._odd:
                self._odd.add(key)
                if self.reporter is not None:
                    # Quakespasm warns at load; software renderers draw such a texture skewed
                    self.reporter.warning(f"texture '{name}' is {texture.width} x "
                                          f"{texture.height}: engines expect sizes that are "
                                          "multiples of 16")
            if texture.name != name:
                texture = dataclasses.replace(texture, name=name)
        self._cache[name] = texture
        return texture, found
