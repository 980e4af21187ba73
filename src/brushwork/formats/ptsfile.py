"""Point files (`.pts`): the trail qbsp writes from an entity out to the void when a level
leaks, which editors draw as a line to follow to the hole.

Format: one point a line, `x y z` in decimal. Blank lines are skipped; any other line must
start with three numbers (further fields are ignored, as editors ignore them).
"""

from __future__ import annotations

import os

import numpy as np

from brushwork.errors import BrushworkError, read_input
from brushwork.formats.bspfile import atomic_write


def encode_pts(points: np.ndarray) -> bytes:
    """The file's bytes for (n, 3) points, three decimals each."""
    return "".join(f"{p[0]:.3f} {p[1]:.3f} {p[2]:.3f}\n" for p in points).encode("ascii")


def decode_pts(data: bytes, name: str = "<bytes>") -> np.ndarray:
    """The (n, 3) float64 points of a point file; a line that is not three numbers is an
    error naming it."""
    rows = []
    for lineno, line in enumerate(data.decode("latin-1").splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            if len(parts) < 3:
                raise ValueError
            rows.append([float(v) for v in parts[:3]])
        except ValueError:
            raise BrushworkError(f"expected three numbers, found {line.strip()!r}", name,
                                 lineno) from None
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def write_pts(path: str | os.PathLike, points: np.ndarray) -> None:
    """Write atomically."""
    atomic_write(path, encode_pts(points))


def read_pts(path: str | os.PathLike) -> np.ndarray:
    return decode_pts(read_input(path, "point file"), os.fspath(path))
