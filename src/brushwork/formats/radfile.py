"""Lights files (`lights.rad`): which textures glow, in what colour, how brightly.

One entry a line: `TEXTURE_NAME red green blue intensity`. Colour components are 0-255
(or 0-1 when all three are at most 1); `//` starts a comment that runs to the end of the line;
blank lines are ignored. Texture names are matched without regard to case, as Quake's tools
match texture names, so the table is keyed by the lower-case name. A later entry for the same
name replaces an earlier one, which lets `LEVEL.rad` override a shared `lights.rad`.

The intensity is in the units of a light entity's `light` value: it is the light that a
surface facing a large glowing area close by receives from it (less from a small or distant
one, by the area's form factor).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from brushwork.errors import BrushworkError, read_input
from brushwork.formats.keyvalues import NUMBER_TEXT

# A glowing surface reaches as far as the square root of its intensity; past this it lights
# every luxel of any level from every patch, and the light stage's time grows with it.
MAX_INTENSITY = 100_000.0


@dataclass(frozen=True)
class GlowTexture:
    """A glowing texture: `color` is 0-1 per channel, `intensity` in light units."""

    name: str
    color: tuple[float, float, float]
    intensity: float


def parse_rad(text: str, path: str = "<lights>") -> dict[str, GlowTexture]:
    """Parse lights-file text into {lower-case texture name: GlowTexture}."""
    table: dict[str, GlowTexture] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        cut = raw.find("//")
        line = raw if cut < 0 else raw[:cut]
        # Tokens with the column (1-based) where each one starts, for error messages.
        tokens: list[tuple[str, int]] = []
        i = 0
        while i < len(line):
            if line[i].isspace():
                i += 1
                continue
            j = i
            while j < len(line) and not line[j].isspace():
                j += 1
            tokens.append((line[i:j], i + 1))
            i = j
        if not tokens:
            continue
        if len(tokens) != 5:
            col = tokens[-1][1] + len(tokens[-1][0]) if len(tokens) < 5 else tokens[5][1]
            raise BrushworkError(
                f"expected `TEXTURE_NAME red green blue intensity` (5 fields), found "
                f"{len(tokens)}", path, lineno, col)
        name = tokens[0][0]
        values = []
        for what, (tok, col) in zip(("red", "green", "blue", "intensity"), tokens[1:]):
            if not NUMBER_TEXT.match(tok):
                raise BrushworkError(f"expected a number for {what}, found {tok!r}", path,
                                     lineno, col)
            value = float(tok)
            top = MAX_INTENSITY if what == "intensity" else 255.0
            if not 0 <= value <= top:
                raise BrushworkError(f"{what} must be 0 to {top:g}, found {tok!r}",
                                     path, lineno, col)
            values.append(value)
        r, g, b, intensity = values
        scale = 1.0 if max(r, g, b) <= 1.0 else 1.0 / 255.0
        table[name.lower()] = GlowTexture(name, (r * scale, g * scale, b * scale), intensity)
    return table


def read_rad(path: str | os.PathLike) -> dict[str, GlowTexture]:
    """Read and parse a lights file."""
    return parse_rad(read_input(path, "lights file").decode("latin-1"), os.fspath(path))


def lights_for_level(bsp_path: str | os.PathLike,
                     lights_file: str | os.PathLike | None = None) -> dict[str, GlowTexture]:
    """The glowing textures for a level.

    With `lights_file`, only that file (it must exist). Otherwise `lights.rad` beside the
    level, then `LEVEL.rad`, whose entries override the shared file's.
    """
    if lights_file is not None:
        return read_rad(lights_file)
    bsp_path = Path(bsp_path)
    table: dict[str, GlowTexture] = {}
    for candidate in (bsp_path.parent / "lights.rad", bsp_path.with_suffix(".rad")):
        if candidate.is_file():
            table.update(read_rad(candidate))
    return table
