"""The .map reader and writer: entities, key/value pairs and brush faces as plain data.

This module knows the text format only (Quake standard, Valve 220 and Quake 2 face lines);
turning planes into geometry is the next stage's job. Parsing is fast because one master
regular expression scans the whole text: a complete, well-formed face line is matched in one
step, and only unusual or broken input falls back to token-by-token reading, which is what
produces the precise "expected X, found Y" errors.
"""

from __future__ import annotations

import bisect
import gc
import math
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field

from brushwork.errors import BrushworkError, read_input
from brushwork.formats.keyvalues import NUMBER_LIMIT, RANGE_TEXT, EntityKeys

Vec3 = tuple[float, float, float]

SUPPORTED = "brushwork reads Quake standard, Valve 220 and Quake 2 brushes"


@dataclass
class MapFace:
    """One side of a brush: the plane through three points and how the texture lies on it."""

    points: tuple[Vec3, Vec3, Vec3]
    texture: str
    offset: tuple[float, float]
    rotation: float
    scale: tuple[float, float]
    uaxis: Vec3 | None = None
    vaxis: Vec3 | None = None
    q2: tuple[int, int, float] | None = None
    line: int = field(default=0, compare=False)
    column: int = field(default=0, compare=False)


@dataclass
class MapBrush:
    """A convex solid given by its faces, kept as written (validation is the geometry stage's)."""

    faces: list[MapFace]
    line: int = field(default=0, compare=False)
    column: int = field(default=0, compare=False)


@dataclass
class MapEntity:
    """An entity: its key/value pairs in file order and its brushes, if any."""

    keys: dict[str, str]
    brushes: list[MapBrush]
    line: int = field(default=0, compare=False)
    column: int = field(default=0, compare=False)

    @property
    def classname(self) -> str:
        return self.keys.get("classname", "")


@dataclass
class MapFile:
    """A whole .map file; the first entity is always worldspawn."""

    path: str
    entities: list[MapEntity]

    @property
    def worldspawn(self) -> MapEntity:
        return self.entities[0]


# --- tokenizer ----------------------------------------------------------------------------

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_NUMBER = re.compile(_NUM + r"\Z")
_SP = r"[ \t]+"
_N = rf"({_NUM})"
_POINT = rf"\({_SP}{_N}{_SP}{_N}{_SP}{_N}{_SP}\)"
# A texture name: quoted, or a bare word that is neither a lone bracket nor a comment.
_WORD = r'(?:[^\s"/]|/(?!/))+'  # a run of non-space characters that stops at a comment
_TEX = rf'(?:"([^"\r\n]*)"|((?![()\[\]{{}}](?:\s|$|//)){_WORD}))'
_FACE = (
    rf"{_POINT}{_SP}{_POINT}{_SP}{_POINT}{_SP}{_TEX}{_SP}"
    rf"(?:{_N}{_SP}{_N}"                                       # Quake: x and y offset
    rf"|\[{_SP}{_N}{_SP}{_N}{_SP}{_N}{_SP}{_N}{_SP}\]{_SP}"    # Valve: [ ux uy uz uoff ]
    rf"\[{_SP}{_N}{_SP}{_N}{_SP}{_N}{_SP}{_N}{_SP}\])"         #        [ vx vy vz voff ]
    rf"{_SP}{_N}{_SP}{_N}{_SP}{_N}"                            # rotation, x scale, y scale
    rf"(?:{_SP}{_N}{_SP}{_N}{_SP}{_N})?"                       # Quake 2: contents flags value
    r"(?=\s|$|//)"
)
# Groups of _FACE: 1-9 points, 10 quoted texture, 11 bare texture, 12-13 Quake offsets,
# 14-21 Valve axes with offsets, 22 rotation, 23-24 scale, 25-27 Quake 2 columns.

_TOKENS = (
    r"(?P<c>//[^\n]*)"                 # comment to end of line
    r'|(?P<s>"[^"\r\n]*")'             # quoted string on one line
    r'|(?P<u>"[^"\r\n]*)'              # quote never closed on its line
    rf'|(?P<w>{_WORD})'                # any other run of non-space characters
)
_MASTER = re.compile(rf"(?P<f>{_FACE})|{_TOKENS}")
_PLAIN = re.compile(_TOKENS)

_EOF = ("e", "", -1)


class _Parser:
    """Reads one file's text; `it` is the current token iterator, replaced after slow faces."""

    def __init__(self, text: str, path: str) -> None:
        self.text = text
        self.path = path
        self._newlines: list[int] | None = None

    # positions -------------------------------------------------------------------------
    def where(self, offset: int) -> tuple[int, int]:
        """1-based line and column of a character offset, found by bisection."""
        if self._newlines is None:
            self._newlines = [m.start() for m in re.finditer("\n", self.text)]
        if offset < 0:
            offset = len(self.text)
        index = bisect.bisect_left(self._newlines, offset)
        start = self._newlines[index - 1] + 1 if index else 0
        return index + 1, offset - start + 1

    def error(self, message: str, offset: int) -> BrushworkError:
        line, column = self.where(offset)
        return BrushworkError(message, self.path, line, column)

    @staticmethod
    def show(kind: str, text: str) -> str:
        if kind == "e":
            return "end of file"
        if len(text) > 40:
            text = text[:37] + "..."
        return f"'{text}'"

    # tokens ----------------------------------------------------------------------------
    def tokens(self, pattern: re.Pattern[str], pos: int) -> Iterator[tuple[str, object, int]]:
        """(kind, match-or-text, offset) for every token from `pos`, comments left out."""
        for m in pattern.finditer(self.text, pos):
            kind = m.lastgroup
            if kind == "c":
                continue
            if kind == "f":
                yield "f", m, m.start()
            elif kind == "u":
                raise self.error("unterminated quoted string: a string must close on the "
                                 "line it opens", m.start())
            else:
                yield kind, m.group(), m.start()  # type: ignore[misc]

    # grammar ---------------------------------------------------------------------------
    def parse(self) -> MapFile:
        text = self.text
        start = 1 if text.startswith("\ufeff") else 3 if text.startswith("\xef\xbb\xbf") else 0
        self.it = self.tokens(_MASTER, start)
        entities: list[MapEntity] = []
        while True:
            kind, tok, pos = next(self.it, _EOF)
            if kind == "e":
                break
            if kind == "w" and tok == "{":
                entities.append(self.entity(pos))
            else:
                found = self.describe(kind, tok)
                raise self.error(f"expected '{{' to open an entity, found {found}", pos)
        if not entities:
            raise BrushworkError("the file holds no entities: expected a worldspawn entity "
                                 "first", self.path, 1, 1)
        first = entities[0]
        if first.classname != "worldspawn":
            name = first.classname
            found = f"classname '{name}'" if name else "no classname"
            raise BrushworkError(f"the first entity must be worldspawn, found {found}",
                                 self.path, first.line, first.column)
        return MapFile(self.path, entities)

    def entity(self, open_pos: int) -> MapEntity:
        line, column = self.where(open_pos)
        keys = EntityKeys(path=self.path)
        positions = keys.positions
        brushes: list[MapBrush] = []
        while True:
            kind, tok, pos = next(self.it, _EOF)
            if kind == "s":
                vkind, value, vpos = next(self.it, _EOF)
                if vkind != "s":
                    raise self.error(f"expected a quoted value after the key {tok}, found "
                                     f"{self.describe(vkind, value)}", vpos)
                key = tok[1:-1]  # type: ignore[index]
                keys[key] = value[1:-1]  # type: ignore[index]
                vline, vcolumn = self.where(vpos)
                positions[key] = (vline, vcolumn + 1)  # the value's first character
            elif kind == "w" and tok == "{":
                brushes.append(self.brush(pos))
            elif kind == "w" and tok == "}":
                return MapEntity(keys, brushes, line, column)
            elif kind == "e":
                raise self.error(f"unexpected end of file inside an entity (opened at line "
                                 f"{line})", pos)
            else:
                raise self.error("expected a quoted key, '{' to open a brush or '}' to close "
                                 f"the entity, found {self.describe(kind, tok)}", pos)

    def describe(self, kind: str, tok: object) -> str:
        if kind == "f":
            return "a face"
        return self.show(kind, tok)  # type: ignore[arg-type]

    def brush(self, open_pos: int) -> MapBrush:
        line, column = self.where(open_pos)
        faces: list[MapFace] = []
        where = self.where
        while True:
            kind, tok, pos = next(self.it, _EOF)
            if kind == "f":
                g = tok.groups()[1:]  # type: ignore[attr-defined]  # group 0 is the whole face
                fl, fc = where(pos)
                texture = g[9] if g[9] is not None else g[10]
                if g[11] is not None:
                    offset = (float(g[11]), float(g[12]))
                    uaxis = vaxis = None
                else:
                    uaxis = (float(g[13]), float(g[14]), float(g[15]))
                    vaxis = (float(g[17]), float(g[18]), float(g[19]))
                    offset = (float(g[16]), float(g[20]))
                q2 = None
                if g[24] is not None:
                    try:
                        q2 = (int(g[24]), int(g[25]), float(g[26]))
                    except ValueError:  # not whole numbers: let the careful reader say so
                        faces.append(self.slow_face(pos))
                        continue
                c = tuple(map(float, g[0:9]))
                rotation, scale = float(g[21]), (float(g[22]), float(g[23]))
                numbers = c + offset + scale + (rotation, *(uaxis or ()), *(vaxis or ()),
                                                *(q2[2:] if q2 else ()))
                if (max(numbers) > NUMBER_LIMIT or min(numbers) < -NUMBER_LIMIT
                        or (q2 and not (abs(q2[0]) < 2 ** 31 and abs(q2[1]) < 2 ** 31))):
                    faces.append(self.slow_face(pos))  # it names the number out of range
                    continue
                faces.append(MapFace(
                    (c[0:3], c[3:6], c[6:9]),  # type: ignore[arg-type]
                    texture, offset, rotation, scale, uaxis, vaxis, q2, fl, fc))
            elif kind == "w" and tok == "}":
                return MapBrush(faces, line, column)
            elif kind == "w" and tok == "(":
                faces.append(self.slow_face(pos))
            elif kind == "e":
                raise self.error(f"unexpected end of file inside a brush (opened at line "
                                 f"{line})", pos)
            elif kind == "w" and not faces and re.fullmatch(r"[A-Za-z_]\w*", tok):  # type: ignore[arg-type]
                raise self.error(f"{tok} is not supported: {SUPPORTED}", pos)
            else:
                hint = ""
                if kind == "w" and faces and _NUMBER.match(tok):  # type: ignore[arg-type]
                    hint = (" (an extra column after a face? Quake 2 faces end with exactly "
                            "three: contents flags value)")
                raise self.error("expected '(' to start a face or '}' to close the brush, "
                                 f"found {self.describe(kind, tok)}{hint}", pos)

    # token-by-token face reading, for the lines the fast pattern did not take -------------
    def slow_face(self, start: int) -> MapFace:
        """Read a face one token at a time from `start`; errors name the exact token."""
        line, column = self.where(start)
        it = self.tokens(_PLAIN, start + 1)
        last_end = start + 1

        def take(what: str, context: str = "") -> tuple[str, str, int]:
            nonlocal last_end
            kind, tok, pos = next(it, _EOF)
            if kind == "e":
                raise self.error(f"unexpected end of file inside a face (started at line "
                                 f"{line}), expected {what}", pos)
            last_end = pos + len(tok)  # type: ignore[arg-type]
            return kind, tok, pos  # type: ignore[return-value]

        def number(what: str, taken: tuple[str, str, int] | None = None) -> float:
            kind, tok, pos = taken or take(f"a number for {what}")
            if kind != "w" or not _NUMBER.match(tok):
                raise self.error(f"expected a number for {what}, found {self.show(kind, tok)}",
                                 pos)
            value = float(tok)
            if not -NUMBER_LIMIT <= value <= NUMBER_LIMIT:
                raise self.error(f"{what} is {self.show(kind, tok)}, outside the range a level "
                                 f"can hold ({RANGE_TEXT})", pos)
            return value

        def whole(what: str) -> int:
            kind, tok, pos = take(f"a whole number for {what}")
            if (kind != "w" or not _NUMBER.match(tok) or not math.isfinite(float(tok))
                    or float(tok) != int(float(tok))):
                raise self.error(f"expected a whole number for {what}, found "
                                 f"{self.show(kind, tok)}", pos)
            if not abs(float(tok)) < 2 ** 31:
                raise self.error(f"{what} is {self.show(kind, tok)}, more than 32 bits hold",
                                 pos)
            return int(float(tok)) if not re.fullmatch(r"[-+]?\d+", tok) else int(tok)

        def symbol(sym: str, what: str) -> None:
            kind, tok, pos = take(f"'{sym}' {what}")
            if kind != "w" or tok != sym:
                raise self.error(f"expected '{sym}' {what}, found {self.show(kind, tok)}", pos)

        ordinals = ("first", "second", "third")
        points = []
        for i, nth in enumerate(ordinals):
            if i:
                symbol("(", f"to open the {nth} point")
            x = number(f"the x coordinate of the {nth} point")
            y = number(f"the y coordinate of the {nth} point")
            z = number(f"the z coordinate of the {nth} point")
            symbol(")", "after the third coordinate")
            points.append((x, y, z))
        kind, tok, pos = take("a texture name")
        if kind == "s":
            texture = tok[1:-1]
        elif tok in ("(", ")", "[", "]", "{", "}"):
            raise self.error(f"expected a texture name, found {self.show(kind, tok)}", pos)
        else:
            texture = tok
        kind, tok, pos = take("the x offset or '[' of a Valve 220 u axis")
        uaxis = vaxis = None
        if kind == "w" and tok == "[":
            axes = []
            for axis in ("u", "v"):
                if axis == "v":
                    symbol("[", "to open the v axis")
                ax = number(f"the x of the {axis} axis")
                ay = number(f"the y of the {axis} axis")
                az = number(f"the z of the {axis} axis")
                off = number(f"the {axis} offset")
                symbol("]", f"after the {axis} offset")
                axes.append(((ax, ay, az), off))
            (uaxis, uoff), (vaxis, voff) = axes
            offset = (uoff, voff)
        else:
            if kind != "w" or not _NUMBER.match(tok):
                raise self.error("expected a number for the x offset (or '[' for a Valve 220 "
                                 f"axis), found {self.show(kind, tok)}", pos)
            offset = (number("the x offset", (kind, tok, pos)), number("the y offset"))
        rotation = number("the rotation")
        scale = (number("the x scale"), number("the y scale"))
        q2 = None
        # Quake 2 columns follow on the same line only; anything else is the next token's.
        peek = _PLAIN.search(self.text, last_end)
        resume = last_end
        if (peek is not None and peek.lastgroup == "w" and _NUMBER.match(peek.group())
                and "\n" not in self.text[last_end:peek.start()]):
            contents = whole("the Quake 2 contents")
            flags = whole("the Quake 2 flags")
            value = number("the Quake 2 value")
            q2 = (contents, flags, value)
            resume = last_end
        self.it = self.tokens(_MASTER, resume)
        return MapFace((points[0], points[1], points[2]), texture, offset, rotation, scale,
                       uaxis, vaxis, q2, line, column)


def parse_map(text: str, path: str = "<string>") -> MapFile:
    """Parse .map text; every problem raises BrushworkError with its line and column."""
    # The parse makes tens of thousands of small objects and no cycles: the cycle collector
    # would only slow it down, so it pauses while the parse runs.
    if "\r" in text:  # CR LF and old Mac CR-only line ends read as LF (columns stay the same)
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    collecting = gc.isenabled()
    gc.disable()
    try:
        return _Parser(text, path).parse()
    finally:
        if collecting:
            gc.enable()


def read_map(path: str | os.PathLike[str]) -> MapFile:
    """Read a .map file as latin-1, since editors write names and messages in any 8-bit set."""
    name = os.fspath(path)
    return parse_map(read_input(name, "map").decode("latin-1"), name)


# --- writer -------------------------------------------------------------------------------

def _num(value: float) -> str:
    """Shortest text that reads back as the same float; whole numbers without a point."""
    if value == int(value) and abs(value) < 1e15:
        return str(int(value))
    return repr(float(value))


def _quoted(text: str, what: str, path: str) -> str:
    if '"' in text or "\n" in text or "\r" in text:
        raise BrushworkError(f"cannot write {what} {text!r}: it holds a quote or a line break",
                             path)
    return f'"{text}"'


def _texture(name: str, path: str) -> str:
    plain = (name and not re.search(r'[\s"]', name) and not name.startswith("//")
             and name not in ("(", ")", "[", "]", "{", "}"))
    return name if plain else _quoted(name, "the texture name", path)


def _face_line(face: MapFace, path: str) -> str:
    pts = " ".join(f"( {_num(p[0])} {_num(p[1])} {_num(p[2])} )" for p in face.points)
    parts = [pts, _texture(face.texture, path)]
    if face.uaxis is not None:
        u, v = face.uaxis, face.vaxis or (0.0, 0.0, 0.0)
        parts.append(f"[ {_num(u[0])} {_num(u[1])} {_num(u[2])} {_num(face.offset[0])} ]")
        parts.append(f"[ {_num(v[0])} {_num(v[1])} {_num(v[2])} {_num(face.offset[1])} ]")
    else:
        parts.append(f"{_num(face.offset[0])} {_num(face.offset[1])}")
    parts.append(f"{_num(face.rotation)} {_num(face.scale[0])} {_num(face.scale[1])}")
    if face.q2 is not None:
        parts.append(f"{int(face.q2[0])} {int(face.q2[1])} {_num(face.q2[2])}")
    return " ".join(parts)


def write_map(mapfile: MapFile) -> str:
    """The map as .map text that parse_map reads back to equal data (line/column aside)."""
    path = mapfile.path
    out: list[str] = []
    for number, entity in enumerate(mapfile.entities):
        out.append(f"// entity {number}")
        out.append("{")
        for key, value in entity.keys.items():
            out.append(f"{_quoted(key, 'the key', path)} {_quoted(value, 'the value', path)}")
        for b, brush in enumerate(entity.brushes):
            out.append(f"// brush {b}")
            out.append("{")
            out.extend(_face_line(face, path) for face in brush.faces)
            out.append("}")
        out.append("}")
    return "\n".join(out) + "\n"
