"""The light keys mappers use, each with the meaning ericw-tools gives it: every test lights a
small level with and without the key and checks that the lightmap changes as the key says.

Levels are the cell grids of test_light (64-unit cells; `room(nx, ny, nz)` is a box of empty
cells inside a one-cell solid shell, so its floor is at z = 64), or small .map levels compiled
by the bsp stage where a key belongs to a brush model.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from test_light import (
    CORPUS,
    K,
    S,
    face_normal,
    floor_luxels,
    grid_level,
    lightmaps,
    room,
    write_level,
)

from brushwork.formats.bspfile import read_bsp, unparse_entities
from brushwork.formats.litfile import read_lit
from brushwork.light.compile import light_bsp


def _world(bsp, **keys):
    ents = bsp.entity_list()
    ents[0].update({k: str(v) for k, v in keys.items()})
    bsp.entities = unparse_entities(ents)
    return bsp


def _light(x, y, z, value=300, **keys):
    return {"classname": "light", "origin": f"{x:g} {y:g} {z:g}", "light": str(value),
            **{k: str(v) for k, v in keys.items()}}


def _lit(tmp_path, bsp, name, **kw):
    path = write_level(tmp_path, bsp, name)
    res = light_bsp(path, **kw)
    return read_bsp(path), res, path


# Ambient occlusion ------------------------------------------------------------------------------
def test_dirt_darkens_corners_not_open_floor(tmp_path):
    g = room(6, 6, 3)
    ents = [_light(256, 256, 160, 400, delay=3)]       # no falloff: only dirt varies
    plain, _, _ = _lit(tmp_path, grid_level(g, entities=ents), "plain", bounce=0)
    dirty, res, _ = _lit(tmp_path, _world(grid_level(g, entities=ents), _dirt=1), "dirty",
                         bounce=0)
    off = [dict(ents[0], _dirt="-1")]
    undirty, _, _ = _lit(tmp_path, _world(grid_level(g, entities=off), _dirt=1), "off",
                         bounce=0)
    pts, v0, _ = floor_luxels(plain, 64.0)
    _, v1, _ = floor_luxels(dirty, 64.0)
    _, v2, _ = floor_luxels(undirty, 64.0)
    corner = (np.minimum(pts[:, 0], pts[:, 1]) < 72) & (np.maximum(pts[:, 0], pts[:, 1]) > 440)
    corner |= (pts[:, 0] < 72) & (pts[:, 1] < 72)
    middle = (np.abs(pts[:, 0] - 256) < 40) & (np.abs(pts[:, 1] - 256) < 40)
    assert corner.sum() >= 2 and middle.sum() >= 4
    assert (v1 <= v0).all()                                  # dirt only darkens
    assert v1[corner].mean() < 0.8 * v0[corner].mean()       # corners darken
    assert v1[middle].mean() > 0.9 * v0[middle].mean()       # mid-floor hardly
    assert np.array_equal(v2, v0)                            # `_dirt -1` on the light
    assert res.rays > 0
    # a stronger _dirtscale darkens the corners more
    scaled, _, _ = _lit(tmp_path, _world(grid_level(g, entities=ents), _dirt=1, _dirtscale=2),
                        "scaled", bounce=0)
    _, v3, _ = floor_luxels(scaled, 64.0)
    assert v3[corner].mean() < v1[corner].mean()


# Sky light -----------------------------------------------------------------------------------
def _sky_floor_room():
    g = room(6, 6, 3)
    g[2:6, 2:6, 0] = K        # sky below part of the floor: an opening onto the void below
    return g


def test_sunlight3_lights_from_below_sunlight2_from_above(tmp_path):
    g = _sky_floor_room()
    low, _, _ = _lit(tmp_path, _world(grid_level(g), _sunlight3=300), "low", bounce=0)
    high, _, _ = _lit(tmp_path, _world(grid_level(g), _sunlight2=300), "high", bounce=0)

    def ceiling(bsp):
        vals = [mono[0] for f, _w, mono, _c in lightmaps(bsp) if face_normal(bsp, f)[2] < -0.99]
        return np.concatenate(vals)
    assert ceiling(low).mean() > 20            # light from the lower hemisphere
    assert ceiling(high).max() == 0            # the upper dome cannot reach up through sky


def test_sunlight_penumbra_softens_the_shadow_edge(tmp_path):
    g = room(8, 8, 3)
    g[:, :, -1] = S
    g[3:5, 3:5, -1] = K
    keys = {"_sunlight": 300, "_sunlight_mangle": "0 -80 0"}
    hard, _, _ = _lit(tmp_path, _world(grid_level(g), **keys), "hard", bounce=0)
    soft, res, _ = _lit(tmp_path, _world(grid_level(g), **keys, _sunlight_penumbra=10),
                        "soft", bounce=0)
    _, vh, _ = floor_luxels(hard, 64.0)
    _, vs, _ = floor_luxels(soft, 64.0)
    top = vh.max()

    def between(v):
        return int(((v > 0.1 * top) & (v < 0.9 * top)).sum())

    assert between(vs) > between(vh) + 4       # a wider band of part-shadow
    assert abs(vs.sum() - vh.sum()) < 0.2 * vh.sum()    # about the same light in all
    assert res.lights >= 64                    # the sun was split into many


# Point lights ------------------------------------------------------------------------------
def test_falloff_ends_a_linear_light_at_its_distance(tmp_path):
    g = room(8, 8, 3)
    ents = [_light(288, 288, 80, 300, _falloff=150)]
    bsp, _, _ = _lit(tmp_path, grid_level(g, entities=ents), "fall", bounce=0)
    pts, vals, _ = floor_luxels(bsp, 64.0)
    d = np.linalg.norm(pts - np.array([288, 288, 80]), axis=1)
    assert (vals[d > 151] == 0).all() and vals[d < 60].min() > 40
    plain, _, _ = _lit(tmp_path, grid_level(g, entities=[_light(288, 288, 80, 300)]), "plain",
                       bounce=0)
    _, v0, _ = floor_luxels(plain, 64.0)
    assert (v0[(d > 160) & (d < 250)] > 0).all()         # without it, 300 units of reach


def test_deviance_spreads_a_light_into_samples(tmp_path):
    g = room(8, 8, 3)
    one, r1, _ = _lit(tmp_path, grid_level(g, entities=[_light(288, 288, 120, 300, delay=2)]),
                      "one", bounce=0)
    many, r2, _ = _lit(tmp_path, grid_level(g, entities=[
        _light(288, 288, 120, 300, delay=2, _deviance=24, _samples=8)]), "many", bounce=0)
    assert r1.lights == 1 and r2.lights == 8
    _, v1, _ = floor_luxels(one, 64.0)
    _, v2, _ = floor_luxels(many, 64.0)
    assert abs(v2.sum() - v1.sum()) < 0.15 * v1.sum()    # the value is shared out
    assert not np.array_equal(v1, v2)


def test_anglescale_and_negative_light(tmp_path):
    g = room(8, 8, 3)
    ents = [_light(288, 288, 120, 300, _anglescale=1)]
    steep, _, _ = _lit(tmp_path, grid_level(g, entities=ents), "steep", bounce=0)
    flat, _, _ = _lit(tmp_path, grid_level(g, entities=[_light(288, 288, 120, 300,
                                                               _anglescale=0)]),
                      "flat", bounce=0)
    pts, vs, _ = floor_luxels(steep, 64.0)
    _, vf, _ = floor_luxels(flat, 64.0)
    below = np.linalg.norm(pts[:, :2] - 288, axis=1) < 20
    aslant = (np.linalg.norm(pts[:, :2] - 288, axis=1) > 120) & (vf > 0)
    assert abs(vs[below].mean() - vf[below].mean()) <= 6     # head-on: cos near 1 either way
    assert (vs[aslant] < vf[aslant]).all()                   # aslant: anglescale 1 darker
    neg = [*ents, _light(288, 288, 120, -150)]
    dim, _, _ = _lit(tmp_path, grid_level(g, entities=neg), "neg", bounce=0)
    _, vn, _ = floor_luxels(dim, 64.0)
    assert vn[below].mean() < vs[below].mean() - 20          # the negative light subtracts
    assert (vn >= 0).all()


def test_bouncescale_scales_the_bounced_light(tmp_path):
    """Light round a corner comes only by bounce; `_bouncescale 2` doubles it, 0 removes it."""
    from test_light import _corner_level
    g, ent = _corner_level()
    outs = {}
    for scale in (0, 1, 2):
        bsp = _world(grid_level(g, entities=[ent]), _bouncescale=scale)
        lit, _res, _ = _lit(tmp_path, bsp, f"b{scale}", bounce=1)
        outs[scale] = floor_luxels(lit, 64.0)
    q, v1, _ = outs[1]
    corner = (q[:, 0] > 7 * 64 + 8) & (q[:, 0] < 9 * 64 - 8) & (q[:, 1] > 6 * 64 + 8) \
        & (q[:, 1] < 8 * 64)
    assert corner.sum() > 10
    assert outs[0][1][corner].max() == 0
    assert v1[corner].mean() > 1
    assert outs[2][1][corner].mean() == pytest.approx(2 * v1[corner].mean(), rel=0.25)


# Worldspawn output keys ------------------------------------------------------------------------
def test_gamma_and_range(tmp_path):
    g = room(6, 6, 3)
    ents = [_light(256, 256, 160, 300)]
    base, _, _ = _lit(tmp_path, grid_level(g, entities=ents), "base", bounce=0)
    gam, _, _ = _lit(tmp_path, _world(grid_level(g, entities=ents), _gamma=2), "gamma",
                     bounce=0)
    rng, _, _ = _lit(tmp_path, _world(grid_level(g, entities=ents), _range=1), "range",
                     bounce=0)
    _, v0, _ = floor_luxels(base, 64.0)
    _, vg, _ = floor_luxels(gam, 64.0)
    _, vr, _ = floor_luxels(rng, 64.0)
    mid = (v0 > 20) & (v0 < 100)
    assert mid.sum() > 10
    expect = np.sqrt(v0[mid] / 255.0) * 255.0                 # (v/255)^(1/gamma)
    assert np.abs(vg[mid] - expect).max() <= 2.0
    assert np.abs(vr[mid] - 2 * v0[mid]).max() <= 2.0         # range 1 is twice 0.5


# Oversampling and softening --------------------------------------------------------------------
def test_extra4_and_soft(tmp_path):
    g = room(8, 8, 3)
    g[3:5, 3:5, 1:3] = S                                      # a pillar: a sharp shadow
    ents = [_light(120, 120, 150, 400)]
    _, r1, _ = _lit(tmp_path, grid_level(g, entities=ents), "one", bounce=0)
    _, r4, p4 = _lit(tmp_path, grid_level(g, entities=ents), "four", bounce=0, extra4=True)
    assert r4.luxels == r1.luxels
    _, v1, _ = floor_luxels(read_bsp(p4.with_name("one.bsp")), 64.0)
    _, v4, _ = floor_luxels(read_bsp(p4), 64.0)
    assert not np.array_equal(v1, v4) and abs(v4.mean() - v1.mean()) < 0.1 * v1.mean()
    hard, _, _ = _lit(tmp_path, grid_level(g, entities=ents), "hard", bounce=0)
    soft, _, _ = _lit(tmp_path, grid_level(g, entities=ents), "soft", bounce=0, soft=2)

    def steps(bsp):
        worst = 0.0
        for f, _w, mono, _c in lightmaps(bsp):
            if face_normal(bsp, f)[2] > 0.99 and mono.shape[1] > 1:
                worst = max(worst, float(np.abs(np.diff(mono[0])).max()))
        return worst
    assert steps(soft) < steps(hard)
    _, vh, _ = floor_luxels(hard, 64.0)
    _, vs, _ = floor_luxels(soft, 64.0)
    assert abs(vs.mean() - vh.mean()) < 0.15 * vh.mean()


# Surface lights and glowing textures -----------------------------------------------------------
def _panel_room():
    """384 x 384 x 192 room (6 x 6 x 3 cells) whose ceiling has a 2 x 2 cell panel."""
    g = room(6, 6, 3)

    def tex(idx, axis, normal_sign):
        if axis == 2 and normal_sign < 0 and 3 <= idx[0] <= 4 and 3 <= idx[1] <= 4:
            return "lamp"
        return "wall"
    return g, tex


def test_surface_light_template(tmp_path):
    g, tex = _panel_room()
    template = _light(1000, 1000, 1000, 200, _surface="lamp")   # far outside: gives nothing
    bsp, res, _ = _lit(tmp_path, grid_level(g, entities=[template], texture_of=tex), "surf",
                       bounce=0)
    pts, vals, _ = floor_luxels(bsp, 64.0)
    assert res.glow_patches == 4                        # 128 x 128 panel: 4 pieces of 64
    below = (np.abs(pts[:, 0] - 256) < 40) & (np.abs(pts[:, 1] - 256) < 40)
    assert vals[below].min() > 0 and vals[below].mean() > vals[~below].mean()
    # lights sit `_surface_offset` off the panel: a larger offset brings them nearer the floor
    near = dict(template, _surface_offset="64")
    bsp2, _, _ = _lit(tmp_path, grid_level(g, entities=[near], texture_of=tex), "near",
                      bounce=0)
    _, v2, _ = floor_luxels(bsp2, 64.0)
    assert v2[below].mean() > vals[below].mean()


def test_glowing_panel_is_as_bright_as_the_reference_makes_it(tmp_path):
    """A 128 x 128 panel at 400 in a 384 x 384 x 192 room: lit as the reference's surface
    lights (the default) the room is well lit; as area emitters (the physical radiance of
    the texture) far dimmer."""
    g, tex = _panel_room()
    (tmp_path / "lights.rad").write_text("lamp 255 255 255 400\n")
    points, _, _ = _lit(tmp_path, grid_level(g, texture_of=tex), "points", bounce=0)
    area, _, _ = _lit(tmp_path, grid_level(g, texture_of=tex), "area", bounce=0,
                      glow_mode="area")

    def mean(bsp):
        return np.concatenate([mono[0] for _f, _w, mono, _c in lightmaps(bsp)]).mean()
    assert mean(points) > 40
    assert mean(points) > 2 * mean(area)


# Brush-model keys ------------------------------------------------------------------------------
def _box(lo, hi, texture="wall"):
    from test_vis import _box_brush
    return _box_brush(lo, hi, texture)


def _room_map(pillar_keys: str, world_keys: str = "") -> str:
    """A closed 512 x 512 x 256 room, a light near one wall, a func_wall pillar before it."""
    walls = [((-16, -16, -16), (528, 528, 0)), ((-16, -16, 256), (528, 528, 272)),
             ((-16, -16, 0), (0, 528, 256)), ((512, -16, 0), (528, 528, 256)),
             ((0, -16, 0), (512, 0, 256)), ((0, 512, 0), (512, 528, 256))]
    text = '{\n"classname" "worldspawn"\n' + world_keys + "\n".join(_box(a, b)
                                                                    for a, b in walls) + "\n}\n"
    text += '{\n"classname" "func_wall"\n' + pillar_keys + \
        _box((224, 224, 0), (288, 288, 200)) + "\n}\n"
    text += '{\n"classname" "light"\n"origin" "256 64 128"\n"light" "400"\n}\n'
    text += '{\n"classname" "info_player_start"\n"origin" "64 64 32"\n}\n'
    return text


def _compiled(tmp_path: Path, name: str, text: str) -> Path:
    from brushwork.bsp.compile import compile_map
    src = tmp_path / f"{name}.map"
    src.write_text(text)
    return compile_map(src).bsp_path


def _model_faces(bsp, model: int):
    m = bsp.models[model]
    return range(int(m["firstface"]), int(m["firstface"]) + int(m["numfaces"]))


def test_brush_model_shadow_and_minlight(tmp_path):
    plain = _compiled(tmp_path, "plain", _room_map(""))
    shadow = _compiled(tmp_path, "shadow", _room_map('"_shadow" "1"\n'))
    minl = _compiled(tmp_path, "minl", _room_map('"_minlight" "120"\n"_mincolor" "255 0 0"\n'))
    for p in (plain, shadow, minl):
        light_bsp(p, bounce=0)
    a, b = read_bsp(plain), read_bsp(shadow)
    _, va, _ = floor_luxels(a, 0.0)
    pts, vb, _ = floor_luxels(b, 0.0)
    behind = (np.abs(pts[:, 0] - 256) < 20) & (pts[:, 1] > 320) & (pts[:, 1] < 420)
    assert behind.sum() >= 3
    assert va[behind].min() > 5                    # a plain func_wall casts no shadow
    assert vb[behind].max() == 0                   # `_shadow 1` does
    c = read_bsp(minl)
    lit = read_lit(minl.with_suffix(".lit"))
    reds = [col[0] for f, _w, _m, col in lightmaps(c, lit) if f in set(_model_faces(c, 1))]
    reds = np.concatenate(reds).astype(int)
    assert (reds[:, 0] >= 59).all()                # 120 x range 0.5, in red
    world = [col[0] for f, _w, _m, col in lightmaps(c, lit) if f in set(_model_faces(c, 0))]
    assert np.concatenate(world).astype(int)[:, 0].min() < 59     # the world keeps none


def test_reference_levels_light_close_to_the_reference(tmp_path):
    """d3_house, lit by brushwork from the reference's own qbsp+vis output, agrees with the
    reference's lighting of it (the figures bench/compare_light.py prints)."""
    from brushwork.light.compare import compare_lightmaps

    ref = CORPUS / "reference_bsp" / "ericw"
    if not (ref / "d3_house.unlit.bsp").is_file():
        pytest.skip("../shared/corpus not present")
    path = tmp_path / "d3.bsp"
    shutil.copy(ref / "d3_house.unlit.bsp", path)
    path.chmod(0o644)
    light_bsp(path)
    cmp = compare_lightmaps(read_bsp(path), read_bsp(ref / "d3_house.bsp"))
    assert cmp.within8 > 0.98 and 0.97 < cmp.mean_ratio < 1.03
    assert cmp.faces_only_ours + cmp.faces_only_ref < 20
