"""`LEVEL.texinfo.json`: light settings per texinfo that the bsp stage hands on to light.

Keys such as `_phong` are written on func_group and func_detail entities, whose brushes join
the world, so the entities lump no longer says which faces they made. ericw-tools' qbsp
therefore gives such faces texinfos of their own and writes, beside the BSP, a JSON object
from texinfo number (as text) to that texinfo's settings; its light reads the file back.
brushwork writes and reads the same file, so either tool's light reads either tool's bsp
output. The settings held here (others in the file are ignored):

- `phong_angle`: smooth normals with neighbours at most this many degrees apart (0: none);
- `phong_angle_concave`: the same for concave joints (0: as `phong_angle`);
- `phong_group`: faces smooth only with faces of the same group number.

A texinfo the file does not list has all three zero. The file's name is the BSP's with
`.texinfo.json` in place of `.bsp`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import atomic_write

SUFFIX = ".texinfo.json"
DEFAULT_PHONG_ANGLE = 89.0   # `_phong 1` without `_phong_angle`


@dataclass(frozen=True)
class Phong:
    """One texinfo's smoothing settings (all zero: no smoothing)."""

    angle: float = 0.0
    angle_concave: float = 0.0
    group: int = 0

    def __bool__(self) -> bool:
        return bool(self.angle or self.angle_concave or self.group)


NO_PHONG = Phong()


def flags_path(bsp_path: str | os.PathLike) -> Path:
    """The side file of a level: `LEVEL.texinfo.json` beside `LEVEL.bsp`."""
    return Path(bsp_path).with_suffix(SUFFIX)


def encode_flags(phong: list[Phong]) -> bytes:
    """The file's bytes: an entry for every texinfo with settings, in texinfo order."""
    out = {}
    for i, p in enumerate(phong):
        if not p:
            continue
        entry: dict[str, float | int] = {}
        if p.angle:
            entry["phong_angle"] = p.angle
        if p.angle_concave:
            entry["phong_angle_concave"] = p.angle_concave
        if p.group:
            entry["phong_group"] = p.group
        out[str(i)] = entry
    return (json.dumps(out, indent=1) + "\n").encode()


def write_flags(bsp_path: str | os.PathLike, phong: list[Phong]) -> Path | None:
    """Write the side file when any texinfo has settings, else remove an old one (another
    compile's, which would be read against this level). Returns the path written."""
    path = flags_path(bsp_path)
    if any(phong):
        atomic_write(path, encode_flags(phong))
        return path
    if path.exists():
        path.unlink()
    return None


def _number(value, key: str, where: str, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value):
        raise BrushworkError(f"texinfo {where}: '{key}' must be a number, not {value!r}", name)
    return float(value)


def decode_flags(data: bytes, ntexinfo: int, name: str = "<bytes>") -> list[Phong]:
    """The settings of each of the level's `ntexinfo` texinfos."""
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BrushworkError(f"not a texinfo settings file: {e}", name) from None
    if not isinstance(doc, dict):
        raise BrushworkError("not a texinfo settings file: expected a JSON object", name)
    out = [NO_PHONG] * ntexinfo
    for key, entry in doc.items():
        if not key.isdigit() or int(key) >= ntexinfo:
            raise BrushworkError(f"texinfo {key!r} is not one of the level's {ntexinfo} "
                                 f"(the file belongs to another compile)", name)
        if not isinstance(entry, dict):
            raise BrushworkError(f"texinfo {key}: expected an object", name)
        angle = _number(entry.get("phong_angle", 0), "phong_angle", key, name)
        concave = _number(entry.get("phong_angle_concave", 0), "phong_angle_concave", key,
                          name)
        group = _number(entry.get("phong_group", 0), "phong_group", key, name)
        out[int(key)] = Phong(min(max(angle, 0.0), 360.0), min(max(concave, 0.0), 360.0),
                              int(group))
    return out


def read_flags(bsp_path: str | os.PathLike, ntexinfo: int) -> list[Phong]:
    """The settings beside `bsp_path`, all zero when the level has no side file."""
    path = flags_path(bsp_path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [NO_PHONG] * ntexinfo
    except OSError as e:
        raise BrushworkError(f"cannot read: {e.strerror}", str(path)) from None
    return decode_flags(data, ntexinfo, str(path))
