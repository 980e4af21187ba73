"""Mip textures (`miptex_t`): the picture format that WAD files and the BSP textures lump share."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

HEADER = struct.Struct("<16sII4I")  # name, width, height, offsets of the four mip levels


@dataclass
class MipTexture:
    """A palettised texture with its four mip levels (full, 1/2, 1/4, 1/8 size).

    `mips` holds palette indices row by row; `palette` is 768 bytes of RGB for Half-Life
    (WAD3) textures and None for Quake ones, which use the game palette.
    """

    name: str
    width: int
    height: int
    mips: list[bytes] = field(default_factory=list)
    palette: bytes | None = None

    def encode(self) -> bytes:
        """The texture as `miptex_t` followed by its pixels, as the BSP textures lump stores it."""
        name = self.name.encode("latin-1")[:15].ljust(16, b"\0")
        if not self.mips:
            return HEADER.pack(name, self.width, self.height, 0, 0, 0, 0)
        offsets = []
        pos = HEADER.size
        for level in self.mips:
            offsets.append(pos)
            pos += len(level)
        data = HEADER.pack(name, self.width, self.height, *offsets) + b"".join(self.mips)
        if self.palette is not None:
            data += struct.pack("<H", 256) + self.palette + b"\0\0"
        return data

    @classmethod
    def decode(cls, data: bytes, offset: int = 0) -> MipTexture:
        """Read a `miptex_t` at `offset`; levels whose offset is zero are left out."""
        raw_name, width, height, *offsets = HEADER.unpack_from(data, offset)
        name = raw_name.split(b"\0", 1)[0].decode("latin-1")
        mips: list[bytes] = []
        if width > 0 and height > 0 and all(offsets):
            for level, ofs in enumerate(offsets):
                size = max(1, width >> level) * max(1, height >> level)
                start = offset + ofs
                mips.append(bytes(data[start:start + size]))
        return cls(name=name, width=width, height=height, mips=mips)


def make_mips(width: int, height: int, pixels: bytes) -> list[bytes]:
    """Four mip levels from a full-size picture, by taking every 2nd, 4th, 8th pixel."""
    levels = [bytes(pixels)]
    for level in (1, 2, 3):
        step = 1 << level
        w, h = max(1, width >> level), max(1, height >> level)
        rows = []
        for y in range(h):
            row = pixels[y * step * width:(y * step * width) + width]
            rows.append(row[::step][:w])
        levels.append(b"".join(rows))
    return levels


def stand_in(name: str, width: int | None = None, height: int | None = None) -> MipTexture:
    """A checkerboard that takes the place of a texture that no wad provides.

    A sky (`sky*`) is 256 x 128, as engines cut it: the right half is the far layer, the left
    the near one, where index 0 shows the far layer through; so the stand-in has both."""
    a, b = 15, 251  # white-ish and magenta-ish in the Quake palette
    sky = name.lower().startswith("sky")
    width = width or (256 if sky else 64)
    height = height or (128 if sky else 64)
    y, x = np.mgrid[0:height, 0:width]
    pixels = np.where(((x // 8) + (y // 8)) % 2 == 0, a, b).astype(np.uint8)
    if sky:
        near = x < width // 2
        grid = (x % 32 == 0) | (y % 32 == 0)
        pixels = np.where(near, np.where(grid, a, 0), pixels).astype(np.uint8)
    return MipTexture(name=name, width=width, height=height,
                      mips=make_mips(width, height, pixels.tobytes()))
