"""Writes the example level that brushwork ships: examples/example.map and its textures.

Three rooms joined by corridors: a hall with a sky window where the player starts, a room
with a pool of water, and a room lit by a glowing panel (see example.rad) with a pillar that
is a sub-model (func_wall). The textures are drawn here, in the Quake palette.

    python examples/make_example.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

from brushwork.formats.mapbuild import WALL, box, entity
from brushwork.formats.miptex import MipTexture, make_mips
from brushwork.formats.wad import write_wad


def room(x0, y0, z0, x1, y1, z1, holes=(), wall="brick", floor="floor", ceiling="ceiling",
         sky_hole=None, floor_hole=None) -> list[str]:
    """A hollow box; `holes` are (side, a0, a1, h) doorways: side in '+x','-x','+y','-y',
    a0..a1 along the wall, h high from the floor. `floor_hole` (x0, y0, x1, y1) leaves an
    opening in the floor."""
    if floor_hole is None:
        out = [box(x0 - WALL, y0 - WALL, z0 - WALL, x1 + WALL, y1 + WALL, z0, floor)]
    else:
        hx0, hy0, hx1, hy1 = floor_hole
        fz = z0 - WALL
        out = [box(x0 - WALL, y0 - WALL, fz, hx0, y1 + WALL, z0, floor),
               box(hx1, y0 - WALL, fz, x1 + WALL, y1 + WALL, z0, floor),
               box(hx0, y0 - WALL, fz, hx1, hy0, z0, floor),
               box(hx0, hy1, fz, hx1, y1 + WALL, z0, floor)]
    if sky_hole is None:
        out.append(box(x0 - WALL, y0 - WALL, z1, x1 + WALL, y1 + WALL, z1 + WALL, ceiling))
    else:
        sx0, sy0, sx1, sy1 = sky_hole
        top = z1 + WALL
        out += [box(x0 - WALL, y0 - WALL, z1, sx0, y1 + WALL, top, ceiling),
                box(sx1, y0 - WALL, z1, x1 + WALL, y1 + WALL, top, ceiling),
                box(sx0, y0 - WALL, z1, sx1, sy0, top, ceiling),
                box(sx0, sy1, z1, sx1, y1 + WALL, top, ceiling),
                # the sky above the window
                box(sx0 - WALL, sy0 - WALL, top + 64, sx1 + WALL, sy1 + WALL, top + 80, "sky1"),
                box(sx0 - WALL, sy0 - WALL, top, sx0, sy1 + WALL, top + 64, "sky1"),
                box(sx1, sy0 - WALL, top, sx1 + WALL, sy1 + WALL, top + 64, "sky1"),
                box(sx0, sy0 - WALL, top, sx1, sy0, top + 64, "sky1"),
                box(sx0, sy1, top, sx1, sy1 + WALL, top + 64, "sky1")]
    walls = {
        "+x": (x1, x1 + WALL, y0 - WALL, y1 + WALL, "y"),
        "-x": (x0 - WALL, x0, y0 - WALL, y1 + WALL, "y"),
        "+y": (x0, x1, y1, y1 + WALL, "x"),
        "-y": (x0, x1, y0 - WALL, y0, "x"),
    }
    for side, (ax0, ax1, ay0, ay1, along) in walls.items():
        cuts = [h for h in holes if h[0] == side]
        if not cuts:
            out.append(box(ax0, ay0, z0, ax1, ay1, z1, wall))
            continue
        _, a0, a1, h = cuts[0]
        if along == "y":
            out += [box(ax0, ay0, z0, ax1, a0, z1, wall), box(ax0, a1, z0, ax1, ay1, z1, wall),
                    box(ax0, a0, z0 + h, ax1, a1, z1, wall)]
        else:
            out += [box(ax0, ay0, z0, a0, ay1, z1, wall), box(a1, ay0, z0, ax1, ay1, z1, wall),
                    box(a0, ay0, z0 + h, a1, ay1, z1, wall)]
    return out


def corridor_x(x0, x1, y0, y1, z0, z1) -> list[str]:
    """A corridor along x, open at both ends."""
    return [box(x0, y0 - WALL, z0 - WALL, x1, y1 + WALL, z0, "floor"),
            box(x0, y0 - WALL, z1, x1, y1 + WALL, z1 + WALL, "ceiling"),
            box(x0, y0 - WALL, z0, x1, y0, z1, "metal"),
            box(x0, y1, z0, x1, y1 + WALL, z1, "metal")]


def corridor_y(x0, x1, y0, y1, z0, z1) -> list[str]:
    return [box(x0 - WALL, y0, z0 - WALL, x1 + WALL, y1, z0, "floor"),
            box(x0 - WALL, y0, z1, x1 + WALL, y1, z1 + WALL, "ceiling"),
            box(x0 - WALL, y0, z0, x0, y1, z1, "metal"),
            box(x1, y0, z0, x1 + WALL, y1, z1, "metal")]


def build_map() -> str:
    world: list[str] = []
    # hall: the player starts here, under a sky window
    world += room(0, 0, 0, 512, 512, 256, holes=[("+x", 192, 320, 128)],
                  sky_hole=(192, 192, 320, 320))
    world += corridor_x(512 + WALL, 768 - WALL, 192, 320, 0, 128)
    # pool room: water in a sunken basin
    world += room(768, 0, 0, 1280, 512, 256, holes=[("-x", 192, 320, 128),
                                                    ("+y", 960, 1088, 128)],
                  floor_hole=(912, 144, 1136, 368))
    # the basin under the hole, and the water that fills it
    world += [box(896, 128, -80, 1152, 384, -64, "floor"),
              box(896, 128, -64, 912, 384, -16, "brick"),
              box(1136, 128, -64, 1152, 384, -16, "brick"),
              box(912, 128, -64, 1136, 144, -16, "brick"),
              box(912, 368, -64, 1136, 384, -16, "brick"),
              box(912, 144, -64, 1136, 368, -8, "*water1")]
    world += corridor_y(960, 1088, 512 + WALL, 768 - WALL, 0, 128)
    # glow room: lit only by its panel and what bounces
    world += room(768, 768, 0, 1280, 1280, 192, holes=[("-y", 960, 1088, 128)])
    world += [box(992, 1264, 96, 1056, 1280, 160, "light1")]  # the glowing panel
    ents = [entity({"classname": "worldspawn", "message": "brushwork example",
                    "wad": "example.wad", "_sunlight": "200",
                    "_sunlight_mangle": "30 -60 0", "light": "8"}, world)]
    ents.append(entity({"classname": "info_player_start", "origin": "128 256 24",
                        "angle": "0"}))
    lights = [(128, 96, 200, 350), (128, 416, 200, 350), (416, 256, 200, 300),
              (640, 256, 100, 250), (896, 96, 200, 350), (1152, 416, 200, 350),
              (1024, 256, 180, 300)]
    for x, y, z, level in lights:
        ents.append(entity({"classname": "light", "origin": f"{x} {y} {z}",
                            "light": str(level)}))
    ents.append(entity({"classname": "light", "origin": "1024 640 100", "light": "120",
                        "_color": "1 0.8 0.6"}))
    # a pillar in the glow room, as a sub-model
    ents.append(entity({"classname": "func_wall"},
                       [box(896, 960, 0, 960, 1024, 192, "metal")]))
    ents.append(entity({"classname": "item_health", "origin": "1152 1152 0"}))
    return "// brushwork example level: written by examples/make_example.py\n" + "".join(ents)


def _pattern(width, height, fn) -> bytes:
    return bytes(int(fn(x, y)) & 255 for y in range(height) for x in range(width))


def build_textures() -> list[MipTexture]:
    rng = np.random.default_rng(7)
    noise = rng.integers(0, 3, size=(256, 256))

    def tex(name, w, h, fn):
        return MipTexture(name=name, width=w, height=h, mips=make_mips(w, h, _pattern(w, h, fn)))

    def brick(x, y):
        row = y // 16
        off = 16 if row % 2 else 0
        mortar = y % 16 in (0, 1) or (x + off) % 32 in (0, 1)
        return 4 + noise[y, x] if mortar else 18 + (row * 3 + (x + off) // 32) % 4 + noise[y, x]

    def floor(x, y):
        return (36 if ((x // 32) + (y // 32)) % 2 else 40) + noise[y, x]

    def ceiling(x, y):
        return 8 + noise[y, x] + (2 if (x % 64 < 2 or y % 64 < 2) else 0)

    def metal(x, y):
        rivet = x % 32 in (3, 4) and y % 32 in (3, 4)
        return 202 if rivet else 44 + noise[y, x] + (x // 16) % 2

    def water(x, y):
        return 210 + (x + y) // 16 % 3 + noise[y, x]

    def sky(x, y):
        if x < 128:  # the back layer: stars on blue
            return 254 if noise[y, x] == 2 and (x * 7 + y * 13) % 17 == 0 else 208 + y // 32
        return 0 if (x // 16 + y // 16) % 3 else 6  # the front layer: clouds (0 = see-through)

    def panel(x, y):
        return 254 if 4 <= x < 60 and 4 <= y < 60 else 12

    return [tex("brick", 64, 64, brick), tex("floor", 64, 64, floor),
            tex("ceiling", 64, 64, ceiling), tex("metal", 64, 64, metal),
            tex("*water1", 64, 64, water), tex("sky1", 256, 128, sky),
            tex("light1", 64, 64, panel)]


def main() -> None:
    (HERE / "example.map").write_text(build_map(), encoding="ascii")
    write_wad(HERE / "example.wad", build_textures())
    (HERE / "example.rad").write_text(
        "// glowing textures of the example level: name red green blue intensity\n"
        "light1 255 240 200 600\n", encoding="ascii")
    print("wrote", HERE / "example.map", HERE / "example.wad", HERE / "example.rad")


if __name__ == "__main__":
    main()
