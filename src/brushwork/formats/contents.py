"""Contents of space, and how Quake tools read them from texture names."""

from __future__ import annotations

# Leaf contents as Quake engines store them.
EMPTY = -1
SOLID = -2
WATER = -3
SLIME = -4
LAVA = -5
SKY = -6

CONTENTS_NAMES = {EMPTY: "empty", SOLID: "solid", WATER: "water", SLIME: "slime",
                  LAVA: "lava", SKY: "sky"}

# Which of two contents wins where brushes overlap: solid beats sky beats liquids.
PRIORITY = {EMPTY: 0, WATER: 1, SLIME: 2, LAVA: 3, SKY: 4, SOLID: 5}

# Texture flag kept in texinfo.flags: the face is not lit and not subdivided.
TEX_SPECIAL = 1


def texture_kind(name: str) -> str:
    """What a texture name means to the compiler.

    Returns one of: 'water', 'slime', 'lava', 'sky', 'clip', 'skip', 'trigger', 'hint',
    'origin', 'solid'. Names are matched without regard to case, as the Quake tools do.
    """
    low = name.lower()
    if low.startswith("*"):
        if "slime" in low:
            return "slime"
        if "lava" in low:
            return "lava"
        return "water"
    if low.startswith("sky"):
        return "sky"
    if low == "clip":
        return "clip"
    if low == "skip":
        return "skip"
    if low == "trigger":
        return "trigger"
    if low == "hint" or low == "hintskip":
        return "hint"
    if low == "origin":
        return "origin"
    return "solid"


KIND_CONTENTS = {"water": WATER, "slime": SLIME, "lava": LAVA, "sky": SKY, "solid": SOLID,
                 "trigger": SOLID, "skip": SOLID, "clip": SOLID, "hint": EMPTY,
                 "origin": SOLID}


def is_liquid(contents: int) -> bool:
    return contents in (WATER, SLIME, LAVA)


def is_special_texture(name: str) -> bool:
    """Sky and liquids are drawn warped or scrolled, never lit or subdivided by lightmap size."""
    return texture_kind(name) in ("water", "slime", "lava", "sky")
