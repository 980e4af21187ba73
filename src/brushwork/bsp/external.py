"""`misc_external_map`: brushes brought in from another .map file (an ericw-tools feature).

The entity names a file (`_external_map`, relative to the including map), the class its
brushes become (`_external_map_classname`, func_group by default, so they join the world),
and how to place them: `origin`, `_external_map_angle` (yaw, degrees) or
`_external_map_angles` (pitch yaw roll), and `_external_map_scale`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from brushwork.errors import BrushworkError
from brushwork.formats.keyvalues import (
    NUMBER_LIMIT,
    RANGE_TEXT,
    EntityKeys,
    key_number,
    key_numbers,
    key_vector,
)
from brushwork.formats.mapfile import MapBrush, MapEntity, MapFile, read_map
from brushwork.progress import Reporter


def _key_error(ent: MapEntity, key: str, message: str, path: str) -> BrushworkError:
    if isinstance(ent.keys, EntityKeys):
        return ent.keys.error(key, message)
    return BrushworkError(message, path, ent.line, ent.column)


def _rotation(keys: dict[str, str]) -> np.ndarray:
    angles = key_vector(keys, "_external_map_angles")
    if angles is not None:
        pitch, yaw, roll = angles
    else:
        pitch, roll = 0.0, 0.0
        yaw = key_number(keys, "_external_map_angle", 0.0)
    p, y, r = (math.radians(a) for a in (pitch, yaw, roll))
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    return rz @ ry @ rx


def _transform(brush: MapBrush, matrix: np.ndarray, origin: np.ndarray,
               mirrored: bool) -> MapBrush:
    faces = []
    for f in brush.faces:
        pts = [tuple(float(c) for c in matrix @ np.array(p) + origin) for p in f.points]
        if mirrored:  # a negative scale turns the brush inside out: keep normals outward
            pts = [pts[2], pts[1], pts[0]]
        rot = matrix / np.cbrt(abs(np.linalg.det(matrix)))
        u = tuple(float(c) for c in rot @ np.array(f.uaxis)) if f.uaxis is not None else None
        v = tuple(float(c) for c in rot @ np.array(f.vaxis)) if f.vaxis is not None else None
        faces.append(replace(f, points=tuple(pts), uaxis=u, vaxis=v))
    return MapBrush(faces=faces, line=brush.line, column=brush.column)


def expand_external_maps(mapfile: MapFile, reporter: Reporter, depth: int = 0) -> MapFile:
    """The map with every misc_external_map replaced by the brushes it names."""
    if not any(e.classname == "misc_external_map" for e in mapfile.entities):
        return mapfile
    if depth > 8:
        raise BrushworkError("misc_external_map includes nest more than 8 deep", mapfile.path)
    base = Path(mapfile.path).parent
    out: list[MapEntity] = []
    for ent in mapfile.entities:
        if ent.classname != "misc_external_map":
            out.append(ent)
            continue
        name = ent.keys.get("_external_map", "")
        path = base / name
        if not name or not path.is_file():
            raise BrushworkError(f"misc_external_map: cannot find '{name}'", mapfile.path,
                                 ent.line, ent.column)
        included = expand_external_maps(read_map(path), reporter, depth + 1)
        scale = key_numbers(ent.keys, "_external_map_scale", 3, path=mapfile.path,
                            broadcast=True) or (1.0, 1.0, 1.0)
        if 0.0 in scale:
            raise _key_error(ent, "_external_map_scale", "the key '_external_map_scale' "
                             "must not be 0 (it flattens the brushes)", mapfile.path)
        matrix = _rotation(ent.keys) @ np.diag(scale)
        origin = np.array(key_vector(ent.keys, "origin", path=mapfile.path) or (0.0, 0.0, 0.0))
        mirrored = np.linalg.det(matrix) < 0
        brushes = [_transform(b, matrix, origin, mirrored)
                   for b in included.worldspawn.brushes]
        if any(abs(c) > NUMBER_LIMIT for b in brushes for f in b.faces for p in f.points
               for c in p):
            raise BrushworkError(f"misc_external_map: placed brushes of '{name}' reach past "
                                 f"the range a level can hold ({RANGE_TEXT})", mapfile.path,
                                 ent.line, ent.column)
        keys = EntityKeys({k: v for k, v in ent.keys.items() if not k.startswith("_external_map")},
                          path=mapfile.path, positions=getattr(ent.keys, "positions", None))
        keys["classname"] = ent.keys.get("_external_map_classname", "func_group")
        keys.pop("origin", None) if keys["classname"] == "func_group" else None
        out.append(MapEntity(keys=keys, brushes=brushes, line=ent.line, column=ent.column))
        reporter.info(f"misc_external_map: {len(brushes)} brushes from {name}")
    return MapFile(path=mapfile.path, entities=out)
