"""Write .map text from Python: axis-aligned boxes, hollow rooms, entities.

For test levels and the example level: a few lines of Python instead of hand-typed
plane points. Faces are Quake standard, with points ordered so that the plane's normal
faces out of the brush, as editors write them.
"""

from __future__ import annotations

import numpy as np

WALL = 16  # thickness of the walls `room` makes


def face(normal, point, tex: str) -> str:
    """A Quake standard face line for the plane through `point` with outward `normal`."""
    n = np.array(normal, dtype=float)
    n /= np.linalg.norm(n)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = a - n * (a @ n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    p1 = np.array(point, dtype=float)
    p0 = p1 + u * 64
    p2 = p1 + v * 64
    pts = " ".join("( " + " ".join(f"{c:g}" for c in p) + " )" for p in (p0, p1, p2))
    return f"{pts} {tex} 0 0 0 1 1"


def box(x0, y0, z0, x1, y1, z1, tex: str, top: str | None = None,
        bottom: str | None = None) -> str:
    """A box brush from (x0, y0, z0) to (x1, y1, z1)."""
    sides = [
        ((1, 0, 0), (x1, y0, z0), tex), ((-1, 0, 0), (x0, y0, z0), tex),
        ((0, 1, 0), (x0, y1, z0), tex), ((0, -1, 0), (x0, y0, z0), tex),
        ((0, 0, 1), (x0, y0, z1), top or tex), ((0, 0, -1), (x0, y0, z0), bottom or tex),
    ]
    return "{\n" + "".join(face(n, p, t) + "\n" for n, p, t in sides) + "}\n"


def hollow(x0, y0, z0, x1, y1, z1, tex: str, wall: float = WALL,
           skip: tuple[str, ...] = ()) -> list[str]:
    """Six box brushes enclosing the space (x0..x1, y0..y1, z0..z1); leave out the walls
    named in `skip` ('+x', '-x', '+y', '-y', '+z', '-z') to make an opening."""
    w = wall
    parts = {
        "-z": (x0 - w, y0 - w, z0 - w, x1 + w, y1 + w, z0),
        "+z": (x0 - w, y0 - w, z1, x1 + w, y1 + w, z1 + w),
        "-x": (x0 - w, y0 - w, z0, x0, y1 + w, z1),
        "+x": (x1, y0 - w, z0, x1 + w, y1 + w, z1),
        "-y": (x0, y0 - w, z0, x1, y0, z1),
        "+y": (x0, y1, z0, x1, y1 + w, z1),
    }
    return [box(*c, tex) for k, c in parts.items() if k not in skip]


def entity(keys: dict[str, str], brushes=()) -> str:
    """An entity block with its keys and brushes."""
    body = "".join(f'"{k}" "{v}"\n' for k, v in keys.items())
    return "{\n" + body + "".join(brushes) + "}\n"


def level(world: list[str], entities: list[dict[str, str]] = (),
          worldspawn: dict[str, str] | None = None) -> str:
    """A whole .map: worldspawn with `world` brushes, then point entities."""
    keys = {"classname": "worldspawn"}
    keys.update(worldspawn or {})
    return entity(keys, world) + "".join(entity(e) for e in entities)
