"""The light stage: falloff formulas, shadows, sun, spotlights, glowing textures, bounce,
styles, the files it writes.

Levels here are built directly as BSP files from a grid of cells (solid, empty or sky), so
every wall sits where the test says and the expected light can be worked out by hand.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from brushwork.cli import main as cli_main
from brushwork.formats import bspfile
from brushwork.formats.bspfile import Bsp, read_bsp, unparse_entities, write_bsp
from brushwork.formats.contents import EMPTY, SKY, SOLID, TEX_SPECIAL, WATER
from brushwork.formats.litfile import read_lit
from brushwork.formats.miptex import MipTexture, make_mips
from brushwork.light.compile import light_bsp

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"

S, E, K, W = 0, 1, 2, 3    # cell codes: solid, empty, sky, water
# Quake's axial texture projections (s axis, t axis) for a face whose normal is mostly on
# the given axis.
BASE_AXES = {0: ((0, 1, 0), (0, 0, -1)), 1: ((1, 0, 0), (0, 0, -1)), 2: ((1, 0, 0), (0, -1, 0))}


def _texture(name: str, index: int) -> MipTexture:
    pixels = bytes([index]) * (16 * 16)
    return MipTexture(name=name, width=16, height=16, mips=make_mips(16, 16, pixels))


def grid_level(grid: np.ndarray, cell: float = 64.0, origin=(0.0, 0.0, 0.0),
               entities: list[dict] | None = None,
               texture_of=None) -> Bsp:
    """A BSP whose hull 0 is the grid: code S solid, E empty, K sky, W water.

    Every boundary between an empty cell and a solid or sky one is a face facing the empty
    cell. `texture_of(cell_index, axis, sign)` names the face's texture (default: "wall";
    sky faces are "sky1").
    """
    grid = np.asarray(grid)
    org = np.asarray(origin, float)
    names: list[str] = ["wall", "sky1"]
    bsp = Bsp()
    planes: dict[tuple[int, float], int] = {}
    plane_rows = []

    def plane(axis: int, dist: float) -> int:
        key = (axis, dist)
        if key not in planes:
            planes[key] = len(plane_rows)
            normal = [0.0, 0.0, 0.0]
            normal[axis] = 1.0
            plane_rows.append((normal, dist, axis))
        return planes[key]

    verts: dict[tuple, int] = {}
    vert_rows: list[tuple] = []
    edges = [(0, 0)]
    surfedges: list[int] = []
    faces = []
    texinfos: dict[tuple, int] = {}
    texinfo_rows = []

    def vert(p) -> int:
        key = tuple(float(x) for x in p)
        if key not in verts:
            verts[key] = len(vert_rows)
            vert_rows.append(key)
        return verts[key]

    def texinfo(axis: int, name: str) -> int:
        if name not in names:
            names.append(name)
        mt = names.index(name)
        key = (axis, mt)
        if key not in texinfos:
            texinfos[key] = len(texinfo_rows)
            s, t = BASE_AXES[axis]
            flags = TEX_SPECIAL if name.startswith(("sky", "*")) else 0
            texinfo_rows.append(([*s, 0.0], [*t, 0.0], mt, flags))
        return texinfos[key]

    for idx in np.ndindex(grid.shape):
        if grid[idx] not in (E, W):
            continue
        for axis in range(3):
            for sign in (-1, 1):
                nb = list(idx)
                nb[axis] += sign
                if not (0 <= nb[axis] < grid.shape[axis]):
                    other = S
                else:
                    other = grid[tuple(nb)]
                if other in (E, W):
                    continue
                # boundary plane coordinate
                coord = org[axis] + cell * (idx[axis] + (1 if sign > 0 else 0))
                pn = plane(axis, coord)
                # face normal points into the empty cell: -sign along axis
                side = 1 if sign > 0 else 0
                lo = org + cell * np.array(idx, float)
                corners = []
                a1, a2 = [a for a in range(3) if a != axis]
                for u, v in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    p = lo.copy()
                    p[axis] = coord
                    p[a1] += cell * u
                    p[a2] += cell * v
                    corners.append(p)
                # Quake faces are clockwise seen from the front (the empty cell)
                facing = np.zeros(3)
                facing[axis] = -sign
                if np.cross(np.eye(3)[a1], np.eye(3)[a2]) @ facing > 0:
                    corners.reverse()
                first = len(surfedges)
                for k in range(4):
                    a, b = vert(corners[k]), vert(corners[(k + 1) % 4])
                    edges.append((a, b))
                    surfedges.append(len(edges) - 1)
                if other == K:
                    name = "sky1"
                elif texture_of is not None:
                    name = texture_of(idx, axis, -sign)
                else:
                    name = "wall"
                faces.append((pn, side, first, 4, texinfo(axis, name), idx, tuple(nb)))

    # BSP tree over cell ranges
    nodes = []
    leaves = [(SOLID, (0, 0, 0), (0, 0, 0))]

    def build(lo, hi) -> int:
        block = grid[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        if (block == block.flat[0]).all():
            code = block.flat[0]
            if code == S:
                return -1
            mins = org + cell * np.array(lo)
            maxs = org + cell * np.array(hi)
            leaves.append(({E: EMPTY, K: SKY, W: WATER}[code], mins, maxs))
            return -(len(leaves))
        axis = int(np.argmax(np.array(hi) - np.array(lo)))
        mid = (lo[axis] + hi[axis]) // 2
        me = len(nodes)
        nodes.append(None)
        hi_back = list(hi)
        hi_back[axis] = mid
        lo_front = list(lo)
        lo_front[axis] = mid
        front = build(lo_front, hi)
        back = build(lo, hi_back)
        nodes[me] = (plane(axis, org[axis] + cell * mid), front, back,
                     org + cell * np.array(lo), org + cell * np.array(hi))
        return me

    root = build([0, 0, 0], list(grid.shape))
    assert root >= 0, "grid must mix solid and empty cells"

    bsp.planes = bspfile.empty("planes", len(plane_rows))
    for i, (n, d, t) in enumerate(plane_rows):
        bsp.planes[i] = (n, d, t)
    bsp.vertices = bspfile.empty("vertices", len(vert_rows))
    bsp.vertices["point"] = np.array(vert_rows)
    bsp.edges = bspfile.empty("edges", len(edges))
    bsp.edges["v"] = np.array(edges)
    bsp.surfedges = np.array(surfedges, dtype="<i4")
    bsp.texinfo = bspfile.empty("texinfo", len(texinfo_rows))
    for i, (s, t, mt, flags) in enumerate(texinfo_rows):
        bsp.texinfo[i]["vecs"] = np.array([s, t])
        bsp.texinfo[i]["miptex"] = mt
        bsp.texinfo[i]["flags"] = flags
    # each face on the node that parts its two cells (its plane), faces grouped by node
    def node_of(a, b) -> int:
        node = root
        ca = org + cell * (np.array(a) + 0.5)
        cb = org + cell * (np.array(b) + 0.5)
        while node >= 0:
            pn, front, back, _mins, _maxs = nodes[node]
            _n, d, ax = plane_rows[pn]
            if (ca[ax] >= d) != (cb[ax] >= d):
                return node
            node = front if ca[ax] >= d else back
        raise AssertionError("the two cells of a face share a leaf")
    on = [node_of(f[5], f[6]) for f in faces]
    order = sorted(range(len(faces)), key=lambda i: on[i])
    faces = [faces[i] for i in order]
    on = [on[i] for i in order]
    bsp.faces = bspfile.empty("faces", len(faces))
    for i, (pn, side, first, n, ti, _a, _b) in enumerate(faces):
        bsp.faces[i] = (pn, side, first, n, ti, (0, 255, 255, 255), -1)
    bsp.nodes = bspfile.empty("nodes", len(nodes))
    for i, (pn, front, back, mins, maxs) in enumerate(nodes):
        mine = [k for k, x in enumerate(on) if x == i]
        bsp.nodes[i] = (pn, (front, back), mins, maxs, mine[0] if mine else 0, len(mine))
    bsp.leaves = bspfile.empty("leaves", len(leaves))
    for i, (c, mins, maxs) in enumerate(leaves):
        bsp.leaves[i] = (c, -1, mins, maxs, 0, 0, (0, 0, 0, 0))
    bsp.models = bspfile.empty("models", 1)
    bsp.models[0] = (org, org + cell * np.array(grid.shape), (0, 0, 0), (root, 0, 0, 0),
                     len(leaves) - 1, 0, len(faces))
    # white-ish walls (palette index 15), sky, then any others
    bsp.textures = [_texture(n, 15 if n != "sky1" else 0) for n in names]
    ents = [{"classname": "worldspawn"}] + list(entities or [])
    bsp.entities = unparse_entities(ents)
    return bsp


def room(nx: int, ny: int, nz: int) -> np.ndarray:
    """A closed box of empty cells with a one-cell solid shell."""
    g = np.zeros((nx + 2, ny + 2, nz + 2), int)
    g[1:-1, 1:-1, 1:-1] = E
    return g


def lightmaps(bsp: Bsp, lit: np.ndarray | None = None):
    """Yield (face index, luxel world points one unit off the face, mono values (styles, n),
    colour values) for every lightmapped face, computed the way engines size lightmaps.
    A face that no light reached has no lightmap; it is drawn black, so it yields zeros."""
    for f in range(len(bsp.faces)):
        face = bsp.faces[f]
        ti = bsp.texinfo[face["texinfo"]]
        if ti["flags"] & TEX_SPECIAL:
            continue
        vecs = ti["vecs"].astype(float)
        pts = bsp.face_vertices(f)
        s = pts @ vecs[0, :3] + vecs[0, 3]
        t = pts @ vecs[1, :3] + vecs[1, 3]
        smin, tmin = math.floor(s.min() / 16), math.floor(t.min() / 16)
        w = math.ceil(s.max() / 16) - smin + 1
        h = math.ceil(t.max() / 16) - tmin + 1
        pl = bsp.planes[face["planenum"]]
        n = pl["normal"].astype(float) * (-1 if face["side"] else 1)
        d = float(pl["dist"]) * (-1 if face["side"] else 1)
        m = np.array([vecs[0, :3], vecs[1, :3], n])
        ss, tt = np.meshgrid((smin + np.arange(w)) * 16.0, (tmin + np.arange(h)) * 16.0)
        rhs = np.stack([ss.ravel() - vecs[0, 3], tt.ravel() - vecs[1, 3],
                        np.full(w * h, d + 1.0)], axis=1)
        world = np.linalg.solve(m, rhs.T).T
        ofs = int(face["lightofs"])
        if ofs < 0:
            yield f, world, np.zeros((1, w * h)), None if lit is None else \
                np.zeros((1, w * h, 3), np.uint8)
            continue
        nstyles = int((face["styles"] != 255).sum())
        mono = np.frombuffer(bsp.lighting, np.uint8)[ofs:ofs + w * h * nstyles]
        mono = mono.reshape(nstyles, w * h).astype(float)
        col = None if lit is None else lit[ofs:ofs + w * h * nstyles].reshape(nstyles, w * h, 3)
        yield f, world, mono, col


def face_normal(bsp: Bsp, f: int) -> np.ndarray:
    face = bsp.faces[f]
    return bsp.planes[face["planenum"]]["normal"].astype(float) * (-1 if face["side"] else 1)


def floor_luxels(bsp: Bsp, z_floor: float, lit=None):
    """All floor luxels: (points, mono style 0, colour style 0)."""
    pts, vals, cols = [], [], []
    for f, world, mono, col in lightmaps(bsp, lit):
        if face_normal(bsp, f)[2] > 0.99 and abs(world[0, 2] - (z_floor + 1)) < 1e-3:
            pts.append(world)
            vals.append(mono[0])
            if col is not None:
                cols.append(col[0])
    return np.concatenate(pts), np.concatenate(vals), (np.concatenate(cols) if cols else None)


def write_level(tmp_path: Path, bsp: Bsp, name: str = "level") -> Path:
    path = tmp_path / f"{name}.bsp"
    write_bsp(path, bsp)
    return path


def expected_linear(light: float, dist: np.ndarray, cosang: np.ndarray, wait=1.0,
                    anglescale=0.5) -> np.ndarray:
    return np.maximum(light - dist * wait, 0) * ((1 - anglescale) + anglescale * cosang) * 0.5


# Tests ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("delay,light,wait", [(0, 300, 1.0), (0, 250, 0.5), (1, 150, 1.0),
                                              (2, 200, 1.0), (3, 180, 1.0), (5, 300, 1.0)])
def test_point_light_falloff(tmp_path, delay, light, wait):
    # a 768 x 768 x 320 room; light 160 units over the middle of the floor
    g = room(12, 12, 5)
    lp = np.array([64 + 384.0, 64 + 384.0, 64 + 160.0])
    ent = {"classname": "light", "origin": " ".join(f"{x:g}" for x in lp),
           "light": str(light), "delay": str(delay), "wait": str(wait)}
    path = write_level(tmp_path, grid_level(g, entities=[ent]))
    res = light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    pts, vals, _ = floor_luxels(bsp, 64.0)
    # away from the walls, where no sample needed moving
    keep = ((pts[:, 0] > 80) & (pts[:, 0] < 64 + 768 - 16)
            & (pts[:, 1] > 80) & (pts[:, 1] < 64 + 768 - 16))
    pts, vals = pts[keep], vals[keep]
    d = np.linalg.norm(lp - pts, axis=1)
    cosang = (lp[2] - pts[:, 2]) / d
    angle = 0.5 + 0.5 * cosang
    x = d * wait
    if delay == 0:
        raw = np.maximum(light - x, 0)
    elif delay == 1:
        raw = light * 128 / x
    elif delay == 2:
        raw = light * 128 ** 2 / x ** 2
    elif delay == 3:
        raw = np.full_like(x, light)
    else:
        raw = light * 128 ** 2 / (x + 128) ** 2
    expect = np.minimum(raw * angle * 0.5, 255)
    assert res.lit_faces == len(bsp.faces) and res.rays > 0
    assert len(vals) > 500
    err = np.abs(vals - expect)
    assert np.all(err <= np.maximum(0.02 * expect, 1.0)), (
        f"worst luxel off by {err.max():.2f} (expected {expect[err.argmax()]:.1f})")
    # and the falloff really is visible: the middle is the brightest spot
    assert vals.max() == pytest.approx(expect.max(), abs=1)


def _segment_hits_box(p, q, lo, hi):
    """Slab test: does the segment p->q pass through the box [lo, hi]?"""
    t0, t1 = 0.0, 1.0
    d = q - p
    for a in range(3):
        if abs(d[a]) < 1e-12:
            if p[a] < lo[a] or p[a] > hi[a]:
                return False
            continue
        ta, tb = (lo[a] - p[a]) / d[a], (hi[a] - p[a]) / d[a]
        if ta > tb:
            ta, tb = tb, ta
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 > t1:
            return False
    return True


def test_wall_casts_geometric_shadow(tmp_path):
    # 16 x 8 x 4 room of 32-unit cells; a wall 2 cells thick, 2 cells high, spanning the
    # room's width except the last two cells, between the light and the far end.
    cell = 32.0
    g = room(16, 8, 4)
    g[7:9, 1:7, 1:3] = S
    lp = np.array([cell * 3.5, cell * 4.5, cell * 4.2])
    ent = {"classname": "light", "origin": " ".join(f"{x:g}" for x in lp), "light": "600"}
    path = write_level(tmp_path, grid_level(g, cell=cell, entities=[ent]))
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    pts, vals, _ = floor_luxels(bsp, cell)
    lo = np.array([7 * cell, 1 * cell, cell])
    hi = np.array([9 * cell, 7 * cell, 3 * cell])
    shadowed = lit = 0
    for p, v in zip(pts, vals):
        if lo[0] - 1 <= p[0] <= hi[0] + 1 and p[1] <= hi[1] + 1:
            continue            # on top of / against the wall's foot
        if p[0] < cell + 8 or p[0] > 17 * cell - 8 or p[1] < cell + 8 or p[1] > 9 * cell - 8:
            continue            # against the room's walls
        # decide with the box grown and shrunk by a unit: skip luxels on the penumbra line
        grown = _segment_hits_box(p, lp, lo - 1.0, hi + 1.0)
        shrunk = _segment_hits_box(p, lp, lo + 1.0, hi - 1.0)
        if grown != shrunk:
            continue
        d = np.linalg.norm(lp - p)
        expect = expected_linear(600, d, (lp[2] - p[2]) / d)
        if grown:
            assert v == 0, f"luxel at {p} should be in shadow, has {v}"
            shadowed += 1
        else:
            assert abs(v - expect) <= max(0.02 * expect, 1.0), (p, v, expect)
            lit += 1
    assert shadowed > 50 and lit > 200


def test_sunlight_through_sky(tmp_path):
    # room whose ceiling has a 2x2-cell sky hole; sun straight down
    g = room(8, 8, 3)
    g[:, :, -1] = S
    g[3:5, 3:5, -1] = K
    ents = []
    bsp = grid_level(g, entities=ents)
    bsp.entities = unparse_entities([{"classname": "worldspawn", "_sunlight": "200",
                                      "_sunlight_mangle": "0 -90 0"}])
    path = write_level(tmp_path, bsp)
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    pts, vals, _ = floor_luxels(bsp, 64.0)
    # sky cells 3 and 4 on x and y: world 192..320
    under = ((pts[:, 0] > 3 * 64 + 1) & (pts[:, 0] < 5 * 64 - 1)
             & (pts[:, 1] > 3 * 64 + 1) & (pts[:, 1] < 5 * 64 - 1))
    outside = ((pts[:, 0] < 3 * 64 - 1) | (pts[:, 0] > 5 * 64 + 1)
               | (pts[:, 1] < 3 * 64 - 1) | (pts[:, 1] > 5 * 64 + 1))
    assert under.sum() >= 36
    assert np.all(vals[under] == 100)        # 200 x (0.5 + 0.5 cos 0) x range 0.5
    assert np.all(vals[outside] == 0)
    # sky faces get no lightmap
    sky_ti = [i for i in range(len(bsp.texinfo)) if bsp.texinfo[i]["flags"] & TEX_SPECIAL]
    for f in range(len(bsp.faces)):
        if bsp.faces[f]["texinfo"] in sky_ti:
            assert bsp.faces[f]["lightofs"] == -1
            assert tuple(bsp.faces[f]["styles"]) == (255, 255, 255, 255)


def test_spotlight_cone(tmp_path):
    g = room(10, 10, 4)
    lp = np.array([64 + 320.0, 64 + 320.0, 64 + 200.0])
    ent = {"classname": "light", "origin": " ".join(f"{x:g}" for x in lp), "light": "400",
           "mangle": "0 -90 0", "angle": "60"}
    path = write_level(tmp_path, grid_level(g, entities=[ent]))
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    pts, vals, _ = floor_luxels(bsp, 64.0)
    d = np.linalg.norm(lp - pts, axis=1)
    cosang = (lp[2] - pts[:, 2]) / d
    half = math.radians(30)
    inside = cosang > math.cos(half) + 0.01
    outside = cosang < math.cos(half) - 0.01
    assert inside.sum() > 20 and outside.sum() > 100
    expect = expected_linear(400, d, cosang)
    assert np.all(np.abs(vals[inside] - expect[inside]) <= np.maximum(0.02 * expect[inside], 1))
    assert np.all(vals[outside] == 0)


def test_colour_and_lit_file(tmp_path):
    g = room(6, 6, 3)
    ent = {"classname": "light", "origin": "224 224 160", "light": "300",
           "_color": "255 128 0"}
    path = write_level(tmp_path, grid_level(g, entities=[ent]))
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    lit = read_lit(path.with_suffix(".lit"))
    assert len(lit) == len(bsp.lighting)
    _pts, vals, cols = floor_luxels(bsp, 64.0, lit)
    bright = cols[:, 0] > 20
    assert bright.sum() > 50
    c = cols[bright].astype(float)
    assert np.all(np.abs(c[:, 1] - c[:, 0] * 128 / 255) <= 1.01)
    assert np.all(c[:, 2] == 0)
    assert np.all(vals[bright] == c.max(axis=1))     # the 8-bit map: brightest channel


def _glow_room():
    g = room(6, 6, 3)

    def tex(idx, axis, normal_sign):
        return "glow1" if axis == 2 and normal_sign < 0 else "wall"   # ceiling faces
    return g, tex


def test_glowing_texture_lights_closed_room(tmp_path):
    g, tex = _glow_room()
    path = write_level(tmp_path, grid_level(g, texture_of=tex))
    dark = tmp_path / "dark.bsp"
    shutil.copy(path, dark)
    light_bsp(dark, bounce=0)
    _p, dark_vals, _ = floor_luxels(read_bsp(dark), 64.0)
    assert dark_vals.max() == 0              # no light entity, no lights file: black

    (tmp_path / "lights.rad").write_text("// ceiling panels\nGLOW1 255 255 255 300\n")
    res = light_bsp(path, bounce=0)
    assert res.glow_patches > 0
    pts, vals, _ = floor_luxels(read_bsp(path), 64.0)
    middle = (np.abs(pts[:, 0] - 256) < 100) & (np.abs(pts[:, 1] - 256) < 100)
    assert vals[middle].min() > 40            # lit from the whole ceiling
    assert vals[middle].mean() > vals[~middle].mean()   # brighter under the middle
    # an explicit lights file replaces lights.rad
    other = tmp_path / "other.rad"
    other.write_text("nothing 255 255 255 300\n")
    light_bsp(path, bounce=0, lights_file=other)
    _p, vals2, _ = floor_luxels(read_bsp(path), 64.0)
    assert vals2.max() == 0


def _corner_level():
    # Two rooms joined by an L-shaped corridor: the light is in room A, and room B's far
    # floor sees nothing that the light sees directly but walls that it lights.
    g = np.zeros((14, 14, 4), int)
    g[1:6, 1:6, 1:3] = E        # room A
    g[6:9, 2:4, 1:3] = E        # corridor east
    g[7:9, 4:12, 1:3] = E       # corridor north
    g[9:13, 9:13, 1:3] = E      # room B
    ent = {"classname": "light", "origin": "300 192 96", "light": "800"}
    return g, ent


def test_bounce_lights_round_the_corner(tmp_path):
    g, ent = _corner_level()
    p0 = write_level(tmp_path, grid_level(g, entities=[ent]), "nobounce")
    p1 = tmp_path / "bounce.bsp"
    shutil.copy(p0, p1)
    r0 = light_bsp(p0, bounce=0)
    r1 = light_bsp(p1, bounce=1)
    assert r0.bounce_patches == 0 and r1.bounce_patches > 0
    _q, v0, _ = floor_luxels(read_bsp(p0), 64.0)
    q, v1, _ = floor_luxels(read_bsp(p1), 64.0)
    # the corridor's north leg, round the corner from room A
    corner = (q[:, 0] > 7 * 64 + 8) & (q[:, 0] < 9 * 64 - 8) & (q[:, 1] > 6 * 64 + 8) \
        & (q[:, 1] < 8 * 64)
    assert corner.sum() > 10
    assert v0[corner].max() == 0
    assert v1[corner].mean() > 1.0
    assert np.all(v1 >= v0)
    # a second bounce adds more
    p2 = tmp_path / "bounce2.bsp"
    shutil.copy(p0, p2)
    light_bsp(p2, bounce=2)
    _q, v2, _ = floor_luxels(read_bsp(p2), 64.0)
    assert v2[corner].sum() > v1[corner].sum()


def test_styles_and_switchable_lights(tmp_path):
    g = room(12, 4, 3)
    ents = [{"classname": "light", "origin": "128 160 128", "light": "300"},
            {"classname": "light", "origin": "700 160 128", "light": "300", "style": "5"},
            {"classname": "light", "origin": "400 160 128", "light": "300",
             "targetname": "switch1"}]
    path = write_level(tmp_path, grid_level(g, entities=ents))
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    styles = {tuple(int(x) for x in s) for s in bsp.faces["styles"]}
    assert (0, 255, 255, 255) in styles
    assert any(5 in s for s in styles) and any(32 in s for s in styles)
    # the switchable light got style 32, written into the entities
    ents_out = bsp.entity_list()
    switch = next(e for e in ents_out if e.get("targetname") == "switch1")
    assert switch["style"] == "32"
    # a face near the style-5 light has that light only in its second map
    for f, world, mono, _c in lightmaps(bsp):
        st = list(bsp.faces[f]["styles"])
        if 5 in st and face_normal(bsp, f)[2] > 0.99 and world[:, 0].min() > 600:
            k = st.index(5)
            assert mono[k].max() > 50
            assert 0 not in st or mono[st.index(0)].max() < mono[k].max()
            assert k == 0                 # the brightest style comes first
            break
    else:
        pytest.fail("no floor face with style 5")


def test_minlight_and_extra(tmp_path):
    g = room(6, 6, 3)
    bsp = grid_level(g, entities=[{"classname": "light", "origin": "100 100 100",
                                   "light": "200"}])
    bsp.entities = bsp.entities.replace('"worldspawn"', '"worldspawn"\n"light" "40"', 1)
    path = write_level(tmp_path, bsp)
    plain = light_bsp(path, bounce=0)
    _p, vals, _ = floor_luxels(read_bsp(path), 64.0)
    assert vals.min() == 20                  # 40 x range 0.5
    r = light_bsp(path, bounce=0, extra=True)
    _p, vals_x, _ = floor_luxels(read_bsp(path), 64.0)
    assert r.luxels == plain.luxels > 0      # four samples a luxel, the same luxels
    assert vals_x.min() == 20
    assert np.corrcoef(vals, vals_x)[0, 1] > 0.99


def _check_offsets(path: Path):
    """Every face's lightmap fits the lump and the .lit; vgio reads the file."""
    vgio_bsp = pytest.importorskip("vgio.quake.bsp")
    bsp = read_bsp(path)
    lit = read_lit(path.with_suffix(".lit"))
    assert len(lit) == len(bsp.lighting)
    total = 0
    for f in range(len(bsp.faces)):
        face = bsp.faces[f]
        if face["lightofs"] < 0:
            assert tuple(face["styles"]) == (255, 255, 255, 255)
            continue
        vecs = bsp.texinfo[face["texinfo"]]["vecs"].astype(float)
        pts = bsp.face_vertices(f)
        ext = []
        for a in range(2):
            c = pts @ vecs[a, :3] + vecs[a, 3]
            ext.append(math.ceil(c.max() / 16) - math.floor(c.min() / 16) + 1)
        n = int((face["styles"] != 255).sum())
        assert face["styles"][0] == 0
        size = ext[0] * ext[1] * n
        assert face["lightofs"] + size <= len(bsp.lighting)
        total += size
    assert total == len(bsp.lighting)
    with open(path, "rb") as fh:
        vb = vgio_bsp.Bsp.open(fh)
        assert len(vb.faces) == len(bsp.faces)
        assert bytes(vb.lighting) == bsp.lighting
        assert [f.light_offset for f in vb.faces] == [int(x) for x in bsp.faces["lightofs"]]
        vb.close()


def test_offsets_fit_and_vgio_reads(tmp_path):
    g, ent = _corner_level()
    path = write_level(tmp_path, grid_level(g, entities=[ent]))
    light_bsp(path)
    _check_offsets(path)


def test_cli(tmp_path, capsys):
    g = room(4, 4, 2)
    path = write_level(tmp_path, grid_level(g, entities=[{"classname": "light",
                                                          "origin": "160 160 100"}]))
    assert cli_main(["light", str(path), "--bounce", "0", "--threads", "1", "--quiet"]) == 0
    assert path.with_suffix(".lit").is_file()
    assert len(read_bsp(path).lighting) > 0
    assert cli_main(["light", str(tmp_path / "missing.bsp")]) == 2
    assert "error" in capsys.readouterr().err
    bad = tmp_path / "bad.rad"
    bad.write_text("lamp 1 2\n")
    assert cli_main(["light", str(path), "--lights", str(bad)]) == 2
    assert "bad.rad:1:" in capsys.readouterr().err


def test_relight_reference_level(tmp_path):
    src = CORPUS / "reference_bsp" / "d3_house.bsp"
    if not src.is_file():
        pytest.skip("../shared/corpus not present")
    path = tmp_path / "d3_house.bsp"
    shutil.copy(src, path)
    before = read_bsp(path)
    res = light_bsp(path, bounce=1)
    after = read_bsp(path)
    assert res.lit_faces > 300 and res.rays > 10000
    # geometry is untouched; only light changed
    assert np.array_equal(before.planes, after.planes)
    assert np.array_equal(before.faces["texinfo"], after.faces["texinfo"])
    assert np.frombuffer(after.lighting, np.uint8).max() > 100
    _check_offsets(path)


def _compress_row(bits: np.ndarray) -> bytes:
    """Quake's PVS row compression: zero bytes are run-length coded."""
    raw = np.packbits(bits.astype(np.uint8), bitorder="little").tobytes()
    out = bytearray()
    i = 0
    while i < len(raw):
        if raw[i]:
            out.append(raw[i])
            i += 1
            continue
        j = i
        while j < len(raw) and raw[j] == 0 and j - i < 255:
            j += 1
        out += bytes([0, j - i])
        i = j
    return bytes(out)


def with_vis(bsp: Bsp, sees) -> Bsp:
    """Give the level a PVS: sees(leaf_a, leaf_b) decides each pair of vis leaves."""
    n = int(bsp.models[0]["visleafs"])
    data = bytearray()
    for a in range(1, n + 1):
        row = np.array([sees(a, b) for b in range(1, n + 1)], bool)
        bsp.leaves[a]["visofs"] = len(data)
        data += _compress_row(row)
    bsp.visibility = bytes(data)
    return bsp


def test_pvs_is_used_and_changes_nothing_it_should_not(tmp_path):
    # two rooms side by side, sealed from each other, a light in each
    g = np.zeros((12, 6, 4), int)
    g[1:5, 1:5, 1:3] = E
    g[6:11, 1:5, 1:3] = E
    ents = [{"classname": "light", "origin": "160 160 100", "light": "500"},
            {"classname": "light", "origin": "540 160 100", "light": "500"}]
    plain = write_level(tmp_path, grid_level(g, entities=ents), "plain")
    bsp = grid_level(g, entities=ents)
    mid = [(lf["mins"][0] + lf["maxs"][0]) / 2 for lf in bsp.leaves]

    def same_room(a, b):
        return (mid[a] < 320) == (mid[b] < 320)
    vis = write_level(tmp_path, with_vis(bsp, same_room), "vis")
    r_plain = light_bsp(plain, bounce=1)
    r_vis = light_bsp(vis, bounce=1)
    assert read_bsp(plain).lighting == read_bsp(vis).lighting
    assert r_vis.rays < r_plain.rays            # the PVS spared the rays through the wall
    # with a doorway between the rooms, light passes; a PVS that hides one room from the
    # other stops it, which shows the PVS is what decides
    g[5, 2:4, 1:3] = E
    door = [{"classname": "light", "origin": "420 192 100", "light": "500"}]
    open_path = write_level(tmp_path, grid_level(g, entities=door), "open")
    light_bsp(open_path, bounce=0)
    bsp = grid_level(g, entities=door)
    mid = [(lf["mins"][0] + lf["maxs"][0]) / 2 for lf in bsp.leaves]
    hidden = write_level(tmp_path, with_vis(bsp, lambda a, b: (mid[a] < 320) == (mid[b] < 320)),
                         "hidden")
    light_bsp(hidden, bounce=0)
    q, v_open, _ = floor_luxels(read_bsp(open_path), 64.0)
    _q, v_hidden, _ = floor_luxels(read_bsp(hidden), 64.0)
    room_a = q[:, 0] < 4 * 64 - 8          # faces that do not touch the doorway
    assert v_open[room_a].max() > 50
    assert v_hidden[room_a].max() == 0
    assert np.array_equal(v_open[~room_a & (q[:, 0] > 6 * 64 + 8)],
                          v_hidden[~room_a & (q[:, 0] > 6 * 64 + 8)])


def test_sky_dome_lights_walls_the_sun_misses(tmp_path):
    # open-topped room under sky; the sun is straight down, so walls get only the dome
    g = room(6, 6, 3)
    g[1:-1, 1:-1, -1] = K
    bsp = grid_level(g)
    bsp.entities = unparse_entities([{"classname": "worldspawn", "_sunlight": "100",
                                      "_sunlight2": "200"}])
    path = write_level(tmp_path, bsp)
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    pts, floor, _ = floor_luxels(bsp, 64.0)
    walls = []
    for f, _world, mono, _c in lightmaps(bsp):
        if abs(face_normal(bsp, f)[2]) < 0.01:
            walls.append(mono[0])
    walls = np.concatenate(walls)
    middle = (np.abs(pts[:, 0] - 256) < 40) & (np.abs(pts[:, 1] - 256) < 40)
    corner = (np.abs(pts[:, 0] - 72) < 10) & (np.abs(pts[:, 1] - 72) < 10)
    assert walls.min() > 0                       # every wall luxel sees some of the dome
    assert floor[middle].min() > floor[corner].max()   # the middle sees more of the sky
    assert floor[middle].max() <= 0.5 * (100 + 200) + 1


def test_compiled_map_pillar_shadow(tmp_path):
    """A level from a .map through `brushwork bsp`: the pillar's shadow where geometry says."""
    from brushwork.bsp.compile import compile_map

    src = Path(__file__).resolve().parent / "data" / "light_pillar.map"
    map_path = tmp_path / src.name
    shutil.copy(src, map_path)
    res = compile_map(map_path)
    path = Path(res.bsp_path)
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    lp = np.array([96.0, 256.0, 128.0])
    lo, hi = np.array([224.0, 224.0, 0.0]), np.array([288.0, 288.0, 256.0])
    pts, vals, _ = floor_luxels(bsp, 0.0)
    shadowed = lit = 0
    for p, v in zip(pts, vals):
        if not (8 < p[0] < 504 and 8 < p[1] < 504) or np.all((p >= lo - 1) & (p <= hi + 1)):
            continue
        grown = _segment_hits_box(p, lp, lo - 1.0, hi + 1.0)
        if grown != _segment_hits_box(p, lp, lo + 1.0, hi - 1.0):
            continue
        d = np.linalg.norm(lp - p)
        expect = expected_linear(500, d, (lp[2] - p[2]) / d)
        if grown:
            assert v == 0, (p, v)
            shadowed += 1
        else:
            assert abs(v - expect) <= max(0.02 * expect, 1.0), (p, v, expect)
            lit += 1
    assert shadowed > 30 and lit > 300
    light_bsp(path, bounce=1, extra=True)
    _check_offsets(path)


def test_glowing_liquid_without_lightmap_still_emits(tmp_path):
    g = room(6, 6, 3)

    def tex(idx, axis, normal_sign):
        return "*lava1" if axis == 2 and normal_sign > 0 else "wall"   # the floor is lava
    path = write_level(tmp_path, grid_level(g, texture_of=tex))
    (tmp_path / "lights.rad").write_text("*LAVA1 255 100 0 200\n")
    res = light_bsp(path, bounce=0, glow_mode="area")
    bsp = read_bsp(path)
    assert res.glow_patches > 0
    lit = read_lit(path.with_suffix(".lit"))
    ceiling = []
    for f, _world, _mono, col in lightmaps(bsp, lit):
        if face_normal(bsp, f)[2] < -0.99:
            ceiling.append(col[0])
    ceiling = np.concatenate(ceiling).astype(float)
    assert ceiling[:, 0].min() > 10                       # lit from below
    assert np.all(ceiling[:, 1] <= ceiling[:, 0] * 100 / 255 + 1)   # in the lava's colour
    lava_ti = {i for i in range(len(bsp.texinfo)) if bsp.texinfo[i]["flags"] & TEX_SPECIAL}
    assert all(bsp.faces[f]["lightofs"] == -1 for f in range(len(bsp.faces))
               if bsp.faces[f]["texinfo"] in lava_ti)


def test_sun_entity(tmp_path):
    # ericw-tools' `_sun 1` light entity: a sun in its mangle's direction, in its colour
    g = room(8, 8, 3)
    g[3:5, 3:5, -1] = K
    ents = [{"classname": "light", "origin": "100 100 100", "light": "160", "_sun": "1",
             "mangle": "0 -90 0", "_color": "0 255 0"}]
    path = write_level(tmp_path, grid_level(g, entities=ents))
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    pts, vals, cols = floor_luxels(bsp, 64.0, read_lit(path.with_suffix(".lit")))
    under = ((pts[:, 0] > 3 * 64 + 1) & (pts[:, 0] < 5 * 64 - 1)
             & (pts[:, 1] > 3 * 64 + 1) & (pts[:, 1] < 5 * 64 - 1))
    assert np.all(cols[under][:, 1] == 80) and np.all(cols[under][:, [0, 2]] == 0)
    assert vals[~under].max() <= vals[under].min()


def test_light_reaches_under_water_despite_the_pvs(tmp_path):
    # the lower cell layer is water; Quake's PVS keeps air and water leaves apart
    g = room(6, 6, 3)
    g[1:-1, 1:-1, 1] = W
    ents = [{"classname": "light", "origin": "224 224 200", "light": "400"}]
    bsp = grid_level(g, entities=ents)
    wet = [lf["contents"] == WATER for lf in bsp.leaves]
    path = write_level(tmp_path, with_vis(bsp, lambda a, b: wet[a] == wet[b]))
    light_bsp(path, bounce=0)
    _pts, vals, _ = floor_luxels(read_bsp(path), 64.0)
    assert vals.max() > 50


def test_matches_the_original_tools_on_d3(tmp_path):
    """d3_house's reference lighting came from the original tools with a range scale of 1:
    relit with `_range 1`, our luxels agree with theirs."""
    src = CORPUS / "reference_bsp" / "d3_house.bsp"
    if not src.is_file():
        pytest.skip("../shared/corpus not present")
    ref = read_bsp(src)
    bsp = read_bsp(src)
    bsp.entities = bsp.entities.replace('"classname" "worldspawn"',
                                        '"classname" "worldspawn"\n"_range" "1"', 1)
    path = tmp_path / "d3.bsp"
    write_bsp(path, bsp)
    light_bsp(path, bounce=0)
    ours = read_bsp(path)
    a = np.frombuffer(ref.lighting, np.uint8).astype(float)
    b = np.frombuffer(ours.lighting, np.uint8).astype(float)
    ratios = []
    for f, _world, mono, _c in lightmaps(ours):
        ofs = int(ref.faces[f]["lightofs"])
        if ofs < 0:
            continue
        theirs = a[ofs:ofs + mono.shape[1]]
        mine = mono[0]
        keep = (theirs > 20) & (theirs < 250) & (mine > 10)
        ratios.append(theirs[keep] / mine[keep])
    ratios = np.concatenate(ratios)
    assert len(ratios) > 5000 and b.max() > 200
    assert np.median(ratios) == pytest.approx(1.0, abs=0.02)
    assert np.mean(np.abs(ratios - 1) < 0.1) > 0.9


def test_unlit_faces_get_no_lightmap_and_compare_scores(tmp_path):
    """Two sealed rooms, a light in one: the dark room's faces get no lightmap (drawn black,
    as ericw-tools leaves them); a lighting compared with itself agrees everywhere and one
    made darker is scored so."""
    from brushwork.light.compare import compare_lightmaps

    g = np.zeros((12, 6, 4), int)
    g[1:5, 1:5, 1:3] = E
    g[7:11, 1:5, 1:3] = E
    ent = {"classname": "light", "origin": "192 192 128", "light": "300"}
    path = write_level(tmp_path, grid_level(g, entities=[ent]))
    light_bsp(path, bounce=0)
    bsp = read_bsp(path)
    for f in range(len(bsp.faces)):
        x = bsp.face_vertices(f)[:, 0].mean()
        assert (bsp.faces[f]["lightofs"] >= 0) == (x < 6 * 64), f
    same = compare_lightmaps(bsp, bsp)
    assert same.within8 == 1.0 and same.mean_ratio == 1.0 and same.correlation > 0.999
    dark = read_bsp(path)
    dark.lighting = (np.frombuffer(bsp.lighting, np.uint8) // 2).tobytes()
    half = compare_lightmaps(dark, bsp)
    assert half.mean_ratio == pytest.approx(0.5, abs=0.02) and half.within8 < 0.9


def _walk_cases(bsp: Bsp, seed: int, trials: int):
    """Random lights and sample boxes in the open cells of a level, with first_hit's answer
    for rays from the box's corners and from random points inside it."""
    from brushwork.geometry.bsputil import leaf_at, tree_arrays

    tree = tree_arrays(bsp)
    head = int(bsp.models[0]["headnode"][0])
    lo = np.asarray(bsp.models[0]["mins"], float)
    hi = np.asarray(bsp.models[0]["maxs"], float)
    rng = np.random.default_rng(seed)

    def open_point():
        while True:
            p = rng.uniform(lo, hi)
            if bsp.leaves["contents"][leaf_at(tree, head, *p)] == EMPTY:
                return p

    for _ in range(trials):
        light = open_point()
        mid = open_point()
        half = rng.uniform(0.0, 48.0, 3) * (rng.random(3) < 0.8)
        box0, box1 = mid - half, mid + half
        corners = np.array([[(box0, box1)[(k >> a) & 1][a] for a in range(3)] for k in range(8)])
        points = np.concatenate([corners, rng.uniform(box0, box1, (24, 3)), [mid]])
        yield tree, head, light, box0, box1, points


def test_bundle_walks_answer_as_the_rays_would():
    """One walk of the hull of a light and a box of samples stands for all their rays in
    the gather kernel: it may only say "all clear" or "all stopped" when first_hit says so
    for every ray (same bytes as ray by ray). Boxes are axis-aligned or turned as a face's
    (kernels.face_axes); the pool is once plain water, once sealed (rays stop at its
    surface), where the dark walk also counts leaves of the other medium than the light's."""
    from brushwork.geometry.bsputil import leaf_at
    from brushwork.geometry.raytrace import SEALED_LIQUID, STACK_DEPTH, common_node, first_hit
    from brushwork.light import kernels as LK

    g = np.zeros((9, 9, 5), int)
    g[1:8, 1:8, 1:4] = E
    g[3:5, 4, 1:4] = S            # a wall across the room
    g[6, 2, 1:3] = S              # a pillar
    g[2, 6, 1:2] = S              # a step
    g[5, 6, 4] = K                # a hole to the sky
    g[1:3, 1:3, 1] = W            # a pool
    bsp = grid_level(g)
    sn = np.empty(2 * STACK_DEPTH, np.int32)
    sf = np.empty(2 * STACK_DEPTH)
    corners = np.empty((8, 3))
    none = np.zeros(0, np.int64)
    rng = np.random.default_rng(5)
    told = {"clear": 0, "dark": 0, "neither": 0, "deeper": 0, "turned": 0, "sealed dark": 0}
    for sealed in (False, True):
        for tree, head, light, b0, b1, _points in _walk_cases(bsp, 3 + sealed, 1500):
            if sealed:
                contents = tree[4].copy()
                contents[contents == WATER] = SEALED_LIQUID
                tree = (*tree[:4], contents)
            axes = np.eye(3)
            if rng.random() < 0.5:
                LK.face_axes(*rng.normal(size=3), axes)
                told["turned"] += 1
            centre = (b0 + b1) / 2
            half = np.abs(axes @ (b1 - b0)) / 2
            signs = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)]) * 2 - 1
            local = np.concatenate([signs, rng.uniform(-1, 1, (24, 3)), [[0, 0, 0]]]) * half
            points = centre + local @ axes
            hits = [first_hit(tree, head, *p, *light, sn, sf) for p in points]
            # walks from the node where the segments part give the same answers
            start = common_node(tree, head, *light, centre, axes, half, LK.BUNDLE_MARGIN)
            assert [first_hit(tree, start, *p, *light, sn, sf) for p in points] == hits
            told["deeper"] += start != head
            for (c, frac, plane), p in zip(hits, points):
                if c != 0 and plane >= 0:   # the ray enters the blocking leaf across `plane`
                    x = p + frac * (light - p)
                    assert abs(bsp.planes["normal"][plane] @ x - bsp.planes["dist"][plane]) \
                        < 1e-6
            if LK.bundle_clear(tree, start, none, -1, *light, centre, axes, half, sn, sf):
                assert all(c == 0 for c, _f, _p in hits)
                told["clear"] += 1
                continue
            c, _f, plane = hits[-1]
            medium = LK._medium(tree[4][leaf_at(tree, head, *light)])
            if c != 0 and plane >= 0 and LK.bundle_dark(tree, start, plane, *light, centre,
                                                        axes, half, sn, corners, medium):
                assert all(c != 0 for c, _f, _p in hits)
                told["dark"] += 1
                told["sealed dark"] += sealed
                continue
            told["neither"] += 1
    assert min(told.values()) > 100, told


def test_sun_bundles_answer_as_the_rays_would():
    """A face's parallel rays to a sun: `sun_dark` may only say "all meet solid before sky"
    when first_hit says so for every ray, `sun_lit` "all meet sky first" only when it
    says that, and the walks from `prism_node` give the same answers as from the head."""
    from brushwork.geometry.raytrace import STACK_DEPTH, first_hit, prism_node
    from brushwork.light import kernels as LK

    g = np.zeros((9, 9, 6), int)
    g[1:8, 1:8, 1:4] = E
    g[3:5, 4, 1:4] = S            # a wall across the room
    g[6, 2, 1:3] = S              # a pillar
    g[2:7, 2:7, 4] = E            # a loft above
    g[4, 4, 4] = S
    g[2:4, 5:7, 5] = K            # a skylight over the loft
    g[6, 6, 4] = K                # a hole to the sky in the ceiling
    bsp = grid_level(g)
    sn = np.empty(2 * STACK_DEPTH, np.int32)
    sf = np.empty(2 * STACK_DEPTH)
    corners = np.empty((8, 3))
    rng = np.random.default_rng(7)
    told = {"dark": 0, "lit": 0, "neither": 0, "deeper": 0}
    for tree, head, _light, b0, b1, _points in _walk_cases(bsp, 11, 2000):
        axes = np.eye(3)
        if rng.random() < 0.5:
            LK.face_axes(*rng.normal(size=3), axes)
        centre = (b0 + b1) / 2
        half = np.abs(axes @ (b1 - b0)) / 2
        v = rng.normal(size=3)
        v[2] = abs(v[2]) + 0.2
        w = v / np.linalg.norm(v) * 4096.0
        signs = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)]) * 2 - 1
        local = np.concatenate([signs, rng.uniform(-1, 1, (24, 3)), [[0, 0, 0]]]) * half
        points = centre + local @ axes
        hits = [first_hit(tree, head, *p, *(p + w), sn, sf) for p in points]
        top = prism_node(tree, head, centre, axes, half, *w, LK.BUNDLE_MARGIN)
        assert [first_hit(tree, top, *p, *(p + w), sn, sf) for p in points] == hits
        told["deeper"] += top != head
        c, _f, plane = hits[-1]
        if c == SOLID and plane >= 0 and LK.sun_dark(tree, top, plane, *w, centre, axes,
                                                     half, sn, sf, corners):
            assert all(h != SKY for h, _f, _p in hits)
            told["dark"] += 1
            continue
        if c == SKY and plane >= 0 and LK.sun_lit(tree, top, plane, *w, centre, axes, half,
                                                  sn, sf, corners, np.zeros(0, np.int64), -1):
            assert all(h == SKY for h, _f, _p in hits)
            told["lit"] += 1
            continue
        told["neither"] += 1
    # few boxes here see the sky whole through its small openings
    assert told["lit"] > 10, told
    assert min(v for k, v in told.items() if k != "lit") > 100, told


def test_leaf_boxes_hold_their_leaves():
    """`raytrace.leaf_boxes` may make a leaf's box larger than the leaf, never smaller:
    every point lies in the box of the leaf that holds it (a level with slanted planes)."""
    from brushwork.geometry.bsputil import leaf_at, tree_arrays
    from brushwork.geometry.raytrace import leaf_boxes

    path = CORPUS / "reference_bsp" / "ericw" / "d7_lq_e0m1.unlit.bsp"
    if not path.exists():
        pytest.skip("corpus level missing")
    bsp = read_bsp(path)
    tree = tree_arrays(bsp)
    head = int(bsp.models[0]["headnode"][0])
    lo, hi = leaf_boxes(tree, head)
    slanted = ~np.any(np.abs(tree[2]) == 1.0, axis=1)
    assert slanted[tree[0]].any()
    rng = np.random.default_rng(3)
    m0 = bsp.models[0]
    points = rng.uniform(np.asarray(m0["mins"], float) - 64, np.asarray(m0["maxs"], float) + 64,
                         (20000, 3))
    leaves = np.array([leaf_at(tree, head, *p) for p in points])
    assert np.all(points >= lo[leaves] - 1e-9) and np.all(points <= hi[leaves] + 1e-9)
    # and they are boxes, not all space: most open leaves' are finite (the rest lie
    # against the level's slanted outer walls)
    open_ = np.flatnonzero(tree[4] != SOLID)
    assert np.isfinite(hi[open_] - lo[open_]).all(axis=1).mean() > 0.5


def _joined_pvs(g: np.ndarray, tree: tuple, head: int) -> np.ndarray:
    """A PVS for a grid level: the empty leaves joined through empty cells see each other."""
    from brushwork.geometry.bsputil import leaf_at

    cont = tree[4]
    nleaves = len(cont)
    cell_leaf = {idx: leaf_at(tree, head, *((np.array(idx) + 0.5) * 64.0))
                 for idx in np.ndindex(g.shape)}
    group = list(range(nleaves))

    def find(a):
        while group[a] != a:
            a = group[a]
        return a

    for idx in np.ndindex(g.shape):
        if g[idx] != E:
            continue
        for axis in range(3):
            nb = list(idx)
            nb[axis] += 1
            nb = tuple(nb)
            if nb[axis] < g.shape[axis] and g[nb] == E:
                group[find(cell_leaf[idx])] = find(cell_leaf[nb])
    rows = np.zeros((nleaves, (nleaves + 7) // 8), np.uint8)
    for a in range(1, nleaves):
        for b in range(1, nleaves):
            if cont[a] == EMPTY and cont[b] == EMPTY and find(a) == find(b):
                rows[a, (b - 1) >> 3] |= 1 << ((b - 1) & 7)
    return rows


def test_sunless_faces_see_no_sky():
    """Faces that `sunless_faces` passes over get no sun: every ray from their samples,
    whatever the sun's direction, meets solid before sky. A closed room next to a yard
    under the sky, with a PVS that lets each leaf see every leaf it is joined to."""
    from brushwork.geometry.bsputil import leaf_at, tree_arrays
    from brushwork.geometry.raytrace import STACK_DEPTH, first_hit
    from brushwork.light.lights import sky_edges, sunless_faces

    g = np.zeros((12, 7, 6), int)
    g[1:5, 1:6, 1:4] = E          # a yard
    g[1:5, 1:6, 4] = K            # under the sky
    g[2, 3, 1:3] = S              # a pillar in it
    g[6:11, 1:6, 1:4] = E         # a closed room
    g[8, 2:5, 1:3] = S            # a low wall across it
    bsp = grid_level(g)
    tree = tree_arrays(bsp)
    head = int(bsp.models[0]["headnode"][0])
    cont = tree[4]
    rows = _joined_pvs(g, tree, head)
    rng = np.random.default_rng(5)
    points = []
    while len(points) < 400:
        p = rng.uniform((64, 64, 64), (704, 384, 256))
        if cont[leaf_at(tree, head, *p)] == EMPTY:
            points.append(p)
    points = np.array(points)
    leaf = np.array([leaf_at(tree, head, *p) for p in points])
    first = np.arange(0, 400, 4)
    count = np.full(100, 4)
    dark = sunless_faces(tree, sky_edges(tree, head), rows, leaf, first, count)
    in_room = points[first, 0] > 6 * 64
    assert dark.any() and not dark.all()
    assert not dark[~in_room].any()
    sn = np.empty(2 * STACK_DEPTH, np.int32)
    sf = np.empty(2 * STACK_DEPTH)
    for j in np.flatnonzero(dark):
        for p in points[first[j]:first[j] + 4]:
            for _ in range(20):
                v = rng.normal(size=3)
                v[2] = abs(v[2]) + 0.05
                e = p + v / np.linalg.norm(v) * 4096.0
                assert first_hit(tree, head, *p, *e, sn, sf)[0] != SKY


def test_sun_reach_passes_over_only_dark_suns():
    """`kernels.gather_sun` passes over a face's rays to a sun without tracing them where
    `lights.sun_reach` shows that they cannot leave empty space: the same light as when
    every ray is traced, and the passed rays all meet solid before sky. A yard under the
    sky and a roofed hall off it: the hall's rays to suns on its far side are passed
    over, its rays out through the yard traced."""
    from brushwork.geometry.bsputil import leaf_at, tree_arrays
    from brushwork.geometry.raytrace import STACK_DEPTH, first_hit
    from brushwork.light import kernels as LK
    from brushwork.light.lights import sky_edges, sun_grid, sun_reach

    g = np.zeros((12, 7, 6), int)
    g[1:5, 1:6, 1:4] = E          # a yard
    g[1:5, 1:6, 4] = K            # under the sky
    g[5:11, 1:6, 1:3] = E         # a hall off it, under a roof
    g[7, 3, 1:3] = S              # a pillar in the hall
    bsp = grid_level(g)
    tree = tree_arrays(bsp)
    head = int(bsp.models[0]["headnode"][0])
    cont = tree[4]
    rows = _joined_pvs(g, tree, head)
    rng = np.random.default_rng(3)
    pos = []
    while len(pos) < 60 * 9:
        c = rng.uniform((72, 72, 72), (690, 380, 180))
        p = c + rng.uniform(-12, 12, (9, 3))
        if all(cont[leaf_at(tree, head, *q)] == EMPTY for q in p):
            pos.extend(p)
    pos = np.array(pos)
    leaf = np.array([leaf_at(tree, head, *q) for q in pos], np.int64)
    ng = 60
    first = np.arange(0, 9 * ng, 9, dtype=np.int64)
    count = np.full(ng, 9, np.int64)
    v = rng.normal(size=(40, 3))
    v[:, 2] = np.abs(v[:, 2]) + 0.3
    suns = np.zeros((40, LK.S_COLS))
    suns[:, :3] = v / np.linalg.norm(v, axis=1)[:, None]
    suns[:, LK.S_VALUE] = 1.0 + np.arange(40)
    suns[:, LK.S_R:LK.S_B + 1] = 1.0
    skydist = 8192.0
    none = np.zeros(0, np.int64)
    reach = sun_reach(tree, sky_edges(tree, head), rows, none)
    reach = reach + sun_grid(reach[2], suns[:, :3])
    normal = np.tile([0.0, 0.0, 1.0], (len(pos), 1))
    outs = []
    for s_leaf in (leaf, none):
        out = np.zeros((1, len(pos), 3))
        LK.gather_sun(np.arange(ng, dtype=np.int64), first, count, normal, pos, suns, skydist,
                      tree, head, none, np.full(ng, -1, np.int64), np.zeros(ng, np.uint8),
                      np.zeros(ng, np.uint8), np.zeros(0), 1.0, 1.0, s_leaf, reach, out,
                      np.zeros(ng, np.int64))
        outs.append(out)
    assert np.array_equal(outs[0], outs[1])

    # the pairs passed over: the sweep of the face's box meets no box its leaves reach
    known, e_leaf, t_box, _m, pvs = reach[:5]
    sn = np.empty(2 * STACK_DEPTH, np.int32)
    sf = np.empty(2 * STACK_DEPTH)
    passed = 0
    lit_faces = set()
    for j in range(ng):
        p = pos[first[j]:first[j] + 9]
        boxes = t_box[[t for t in range(len(t_box))
                       if any(LK._leaf_sees(pvs, lf, e_leaf[t])
                              for lf in set(leaf[first[j]:first[j] + 9]))]]
        assert known[leaf[first[j]:first[j] + 9]].all()
        for si in range(40):
            w = suns[si, :3] * skydist
            ts = np.linspace(0.0, 1.0, 4001)
            sweep_lo = p.min(axis=0)[None, :] + np.minimum(0.0, ts[:, None] * w)
            sweep_hi = p.max(axis=0)[None, :] + np.maximum(0.0, ts[:, None] * w)
            near = ((sweep_lo[:, None, :] <= boxes[None, :, 3:] + 64.0)
                    & (sweep_hi[:, None, :] >= boxes[None, :, :3] - 64.0)).all(axis=2).any()
            hits = [first_hit(tree, head, *q, *(q + w), sn, sf)[0] for q in p]
            if SKY in hits:
                lit_faces.add(j)
            if not near:
                passed += 1
                assert SKY not in hits
    assert passed > 0 and lit_faces


def test_sun_grid_holds_every_box_a_face_sweep_meets():
    """Of a face's boxes of sky (those whose empty leaf its leaves see), `kernels.gather_sun`
    tries only those in the cells of `lights.sun_grid` under the face's shadow: every one
    that the face's box, swept toward the sun, meets must be among them (a box open to the
    void on one side too), and far fewer than all must be tried."""
    from brushwork.light import kernels as LK
    from brushwork.light.lights import sun_grid

    rng = np.random.default_rng(5)
    nb, nleaf = 3000, 40
    lo = rng.uniform(-4000, 4000, (nb, 3))
    box = np.concatenate([lo, lo + rng.uniform(1, 600, (nb, 3))], axis=1)
    box[7, 0] = box[8, 2] = -np.inf         # boxes of leaves open to the void
    box[9, 4] = np.inf
    e_leaf = rng.integers(1, nleaf, nb)
    e_leaf[:40] = -1                         # an edge no PVS row holds: seen from all
    pvs = rng.integers(0, 256, (nleaf, (nleaf + 7) // 8)).astype(np.uint8)
    dirs = rng.normal(size=(24, 3))
    dirs[3] = (0.0, 0.0, 1.0)               # straight up, and along an axis
    dirs[4] = (1.0, 0.0, 0.0)
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    axes, glo, inv, start, items = sun_grid(box, dirs)
    gdim = int(round(np.sqrt(start.shape[1] - 1)))
    seen = np.full(nb, -1, np.int64)
    near = np.empty((6, nb))
    asked = tried = met = owned = 0
    for _ in range(80):
        alo = rng.uniform(-4500, 4500, 3)
        ahi = alo + rng.uniform(0, 300, 3)
        fl = rng.choice(np.arange(1, nleaf), size=int(rng.integers(1, 4)), replace=False)
        e = np.maximum(e_leaf, 1) - 1
        bits = (pvs[fl][:, e >> 3] >> (e & 7).astype(np.uint8)) & 1
        mine = (e_leaf < 0) | (bits > 0).any(axis=0) | np.isin(e_leaf, fl)
        d = np.concatenate([box[:, :3] - ahi, box[:, 3:] - alo], axis=1)
        for si in range(len(dirs)):
            w = dirs[si] * 9000.0
            n = LK._grid_boxes(axes, glo, inv, start, items, gdim, si, alo, ahi,
                               fl.astype(np.int64), len(fl), e_leaf, pvs, seen, asked, box,
                               near)
            # the sweep meets box t where some t of 0..1 falls in its range on each axis
            t0, t1 = np.zeros(nb), np.ones(nb)
            with np.errstate(divide="ignore", invalid="ignore"):
                for k in range(3):
                    if w[k] != 0.0:
                        a, b = (d[:, k], d[:, 3 + k]) if w[k] > 0 else (d[:, 3 + k], d[:, k])
                        t0, t1 = np.maximum(t0, a / w[k]), np.minimum(t1, b / w[k])
                    else:
                        t1 = np.where((d[:, k] > 0) | (d[:, 3 + k] < 0), -1.0, t1)
            want = np.flatnonzero(mine & (t0 <= t1 + 1e-9))
            got = {tuple(c) for c in near[:, :n].T}
            assert all(tuple(d[t]) in got for t in want) and n <= mine.sum()
            assert LK._sweeps_meet(near, n, *w) == (len(want) > 0)
            asked += 1
            tried += n
            owned += mine.sum()
            met += len(want) > 0
    assert 0 < met < asked and tried < 0.25 * owned


def test_faint_patch_lights_are_passed_only_when_every_sample_would_be():
    """`kernels._too_faint` lets the gather pass a face's samples by for a bounce or area
    light only when each of them, worked out as the gather does, gets less than the gate."""
    from brushwork.light import kernels as LK

    rng = np.random.default_rng(11)
    said = 0
    for trial in range(3000):
        formula = LK.F_BOUNCE if trial % 2 else LK.F_AREA
        value = float(rng.uniform(1, 5000))
        atten = float(rng.uniform(0.5, 2))
        area = float(rng.uniform(16, 4096))
        gate = float(rng.choice([0.1, 1.0, 5.0]))
        light = rng.uniform(-300, 300, 3)
        en = rng.normal(size=3)
        en /= np.linalg.norm(en)
        n = rng.normal(size=3)
        if trial % 3 == 0:
            n = np.eye(3)[trial % 9 // 3] * rng.choice([-1, 1])
        n /= np.linalg.norm(n)
        centre = rng.uniform(-300, 300, 3)
        pts = centre + rng.uniform(-40, 40, (30, 3)) * (rng.random(3) < 0.7)
        flo, fhi = pts.min(axis=0), pts.max(axis=0)
        cmax = float(rng.uniform(0.2, 1))
        if not LK._too_faint(formula, value, atten, area, cmax, gate, *light, *en, flo, fhi,
                             True, *n):
            continue
        said += 1
        for p in pts:
            d = light - p
            dist = math.sqrt(d @ d)
            r = d / dist
            cos_r = r @ n
            cos_e = -(r @ en)
            if cos_r <= 0 or cos_e <= 0:
                continue
            if formula == LK.F_AREA:
                add = value * area * cos_e * cos_r / (math.pi * dist * dist + area)
            else:
                dd = max(dist * atten, LK.LF_SCALE)
                add = value * cos_e * cos_r / (dd * dd)
            assert add * cmax < gate
    assert said > 300


def test_only_solid_casters_bounce_as_in_the_reference():
    """The reference's bounce passes light on only from the faces its rays stop at as solid:
    the world's and `_shadow 1` models' faces, never a door's, a fence's or the world's
    water, which would light the rooms about them."""
    from brushwork.light.compile import solid_casters
    from brushwork.light.surfaces import texture_names

    names = ["wall", "{fence", "*water", "SKIP", "door"]
    miptex = np.array([0, 1, 2, 3, 4, 4, 2, -1])
    fmodel = np.array([0, 0, 0, 0, 1, 2, 2, 0])
    shadow = np.array([False, False, True])      # model 2 has `_shadow 1`
    got = solid_casters(names, miptex, fmodel, shadow)
    assert got.tolist() == [True, False, False, False, False, True, True, True]
    src = CORPUS / "reference_bsp" / "ericw" / "d6_e1m1.unlit.bsp"
    if not src.is_file():
        pytest.skip("../shared/corpus not present")
    bsp = read_bsp(src)
    model = np.zeros(len(bsp.faces), np.int64)
    for i, m in enumerate(bsp.models):
        model[m["firstface"]:m["firstface"] + m["numfaces"]] = i
    names = texture_names(bsp)
    miptex = bsp.texinfo["miptex"][bsp.faces["texinfo"]]
    got = solid_casters(names, miptex, model, np.zeros(len(bsp.models), bool))
    assert got[model == 0].mean() > 0.9 and not got[model > 0].any()
