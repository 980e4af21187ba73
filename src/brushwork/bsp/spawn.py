"""Entities that Quake's stock game code refuses at spawn, found before the entity lump is written.

id's QuakeC calls `objerror` from a few spawn functions when a key the entity cannot work
without is missing (a path_corner without a `targetname`, a trigger_teleport without a
`target`, ...). `objerror` prints the entity, frees it and, in id's own engine and the
engines that kept its code, then stops the server with "Program error": the level does not
load. FitzQuake and Quakespasm made it non-fatal, but the entity is deleted there too. So
with the stock game code such an entity never exists in the running level in any engine,
and writing it only risks the level: the bsp stage leaves it out and says where it was.
A mod whose game code gives these entities a meaning keeps them with `-keepspawnerrors`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

from brushwork.formats.mapfile import MapEntity, MapFile
from brushwork.progress import Reporter

# ED_LoadFromFile frees, before any spawn function runs, an entity whose spawnflags rule it
# out of the current game: not in easy (256), medium (512), hard (1024), deathmatch (2048).
_NEVER_SPAWNED = 256 | 512 | 1024 | 2048
_NOTOUCH = 1  # trigger_multiple's SPAWNFLAG_NOTOUCH
_LEADING_NUMBER = re.compile(r"\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def _float(keys: dict[str, str], key: str) -> float:
    """A float field as the engine reads it (C's atof: the leading number, else 0)."""
    m = _LEADING_NUMBER.match(keys.get(key, ""))
    return float(m.group()) if m else 0.0


def _lacks(key: str) -> Callable[[dict[str, str]], bool]:
    """QuakeC's `!self.key` on a string field: true when the key is absent or empty."""
    return lambda keys: not keys.get(key)


@dataclass(frozen=True)
class SpawnError:
    classnames: tuple[str, ...]
    fails: Callable[[dict[str, str]], bool]
    problem: str           # what the entity lacks, as the warning says it
    objerror: str          # the spawn function and its message in id's QuakeC


# Every objerror that id's QuakeC raises while an entity spawns, from the keys alone.
SPAWN_ERRORS: tuple[SpawnError, ...] = (
    SpawnError(("path_corner",), _lacks("targetname"), "has no targetname",
               'movetarget_f: "monster_movetarget: no targetname"'),
    SpawnError(("info_teleport_destination",), _lacks("targetname"), "has no targetname",
               'info_teleport_destination: "no targetname"'),
    SpawnError(("trigger_teleport",), _lacks("target"), "has no target",
               'trigger_teleport: "no target"'),
    SpawnError(("trigger_changelevel",), _lacks("map"), "has no map",
               'trigger_changelevel: "chagnelevel trigger doesn\'t have map"'),
    SpawnError(("func_train", "misc_teleporttrain"), _lacks("target"), "has no target",
               '"func_train without a target"'),
    SpawnError(("item_sigil",), lambda k: int(_float(k, "spawnflags")) == 0,
               "has no spawnflags (the episode of its rune)", 'item_sigil: "no spawnflags"'),
    SpawnError(("trigger_multiple", "trigger_once", "trigger_secret"),
               lambda k: _float(k, "health") != 0 and int(_float(k, "spawnflags")) & _NOTOUCH,
               "has both a health and the notouch spawnflag",
               'trigger_multiple: "health and notouch don\'t make sense"'),
)
_BY_CLASS = {name: rule for rule in SPAWN_ERRORS for name in rule.classnames}


def spawn_error(ent: MapEntity) -> SpawnError | None:
    """The objerror the stock game code raises when this entity spawns, if any.

    Names are matched as the engine does, exactly (it finds spawn functions and fields by
    case-sensitive name)."""
    rule = _BY_CLASS.get(ent.keys.get("classname", ""))
    if rule is None or int(_float(ent.keys, "spawnflags")) & _NEVER_SPAWNED == _NEVER_SPAWNED:
        return None
    return rule if rule.fails(ent.keys) else None


def describe(ent: MapEntity) -> str:
    """`path_corner at (x y z)`, or for a brush entity without an origin, its brush count."""
    origin = ent.keys.get("origin", "").split()
    if len(origin) == 3:
        return f"{ent.classname} at ({' '.join(origin)})"
    if ent.brushes:
        n = len(ent.brushes)
        return f"{ent.classname} ({n} brush{'' if n == 1 else 'es'})"
    return ent.classname


def leave_out_spawn_errors(mapfile: MapFile, reporter: Reporter, keep: bool = False) -> MapFile:
    """The map without the entities the stock game code deletes at spawn, each one warned
    about at its line; with `keep` they stay in and only the warnings remain."""
    kept = []
    for ent in mapfile.entities:
        rule = spawn_error(ent) if kept else None  # worldspawn is never one
        if rule is None:
            kept.append(ent)
            continue
        fate = ("kept as asked (-keepspawnerrors)" if keep else
                "left out of the entity lump (-keepspawnerrors keeps it)")
        where = f"{mapfile.path}:{ent.line}: " if ent.line else ""
        reporter.warning(f"{where}{describe(ent)} {rule.problem}; the game code deletes it at "
                         f"spawn ({rule.objerror}), and id's own engine then stops the level; "
                         f"{fate}")
        if keep:
            kept.append(ent)
    if len(kept) == len(mapfile.entities):
        return mapfile
    return MapFile(path=mapfile.path, entities=kept)
