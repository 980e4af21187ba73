"""`.lit` files: the coloured lightmaps that Quake engines read beside a BSP.

Format (QLIT version 1): the four bytes `QLIT`, a little-endian int32 version (1), then three
bytes (red, green, blue) for every byte of the BSP's lighting lump, in the same order, so a
face's colour lightmap starts at 3 × its `lightofs`.
"""

from __future__ import annotations

import os
import struct

import numpy as np

from brushwork.errors import BrushworkError, read_input
from brushwork.formats.bspfile import atomic_write

MAGIC = b"QLIT"
VERSION = 1
HEADER = struct.Struct("<4si")


def encode_lit(rgb: np.ndarray | bytes) -> bytes:
    """The file's bytes for (n, 3) uint8 colour samples (or raw RGB bytes)."""
    data = rgb.astype(np.uint8).tobytes() if isinstance(rgb, np.ndarray) else bytes(rgb)
    if len(data) % 3:
        raise ValueError("colour data must be a whole number of RGB triples")
    return HEADER.pack(MAGIC, VERSION) + data


def decode_lit(data: bytes, name: str = "<bytes>") -> np.ndarray:
    """The (n, 3) uint8 colour samples of a `.lit` file."""
    if len(data) < HEADER.size:
        raise BrushworkError("not a .lit file: too short for a header", name)
    magic, version = HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise BrushworkError(f"not a .lit file (starts with {magic!r}, expected b'QLIT')", name)
    if version != VERSION:
        raise BrushworkError(f".lit version {version} is not supported (expected 1)", name)
    body = data[HEADER.size:]
    if len(body) % 3:
        raise BrushworkError(".lit file size is not header + a multiple of 3 bytes", name)
    return np.frombuffer(body, dtype=np.uint8).reshape(-1, 3).copy()


def write_lit(path: str | os.PathLike, rgb: np.ndarray | bytes) -> None:
    """Write atomically."""
    atomic_write(path, encode_lit(rgb))


def read_lit(path: str | os.PathLike) -> np.ndarray:
    return decode_lit(read_input(path, ".lit file"), os.fspath(path))
