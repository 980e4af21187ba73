"""Numbers in entity keys (`origin`, `angle`, `light`, `_color`, ...): one reader for every tool.

Editors and hand edits leave all sorts of text in key values. A value a tool reads as numbers
must be numbers, finite and within NUMBER_LIMIT, or the tool stops with an error that points
at the value: in a .map at its line and column, in a compiled level's entities lump at the
entity's number. An empty value counts as a key left unset.

NUMBER_LIMIT is 2^20: past it a float32 coordinate (the BSP format's) steps by more than an
eighth of a unit, and no angle, light level, colour or scale that a level means needs more;
a bound also keeps a value like 1e300 from turning into infinities and NaNs downstream.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

from brushwork.errors import BrushworkError

NUMBER_LIMIT = float(1 << 20)
RANGE_TEXT = f"-{1 << 20} to {1 << 20}"

# the number syntax of .map files: no nan, inf, hex or digit separators as Python allows
NUMBER_TEXT = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\Z")

_WORDS = {1: "a number", 2: "two numbers", 3: "three numbers", 4: "four numbers"}


class EntityKeys(dict):
    """An entity's keys and values, knowing where it was written so errors can point there.

    `path` is the file; `positions` maps a key to the (line, column) of its value's first
    character (a .map); `entity` is the entity's number (a BSP's lump, which has no lines).
    """

    def __init__(self, pairs=(), path: str | None = None, entity: int | None = None,
                 positions: dict[str, tuple[int, int]] | None = None) -> None:
        super().__init__(pairs)
        self.path = path
        self.entity = entity
        self.positions = positions if positions is not None else {}

    def error(self, key: str, message: str, offset: int = 0) -> BrushworkError:
        """An error about `key`'s value, at `offset` characters into it when known."""
        pos = self.positions.get(key)
        if pos is not None:
            return BrushworkError(message, self.path, pos[0], pos[1] + offset)
        if self.entity is not None:
            message = f"entity {self.entity}: {message}"
        return BrushworkError(message, self.path)


def _error(keys: Mapping[str, str], key: str, message: str, offset: int,
           path: str | None) -> BrushworkError:
    if isinstance(keys, EntityKeys):
        err = keys.error(key, message, offset)
        if err.path is None and path is not None:
            err.path = path
        return err
    return BrushworkError(message, path)


def key_numbers(keys: Mapping[str, str], key: str, count: int | None = None, *,
                path: str | None = None, limit: float = NUMBER_LIMIT,
                broadcast: bool = False) -> tuple[float, ...] | None:
    """The numbers of `key`'s value, or None when the key is absent or empty.

    `count` numbers exactly (any number of at least one when None; with `broadcast`, one
    number stands for `count` equal ones). Anything else is a BrushworkError at the value.
    """
    text = keys.get(key)
    if text is None or not text.strip():
        return None
    want = _WORDS.get(count or 1, f"{count} numbers") if count else "numbers"
    values: list[float] = []
    for m in re.finditer(r"\S+", text):
        tok = m.group()
        if not NUMBER_TEXT.match(tok):
            raise _error(keys, key, f"the key '{key}' needs {want}, found '{_show(text)}' "
                         f"('{_show(tok)}' is not a number)", m.start(), path)
        value = float(tok)
        if not (math.isfinite(value) and -limit <= value <= limit):
            raise _error(keys, key, f"the key '{key}' holds {_show(tok)}, outside the range "
                         f"a level can hold (-{limit:.16g} to {limit:.16g})", m.start(), path)
        values.append(value)
    if count is not None and len(values) != count:
        if broadcast and len(values) == 1:
            return tuple(values * count)
        raise _error(keys, key, f"the key '{key}' needs {want}, found {len(values)} "
                     f"('{_show(text)}')", 0, path)
    return tuple(values)


def key_number(keys: Mapping[str, str], key: str, default: float, *,
               path: str | None = None, limit: float = NUMBER_LIMIT) -> float:
    """`key` as one number (the first, as Quake's atof reads "300 0 0"), or `default`."""
    values = key_numbers(keys, key, None, path=path, limit=limit)
    return values[0] if values else default


def key_vector(keys: Mapping[str, str], key: str, *, path: str | None = None,
               limit: float = NUMBER_LIMIT) -> tuple[float, float, float] | None:
    """`key` as three numbers (an origin, angles, a colour), or None when unset."""
    return key_numbers(keys, key, 3, path=path, limit=limit)  # type: ignore[return-value]


def _show(text: str) -> str:
    return text if len(text) <= 40 else text[:37] + "..."
