"""What lights a level: light entities, suns, surface-light templates and worldspawn settings,
read with the meaning ericw-tools gives each key (its `docs/light.rst`).

`parse_lights` turns the entity list into typed records: a `Light` per point light or
spotlight (after `_deviance` copies), a `Sun` per direction of sunlight (the `_sunlight` sun,
its `_sunlight_penumbra` jitter, the `_sunlight2`/`_sunlight3` domes, `_sun` entities),
`SurfaceTemplate`s for `_surface` lights, and the worldspawn `World` settings. The kernels
take lights and suns as float tables; `light_table` and `sun_table` are the one place that
lays the records out in the kernels' columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import Bsp
from brushwork.formats.keyvalues import EntityKeys, key_number, key_numbers
from brushwork.light import kernels as K
from brushwork.progress import Reporter

SUN_SAMPLES = 64        # suns for a penumbra and (about) for a sky dome, as the reference's
DEFAULT_LIGHT = 300.0
MAX_BOUNCES = 16        # each bounce costs about what the direct light did; past a few it is spent
SURFACE_SUBDIVIDE = 128.0   # surface lights: one light per piece of a grid this many units


@dataclass
class Light:
    """One point light (a spotlight when `spot` is set); colour 0-1, `value` in light units."""

    origin: np.ndarray
    value: float = DEFAULT_LIGHT
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    atten: float = 1.0               # `wait` x worldspawn `_dist`
    anglescale: float = 0.5
    formula: int = K.F_LINEAR
    falloff: float = 0.0             # `_falloff`: distance where a linear light reaches 0
    spot: np.ndarray | None = None   # unit direction the light shines
    spot_outer: float = 0.0          # -cos(half cone angle)
    spot_inner: float = 0.0          # -cos(half soft angle)
    style: int = 0
    dirt: bool = False
    dirtscale: float = 1.0
    dirtgain: float = 1.0
    bouncescale: float = 1.0


@dataclass
class Sun:
    """Light from the sky along one direction; `toward` points from the level to the sun."""

    toward: np.ndarray
    value: float
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    anglescale: float = 0.5
    style: int = 0
    dirt: bool = False


@dataclass
class SurfaceTemplate:
    """A `_surface` light: copies of `light` over every world face with this texture."""

    texture: str
    light: Light
    offset: float = 2.0
    spotlight: bool = False
    spot_angle: float = 40.0


@dataclass
class World:
    """Worldspawn settings that apply to the whole level."""

    minlight: float = 0.0
    minlight_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    minlight_dirt: bool = False
    rangescale: float = 0.5
    scaledist: float = 1.0
    gamma: float = 1.0
    bouncescale: float = 1.0
    bounce: int | None = None
    dirt: bool = False
    dirt_mode: int = 0
    dirt_depth: float = 128.0
    dirt_scale: float = 1.0
    dirt_gain: float = 1.0
    dirt_angle: float = 88.0


@dataclass
class LevelLights:
    lights: list[Light]
    suns: list[Sun]
    templates: list[SurfaceTemplate]
    world: World
    entities_changed: bool
    dirt_used: bool = False


# Entity keys -----------------------------------------------------------------------------------
def floats(ent: dict[str, str], key: str, count: int | None = None) -> list[float] | None:
    """`key`'s numbers (at least `count`), None when unset; malformed ones stop the run
    with an error at the value (formats/keyvalues)."""
    vals = key_numbers(ent, key)
    if vals is None:
        return None
    if count is not None and len(vals) < count:
        message = f"the key '{key}' needs at least {count} numbers, found '{ent[key]}'"
        raise ent.error(key, message) if isinstance(ent, EntityKeys) else BrushworkError(message)
    return list(vals)


def _present(ent: dict[str, str], keys: str | tuple[str, ...]) -> str | None:
    """The first of `keys` the entity sets (an empty value is unset)."""
    for key in (keys,) if isinstance(keys, str) else keys:
        if ent.get(key, "").strip():
            return key
    return None


def number(ent: dict[str, str], keys: str | tuple[str, ...], default: float) -> float:
    """The first key of `keys` the entity sets, as a number, else `default`."""
    key = _present(ent, keys)
    return default if key is None else key_number(ent, key, default)


def color_of(vals) -> tuple[float, float, float]:
    """A colour from numbers 0-255, or 0-1 when every component is at most 1; as 0-1."""
    r, g, b = vals[:3]
    if not (0 <= r <= 1 and 0 <= g <= 1 and 0 <= b <= 1):
        r, g, b = r / 255.0, g / 255.0, b / 255.0
    return (max(r, 0.0), max(g, 0.0), max(b, 0.0))


def color(ent: dict[str, str], key: str) -> tuple[float, float, float] | None:
    """A colour key, as 0-1; None when unset."""
    vals = floats(ent, key, 3)
    return None if vals is None else color_of(vals)


def first_color(ent: dict[str, str], *keys: str) -> tuple[float, float, float] | None:
    key = _present(ent, keys)
    return None if key is None else color(ent, key)


def vec_from_mangle(yaw: float, pitch: float) -> np.ndarray:
    """Direction from Quake `mangle` angles (degrees; pitch 90 is straight up)."""
    y, p = math.radians(yaw), math.radians(pitch)
    return np.array([math.cos(y) * math.cos(p), math.sin(y) * math.cos(p), math.sin(p)])


def _dirt_flag(value: float, world_dirt: bool) -> bool:
    """A per-light `_dirt`: 1 on, -1 off, anything else follows worldspawn."""
    if value == 1:
        return True
    if value == -1:
        return False
    return world_dirt


# Suns --------------------------------------------------------------------------------------------
def penumbra_suns(travel: np.ndarray, value: float, col, anglescale: float, style: int,
                  dirt: bool, deviance: float, rng: np.random.Generator) -> list[Sun]:
    """One sun, or SUN_SAMPLES suns jittered in yaw and pitch by up to `deviance` degrees
    (the first exact) sharing its light, for a soft shadow edge."""
    travel = travel / np.linalg.norm(travel)
    n = SUN_SAMPLES if deviance > 0 else 1
    dev = math.radians(deviance)
    yaw = math.atan2(travel[1], travel[0])
    pitch = math.atan2(travel[2], math.hypot(travel[0], travel[1]))
    out = []
    for i in range(n):
        if i == 0:
            d = travel
        else:
            da, de = rng.uniform(-dev, dev, 2)
            a, e = yaw + da, pitch + de
            d = np.array([math.cos(a) * math.cos(e), math.sin(a) * math.cos(e), math.sin(e)])
        out.append(Sun(-d, value / n, col, anglescale, style, dirt))
    return out


def dome_travel(lower: bool = False) -> np.ndarray:
    """Directions of the sky dome's suns (where their light travels): rings of equal steps in
    elevation and yaw and one straight down (straight up for the lower dome), about
    SUN_SAMPLES in all, laid out as the reference lays them."""
    iterations = max(round(math.sqrt((SUN_SAMPLES - 1) / 4)) + 1, 2)
    esteps = iterations - 1
    asteps = esteps * 4
    estep = math.radians(90.0 / (esteps + 1))
    astep = math.radians(360.0 / asteps)
    dirs = []
    angle = 0.0
    elevation = estep * 0.5
    for _ in range(esteps):
        for _ in range(asteps):
            z = -math.sin(elevation)
            dirs.append((math.cos(angle) * math.cos(elevation),
                         math.sin(angle) * math.cos(elevation), -z if lower else z))
            angle += astep
        elevation += estep
        angle += astep / esteps
    dirs.append((0.0, 0.0, 1.0 if lower else -1.0))
    return np.array(dirs)


def dome_suns(value: float, col, anglescale: float, style: int, dirt: bool,
              lower: bool = False) -> list[Sun]:
    travel = dome_travel(lower)
    return [Sun(-t, value / len(travel), col, anglescale, style, dirt) for t in travel]


# The parser ----------------------------------------------------------------------------------
def _too_many_bounces(world: dict[str, str], bounce: int) -> BrushworkError:
    message = f"the key '_bounce' asks for {bounce} bounces; at most {MAX_BOUNCES}"
    return world.error("_bounce", message) if isinstance(world, EntityKeys) \
        else BrushworkError(message)


def parse_world(world: dict[str, str]) -> World:
    dirt = number(world, ("_dirt", "_dirty"), -1) == 1
    bounce = int(number(world, "_bounce", -1))
    if bounce > MAX_BOUNCES:
        raise _too_many_bounces(world, bounce)
    return World(
        minlight=number(world, ("light", "_minlight"), 0.0),
        minlight_color=first_color(world, "_minlight_color", "_mincolor") or (1.0, 1.0, 1.0),
        minlight_dirt=_dirt_flag(number(world, "_minlight_dirt", 0), dirt),
        rangescale=number(world, "_range", 0.5),
        scaledist=number(world, "_dist", 1.0) or 1.0,
        gamma=number(world, "_gamma", 1.0) or 1.0,
        bouncescale=number(world, "_bouncescale", 1.0),
        bounce=bounce if bounce >= 0 else None,
        dirt=dirt,
        dirt_mode=int(number(world, "_dirtmode", 0)),
        dirt_depth=number(world, "_dirtdepth", 128.0) or 128.0,
        dirt_scale=number(world, "_dirtscale", 1.0),
        dirt_gain=number(world, "_dirtgain", 1.0),
        dirt_angle=min(max(number(world, "_dirtangle", 88.0), 1.0), 90.0))


def parse_lights(ents: list[dict[str, str]], reporter: Reporter) -> LevelLights:
    """Light entities and worldspawn keys, with ericw-tools' meaning of each key."""
    worldent = ents[0] if ents and ents[0].get("classname") == "worldspawn" else {}
    world = parse_world(worldent)
    rng = np.random.default_rng(7)
    scaledist = number(worldent, "_dist", 1.0) or 1.0
    anglescale = min(max(number(worldent, ("_anglescale", "_anglesense"), 0.5), 0.0), 1.0)
    by_name: dict[str, dict[str, str]] = {}
    for ent in ents:
        if "targetname" in ent:
            by_name.setdefault(ent["targetname"], ent)
    # Switchable lights (a targetname and no style) get a style of their own from 32 up, as
    # id's light tool did; the style is written back so the game's code finds it.
    changed = False
    switch_styles: dict[str, int] = {}
    for ent in ents:
        if not ent.get("classname", "").startswith("light") or "targetname" not in ent:
            continue
        if int(number(ent, "style", 0)) != 0:
            continue
        name = ent["targetname"]
        if name not in switch_styles:
            switch_styles[name] = 32 + len(switch_styles)
        ent["style"] = str(switch_styles[name])
        changed = True
    lights: list[Light] = []
    suns: list[Sun] = []
    templates: list[SurfaceTemplate] = []
    dirt_used = world.dirt or world.minlight_dirt
    for ent in ents:
        if not ent.get("classname", "").startswith("light"):
            continue
        if number(ent, "_nostaticlight", 0) == 1:
            continue
        origin = floats(ent, "origin", 3)
        where = ent.get("origin", "?")
        if origin is None:
            reporter.warning(f"{ent.get('classname')} without an origin ignored")
            continue
        lv = floats(ent, _present(ent, ("light", "_light")) or "light")
        col = color(ent, "_color")
        value = DEFAULT_LIGHT
        if lv:
            if len(lv) >= 4:       # Half-Life form: "r g b intensity"
                col = col or color_of(lv)
                value = lv[3]
            else:
                value = lv[0]
        col = col or (1.0, 1.0, 1.0)
        style = int(number(ent, "style", 0))
        if not 0 <= style <= 254:
            reporter.warning(f"light at {where}: style {style} out of range")
            style = 0
        own_scale = number(ent, ("_anglescale", "_anglesense"), -1.0)
        lscale = own_scale if 0.0 <= own_scale <= 1.0 else anglescale
        dirt_key = number(ent, "_dirt", 0)
        ldirt = _dirt_flag(dirt_key, world.dirt)
        dirt_used |= dirt_key == 1
        spot = None
        if "target" in ent and ent["target"] in by_name:
            tgt = floats(by_name[ent["target"]], "origin", 3)
            if tgt is not None:
                spot = np.array(tgt[:3]) - np.array(origin[:3])
        elif "mangle" in ent:
            m = floats(ent, "mangle", 2)
            if m is not None:
                spot = vec_from_mangle(m[0], m[1])
        if spot is not None and not np.linalg.norm(spot) > 0:
            spot = None
        if number(ent, "_sun", 0) == 1:
            if value > 0:
                travel = spot if spot is not None else -np.array(origin[:3])
                if not np.linalg.norm(travel) > 0:
                    travel = np.array([0.0, 0.0, -1.0])
                suns += penumbra_suns(travel, value, col, lscale, style,
                                      _dirt_flag(dirt_key, world.dirt),
                                      number(ent, ("_deviance", "deviance"), 0.0), rng)
            continue
        if number(ent, "_sunlight2", 0) == 1 or number(ent, "_sunlight3", 0) == 1:
            if value > 0:
                suns += dome_suns(value, col, lscale, style, ldirt,
                                  lower=number(ent, "_sunlight2", 0) != 1)
            continue
        if value == 0:
            continue
        wait = number(ent, "wait", 1.0)
        if wait <= 0:
            wait = 1.0
        formula = int(number(ent, "delay", 0))
        if formula not in (0, 1, 2, 3, 4, 5):
            reporter.warning(f"light at {where}: unknown delay {formula}; it gives no light")
            continue
        falloff = number(ent, "_falloff", 0.0)
        if falloff > 0 and formula != K.F_LINEAR:
            reporter.warning(f"light at {where}: _falloff works on linear (delay 0) lights "
                             f"only; ignored")
            falloff = 0.0
        light = Light(origin=np.array(origin[:3], float), value=value, color=col,
                      atten=wait * scaledist, anglescale=lscale, formula=formula,
                      falloff=max(falloff, 0.0), style=style, dirt=ldirt,
                      dirtscale=number(ent, "_dirtscale", 0.0) or world.dirt_scale,
                      dirtgain=number(ent, "_dirtgain", 0.0) or world.dirt_gain,
                      bouncescale=number(ent, "_bouncescale", 1.0))
        if spot is not None:
            angle = number(ent, "angle", 40.0)
            if angle <= 0:
                angle = 40.0
            _set_spot(light, spot, angle, number(ent, "_softangle", 0.0))
        if ent.get("_surface"):
            templates.append(SurfaceTemplate(
                texture=ent["_surface"].lower(), light=light,
                offset=number(ent, "_surface_offset", 0.0) or 2.0,
                spotlight=number(ent, "_surface_spotlight", 0) == 1,
                spot_angle=number(ent, "angle", 40.0) or 40.0))
            continue
        lights += _jitter(light, number(ent, "_deviance", 0.0),
                          int(number(ent, "_samples", 16)), rng)
    # worldspawn suns
    sun_dirt_key = number(worldent, "_sunlight_dirt", 0)
    sun_dirt = _dirt_flag(sun_dirt_key, world.dirt)
    dome_dirt = _dirt_flag(number(worldent, "_sunlight2_dirt", 0), world.dirt)
    dirt_used |= sun_dirt or dome_dirt
    sunlight = number(worldent, ("_sunlight", "_sun_light"), 0.0)
    if sunlight != 0:
        mangle = floats(worldent, _present(worldent, ("_sunlight_mangle", "_sun_mangle",
                                                      "_sun_angle")) or "_sunlight_mangle",
                        2) or [0.0, -90.0]
        scolor = first_color(worldent, "_sunlight_color", "_sun_color") or (1.0, 1.0, 1.0)
        suns += penumbra_suns(vec_from_mangle(mangle[0], mangle[1]), sunlight, scolor,
                              anglescale, 0, sun_dirt,
                              number(worldent, "_sunlight_penumbra", 0.0), rng)
    upper = number(worldent, "_sunlight2", 0.0)
    if upper > 0:
        dcolor = first_color(worldent, "_sunlight_color2", "_sunlight2_color") \
            or (1.0, 1.0, 1.0)
        suns += dome_suns(upper, dcolor, anglescale, 0, dome_dirt)
    lower = number(worldent, "_sunlight3", 0.0)
    if lower > 0:
        lcolor = first_color(worldent, "_sunlight_color3", "_sunlight3_color") \
            or (1.0, 1.0, 1.0)
        suns += dome_suns(lower, lcolor, anglescale, 0, dome_dirt, lower=True)
    dirt_used |= any(lt.dirt for lt in lights)
    return LevelLights(lights=lights, suns=suns, templates=templates, world=world,
                       entities_changed=changed, dirt_used=dirt_used)


def _set_spot(light: Light, direction: np.ndarray, angle: float, soft: float) -> None:
    light.spot = np.asarray(direction, float) / np.linalg.norm(direction)
    if soft <= 0 or soft > angle:
        soft = angle
    light.spot_outer = -math.cos(math.radians(angle) / 2)
    light.spot_inner = -math.cos(math.radians(soft) / 2)


def _jitter(light: Light, deviance: float, samples: int, rng: np.random.Generator) -> list[Light]:
    """`_deviance`/`_samples`: the light and samples-1 copies spread in a cube of that
    half-size; formulas that add up (all but linear and local minimum) share the value."""
    if deviance <= 0 or samples <= 1:
        return [light]
    if light.formula in (K.F_INVERSE, K.F_INVERSE2, K.F_INFINITE, K.F_INVERSE2A):
        light = replace(light, value=light.value / samples)
    out = [light]
    for _ in range(samples - 1):
        out.append(replace(light, origin=light.origin + rng.uniform(-deviance, deviance, 3)))
    return out


# Surface lights --------------------------------------------------------------------------------
def _subdivide(poly: np.ndarray, size: float, out: list[np.ndarray]) -> None:
    """Cut a polygon on the grid lines of `size` nearest its middle, axis by axis, until no
    piece is more than 8 units past a grid line on each side (as GLQuake cut warped faces)."""
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    for axis in range(3):
        m = size * math.floor((lo[axis] + hi[axis]) * 0.5 / size + 0.5)
        if hi[axis] - m < 8 or m - lo[axis] < 8:
            continue
        d = poly[:, axis] - m
        front, back = [], []
        n = len(poly)
        for j in range(n):
            p, dj, dn = poly[j], d[j], d[(j + 1) % n]
            if dj >= 0:
                front.append(p)
            if dj <= 0:
                back.append(p)
            if dj == 0 or dn == 0:
                continue
            if (dj > 0) != (dn > 0):
                q = p + (poly[(j + 1) % n] - p) * (dj / (dj - dn))
                front.append(q)
                back.append(q)
        _subdivide(np.array(front), size, out)
        _subdivide(np.array(back), size, out)
        return
    out.append(poly)


def _centroid(poly: np.ndarray) -> np.ndarray:
    """Area-weighted centre of a convex polygon."""
    a0 = poly[0]
    # the fan's triangles at once: the same products as one cross product each
    u = poly[1:-1] - a0
    v = poly[2:] - a0
    cross = np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1],
                      u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                      u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], axis=1)
    w = [0.5 * math.sqrt(float(c @ c)) for c in cross]   # np.linalg.norm's dot
    corners = a0 + poly[1:-1] + poly[2:]
    total = 0.0
    acc = np.zeros(3)
    for k, wk in enumerate(w):
        acc += wk * corners[k] / 3.0
        total += wk
    return acc / total if total > 0 else poly.mean(axis=0)


def surface_lights(bsp: Bsp, templates: list[SurfaceTemplate], names: list[str],
                   liquid_at) -> tuple[list[Light], np.ndarray]:
    """Copies of each template over the world faces with its texture, one per 128-unit piece,
    `offset` units off the face (a spotlight along the normal with `_surface_spotlight`);
    the underwater side of a liquid surface (`liquid_at(points)` true in front) gives none.
    Also returns which faces emit (they give no bounce)."""
    emits = np.zeros(len(bsp.faces), bool)
    if not templates or not len(bsp.models):
        return [], emits
    by_tex: dict[str, list[SurfaceTemplate]] = {}
    for t in templates:
        by_tex.setdefault(t.texture, []).append(t)
    out: list[Light] = []
    # the faces the leaves list (with the leaf they face), as the reference walks them, and
    # world faces no leaf lists
    liquid_leaf = np.isin(bsp.leaves["contents"], (-3, -4, -5))
    count = bsp.leaves["nummarksurfaces"].astype(np.int64)
    at = np.repeat(bsp.leaves["firstmarksurface"].astype(np.int64), count)
    at += np.arange(len(at)) - np.repeat(np.cumsum(count) - count, count)
    leaf_of = np.repeat(np.arange(len(bsp.leaves)), count)
    # the leaves' lists in leaf order, each face where it is first listed
    keep = at < len(bsp.marksurfaces)
    listed = bsp.marksurfaces[at[keep]].astype(np.int64)
    leaf_of = leaf_of[keep]
    keep = listed < len(bsp.faces)
    listed, leaf_of = listed[keep], leaf_of[keep]
    firsts = np.sort(np.unique(listed, return_index=True)[1])
    order = list(zip(listed[firsts].tolist(), liquid_leaf[leaf_of[firsts]].tolist()))
    seen = np.zeros(len(bsp.faces), bool)
    seen[listed] = True
    m0 = bsp.models[0]
    for f in range(int(m0["firstface"]), int(m0["firstface"]) + int(m0["numfaces"])):
        if not seen[f]:
            order.append((f, False))
    mts = bsp.texinfo["miptex"][bsp.faces["texinfo"]].tolist() if len(bsp.faces) else []
    lower = [n.lower() for n in names]
    order = [(f, liquid) for f, liquid in order
             if (lower[mts[f]] if 0 <= mts[f] < len(names) else "") in by_tex]
    # the emitting faces' polygons in one pass
    corners, ncorner = bsp.face_polygons(np.array([f for f, _ in order], np.int64))
    starts = (np.cumsum(ncorner) - ncorner).tolist()
    for k, (f, in_liquid) in enumerate(order):
        mt = mts[f]
        name = lower[mt] if 0 <= mt < len(names) else ""
        face = bsp.faces[f]
        pl = bsp.planes[face["planenum"]]
        normal = pl["normal"].astype(float) * (-1.0 if face["side"] else 1.0)
        poly = corners[starts[k]:starts[k] + int(ncorner[k])]
        if len(poly) < 3:
            continue
        if name.startswith("*") and (in_liquid
                                     or liquid_at(_centroid(poly)[None, :] + normal)[0]):
            continue
        emits[f] = True
        pieces: list[np.ndarray] = []
        _subdivide(poly, SURFACE_SUBDIVIDE, pieces)
        for piece in pieces:
            c = _centroid(piece)
            for t in by_tex[name]:
                lt = replace(t.light, origin=c + normal * t.offset)
                if t.spotlight:
                    _set_spot(lt, normal, t.spot_angle, 0.0)
                out.append(lt)
    # every face with a template's texture counts as emitting (both sides of a liquid), so
    # none of them bounces light, as in the reference
    if len(bsp.faces):
        mts = bsp.texinfo["miptex"][bsp.faces["texinfo"]]
        tex_emits = np.array([n.lower() in by_tex for n in names] + [False], bool)
        emits |= tex_emits[np.where((mts >= 0) & (mts < len(names)), mts, len(names))]
    return out, emits


class _SolidTest:
    """Whether a point is in world solid or sky, counting a point within 0.1 of a plane as
    on both of its sides. The tree is read into lists once: a numpy record per node
    visited costs more than the test itself."""

    def __init__(self, bsp: Bsp) -> None:
        pl = bsp.planes[bsp.nodes["planenum"]]
        self.normal = pl["normal"].astype(np.float64).tolist()
        self.dist = pl["dist"].astype(np.float64).tolist()
        self.children = bsp.nodes["children"].astype(np.int64).tolist()
        self.solid = np.isin(bsp.leaves["contents"], (-2, -6)).tolist()

    def __call__(self, node: int, p: np.ndarray) -> bool:
        x, y, z = (float(v) for v in p)
        while node >= 0:
            n = self.normal[node]
            d = n[0] * x + n[1] * y + n[2] * z - self.dist[node]
            front, back = self.children[node]
            if -0.1 <= d <= 0.1:
                return self(front, p) or self(back, p)
            node = front if d > 0 else back
        return self.solid[-(node + 1)]


def nudge_out_of_walls(bsp: Bsp, lights: list[Light]) -> list[Light]:
    """A light in (or on) a wall moves 2 units along the first axis that frees it, as the
    reference does, so a light set on a floor lights that floor."""
    if not len(bsp.models) or not len(bsp.nodes):
        return lights
    head = int(bsp.models[0]["headnode"][0])
    in_solid = _SolidTest(bsp)
    out = []
    for lt in lights:
        if lt.value != 0 and in_solid(head, lt.origin):
            for axis in range(3):
                moved = None
                for sign in (-1.0, 1.0):
                    p = lt.origin.copy()
                    p[axis] += 2.0 * sign
                    if not in_solid(head, p):
                        moved = p
                        break
                if moved is not None:
                    lt = replace(lt, origin=moved)
                    break
        out.append(lt)
    return out


# Tables for the kernels -----------------------------------------------------------------------
def light_table(lights: list[Light], slot_of: dict[int, int], gate: float) -> np.ndarray:
    """The kernels' light table, one row per light (L_* columns; L_LEAF is left 0)."""
    L = np.zeros((len(lights), K.L_COLS))
    for i, lt in enumerate(lights):
        row = L[i]
        row[K.L_X:K.L_Z + 1] = lt.origin
        row[K.L_R:K.L_B + 1] = lt.color
        row[K.L_VALUE] = lt.value
        row[K.L_ATTEN] = lt.atten
        row[K.L_ANGLESCALE] = lt.anglescale
        row[K.L_FORMULA] = lt.formula
        row[K.L_FALLOFF] = lt.falloff
        row[K.L_FADEDIST] = fade_distance(lt, gate)
        if lt.spot is not None:
            row[K.L_SPOT] = 1.0
            row[K.L_SPOTX:K.L_SPOTZ + 1] = lt.spot
            row[K.L_SPOTFALLOFF] = lt.spot_outer
            row[K.L_SPOTFALLOFF2] = lt.spot_inner
        row[K.L_SLOT] = slot_of[lt.style]
        row[K.L_DIRT] = 1.0 if lt.dirt else 0.0
        row[K.L_DIRTSCALE] = lt.dirtscale
        row[K.L_DIRTGAIN] = lt.dirtgain
    return L


def fade_distance(light: Light, gate: float) -> float:
    """Beyond this distance the light adds less than `gate`."""
    v = abs(light.value)
    atten = light.atten
    if v <= 0:
        return 0.0
    if light.formula == K.F_LINEAR:
        return light.falloff if light.falloff > 0 else v / atten
    if light.formula == K.F_INVERSE:
        return K.LF_SCALE * v / (gate * atten)
    if light.formula == K.F_INVERSE2:
        return K.LF_SCALE * math.sqrt(v / gate) / atten
    if light.formula == K.F_INVERSE2A:
        return max(K.LF_SCALE * (math.sqrt(v / gate) - 1.0), 0.0) / atten
    return 1e9


def sun_table(suns: list[Sun], slot_of: dict[int, int]) -> np.ndarray:
    """The kernels' sun table, one row per sun (S_* columns)."""
    S = np.zeros((len(suns), K.S_COLS))
    for i, s in enumerate(suns):
        S[i, K.S_X:K.S_Z + 1] = s.toward / np.linalg.norm(s.toward)
        S[i, K.S_VALUE] = s.value
        S[i, K.S_R:K.S_B + 1] = s.color
        S[i, K.S_ANGLESCALE] = s.anglescale
        S[i, K.S_SLOT] = slot_of[s.style]
        S[i, K.S_DIRT] = 1.0 if s.dirt else 0.0
    return S


SKY_SLACK = 0.01    # leaf boxes met within this distance count as touching


def sky_edges(tree: tuple, head: int) -> tuple:
    """Where rays may leave the empty leaves: the boxes (`raytrace.leaf_boxes`) of the
    leaves reached from `head`, and each pair (empty leaf, sky or liquid leaf) whose boxes
    meet, with the box they share (a hair larger): a ray that goes from empty space into
    sky or liquid crosses where its last empty leaf and the next leaf touch. Returns
    (the sky and liquid leaves, each pair's empty leaf, each pair's box), for
    `sunless_faces` and `sun_reach` alike."""
    from brushwork.formats.contents import EMPTY, SOLID
    from brushwork.geometry.raytrace import leaf_boxes

    contents = tree[4]
    lo, hi = leaf_boxes(tree, head)
    reached = np.all(lo <= hi, axis=1)
    other = np.flatnonzero(reached & (contents != SOLID) & (contents != EMPTY))
    empty = np.flatnonzero(reached & (contents == EMPTY))
    meet = np.ones((len(empty), len(other)), bool)
    for e in range(3):
        meet &= lo[empty, e][:, None] <= hi[other, e][None, :] + SKY_SLACK
        meet &= hi[empty, e][:, None] >= lo[other, e][None, :] - SKY_SLACK
    ei, oi = np.nonzero(meet)
    e_leaf, o_leaf = empty[ei], other[oi]
    box = np.concatenate([np.maximum(lo[e_leaf], lo[o_leaf]) - SKY_SLACK,
                          np.minimum(hi[e_leaf], hi[o_leaf]) + SKY_SLACK], axis=1)
    return other, e_leaf, box


def sunless_faces(tree: tuple, edges: tuple | None, pvs: np.ndarray, sample_leaf: np.ndarray,
                  first: np.ndarray, count: np.ndarray) -> np.ndarray:
    """The faces whose samples no sun can reach (bool per face): a ray that ends in sky (or
    goes on into a liquid) leaves the empty leaves from one next to such a leaf, and the
    empty leaves it crossed up to there are in its start's PVS (`pvs`: rows of
    `surfaces.leaf_pvs`). So when no leaf of a face's samples (`sample_leaf`, from
    `leaf_at`; `first`, `count` per face) is, or sees, an empty leaf whose box
    (`raytrace.leaf_boxes`) meets that of a sky or liquid leaf, every ray of the face to a
    sun is stopped and `kernels.gather_sun` would add nothing there. None are when in doubt
    (no PVS, or a leaf outside its rows). `edges`: `sky_edges` (None without PVS rows)."""
    none = np.zeros(len(first), bool)
    contents = tree[4]
    nrows = pvs.shape[0]
    if nrows == 0 or len(first) == 0:
        return none
    other, e_leaf, _box = edges
    near = np.zeros(len(contents), bool)
    near[other] = True
    near[e_leaf] = True
    hit = np.flatnonzero(near)
    if len(hit) and (hit.min() <= 0 or hit.max() >= nrows):
        return none
    mask = np.zeros(pvs.shape[1], np.uint8)
    np.bitwise_or.at(mask, (hit - 1) >> 3, (1 << ((hit - 1) & 7)).astype(np.uint8))
    leaf_ok = near[:nrows] | (pvs & mask).any(axis=1)
    leaf_ok[0] = True
    s = np.asarray(sample_leaf, np.int64)
    ok = np.ones(len(s), bool)
    inside = (s > 0) & (s < nrows)
    ok[inside] = leaf_ok[s[inside]]
    seen = np.concatenate([[0], np.cumsum(ok)])
    return (count > 0) & (seen[first + count] == seen[first])


def sun_reach(tree: tuple, edges: tuple | None, pvs: np.ndarray,
              shadow_heads: np.ndarray) -> tuple:
    """What `kernels.gather_sun` needs to pass over a face's suns without a ray: where its
    rays may leave empty space, and where each shadow-casting model may stop them.

    A ray that reaches sky first leaves the empty leaves where its last one meets a sky or
    liquid leaf (`edges`, from `sky_edges`; None without PVS rows), and that last one is
    its start's leaf or in the start's PVS (`pvs`, `surfaces.leaf_pvs`). So (known[l], per
    leaf: an empty leaf with a PVS row) every point where a ray from leaf l can leave empty
    space lies in a box[t] whose e_leaf[t] is l or in l's PVS row (`kernels._leaf_sees`,
    which also takes a leaf outside the rows as seen); a face's rays to a sun that pass
    none of its leaves' boxes are all dark. A model stops a ray only in its leaves that are
    not empty, which lie in m_box[k] for shadow_heads[k] (empty: none). Rows of boxes are
    lo then hi. Nothing is known without a PVS. Returns (known, e_leaf, box, m_box, pvs)."""
    from brushwork.formats.contents import EMPTY
    from brushwork.geometry.raytrace import leaf_boxes

    contents = tree[4]
    nleaf = len(contents)
    m_box = np.empty((len(shadow_heads), 6))
    for k, h in enumerate(shadow_heads):
        lo, hi = leaf_boxes(tree, int(h))
        use = np.all(lo <= hi, axis=1) & (contents != EMPTY)
        m_box[k, :3] = lo[use].min(axis=0) - SKY_SLACK if use.any() else np.inf
        m_box[k, 3:] = hi[use].max(axis=0) + SKY_SLACK if use.any() else -np.inf
    known = np.zeros(nleaf, np.uint8)
    nrows = pvs.shape[0]
    e_leaf = np.zeros(0, np.int64)
    box = np.zeros((0, 6))
    if nrows > 1:
        _other, e_leaf, box = edges
        rows = np.arange(1, min(nrows, nleaf))
        known[rows] = contents[rows] == EMPTY
    return (known, np.ascontiguousarray(e_leaf, np.int64), np.ascontiguousarray(box), m_box,
            np.ascontiguousarray(pvs, np.uint8))


SUN_GRID_FAR = 1e7      # farther than any sweep from a level's faces goes
SUN_GRID_PAD = 1.0      # a box's shadow is taken this much wider: rounding, and the sweep
#                         test's own slack, must not let a box the sweep meets fall outside


def sun_grid(box: np.ndarray, dirs: np.ndarray) -> tuple:
    """The boxes of `sun_reach` binned, per sun, by their shadows on a plane across its
    direction, so that `kernels.gather_sun` tries against a face's sweep toward a sun only
    the boxes whose shadows meet the face's (a box the sweep meets is one of them), where a
    face of an open level sees thousands. Per sun s: axes[s] (2 unit rows across dirs[s]),
    the grid's corner lo[s] and cells per unit inv[s] on them, and a G x G grid whose cell
    c holds items[start[s, c]:start[s, c + 1]] (box indices, ascending)."""
    nb, ns = len(box), len(dirs)
    g = int(min(max(round(math.sqrt(nb / 4.0)), 1), 64))
    axes = np.zeros((ns, 2, 3))
    lo = np.zeros((ns, 2))
    inv = np.zeros((ns, 2))
    start = np.zeros((ns, g * g + 1), np.int64)
    parts = []
    total = 0
    # a box may reach out of the level (an open leaf's unbounded side): taken this far only,
    # which no sweep passes, and left out of the grid's extent (its cells clamp to the edge)
    clipped = np.nan_to_num(box, nan=0.0, posinf=SUN_GRID_FAR, neginf=-SUN_GRID_FAR)
    clipped = np.clip(clipped, -SUN_GRID_FAR, SUN_GRID_FAR)
    inner = np.all(np.abs(box) < SUN_GRID_FAR / 10, axis=1)
    if not inner.any():
        inner[:] = True
    mid = 0.5 * (clipped[:, :3] + clipped[:, 3:])
    half = 0.5 * (clipped[:, 3:] - clipped[:, :3])
    for s in range(ns):
        v = np.asarray(dirs[s], float)
        pick = np.zeros(3)
        pick[int(np.argmin(np.abs(v)))] = 1.0
        e1 = np.cross(v, pick)
        e1 /= max(float(np.linalg.norm(e1)), 1e-300)
        e2 = np.cross(v, e1)
        e2 /= max(float(np.linalg.norm(e2)), 1e-300)
        axes[s] = (e1, e2)
        cells = []
        for a, e in enumerate((e1, e2)):
            p = mid @ e
            r = half @ np.abs(e)
            rlo, rhi = p - r - SUN_GRID_PAD, p + r + SUN_GRID_PAD
            lo[s, a] = rlo[inner].min() if nb else 0.0
            span = (rhi[inner].max() - lo[s, a]) if nb else 1.0
            inv[s, a] = g / max(span, 1e-6)
            cells.append([np.clip(np.floor((x - lo[s, a]) * inv[s, a]), 0, g - 1)
                          .astype(np.int64) for x in (rlo, rhi)])
        (x0, x1), (y0, y1) = cells
        part = np.empty(int(((x1 - x0 + 1) * (y1 - y0 + 1)).sum()), np.int32)
        K.bin_cells(x0, x1, y0, y1, g, total, start[s], part)
        parts.append(part)
        total += len(part)
    items = np.concatenate(parts) if parts else np.zeros(0, np.int32)
    return axes, lo, inv, start, items
