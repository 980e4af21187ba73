"""The viewer: scene arrays, lightmap atlas, PVS and frustum culling (no GPU needed), and
screenshots through EGL (skipped when no OpenGL context can be made)."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from brushwork.formats import bspfile
from brushwork.formats.bspfile import Bsp, read_bsp, write_bsp
from brushwork.formats.contents import EMPTY, SOLID, TEX_SPECIAL
from brushwork.formats.miptex import MipTexture, make_mips
from brushwork.geometry.bsputil import decompress_row, load_palette, point_leaf
from brushwork.viewer.camera import Camera
from brushwork.viewer.culling import Culler, boxes_in_frustum, frustum_planes
from brushwork.viewer.level import load_level
from brushwork.viewer.scene import (
    FULLBRIGHT,
    KIND_LIQUID,
    KIND_SKY,
    build_scene,
    face_corners,
    face_extents,
    pack_shelves,
)

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"
REFERENCE = [CORPUS / "reference_bsp" / "d3_house.bsp", CORPUS / "reference_bsp" / "d4_office.bsp"]
ERICW = sorted((CORPUS / "ericw-testmaps" / "compiled").glob("*.bsp"))

PALETTE = load_palette()
WALL_A, WALL_B = 100, 20  # palette indices of the two checker colours of the wall texture


def need_corpus() -> None:
    if not CORPUS.is_dir():
        pytest.skip("../shared/corpus not present")


# A box room written by hand: one empty leaf inside six walls, each with its own light. -------
# Walls by name: (axis, inward normal sign). The camera at the origin looking along +x sees
# the "east" wall (x = +R) head-on.
R = 128
SCALE = 0.25  # texels per unit: 4-unit texels, so a 160-pixel view magnifies them
LM = int(np.ceil(R * SCALE / 16) - np.floor(-R * SCALE / 16) + 1)  # luxels a side
WALLS = {"west": (0, 1), "east": (0, -1), "south": (1, 1), "north": (1, -1),
         "floor": (2, 1), "ceiling": (2, -1)}


def _checker_texture(name: str, a: int = WALL_A, b: int = WALL_B, size: int = 16) -> MipTexture:
    y, x = np.mgrid[0:size, 0:size]
    pix = np.where(((x // 4) + (y // 4)) % 2 == 0, a, b).astype(np.uint8).tobytes()
    return MipTexture(name=name, width=size, height=size, mips=make_mips(size, size, pix))


def _sky_texture() -> MipTexture:
    w, h = 32, 16
    pix = np.zeros((h, w), np.uint8)
    pix[:, w // 2:] = 40  # the far layer: one colour
    pix[:, :w // 2] = 0  # the near layer: see-through everywhere
    return MipTexture(name="sky1", width=w, height=h, mips=make_mips(w, h, pix.tobytes()))


def make_room(light: dict[str, int] | None = None, *, ceiling: str = "wall",
              lit: bool = True) -> Bsp:
    """Six walls around an empty leaf. `light` gives each wall's lightmap value (default 128);
    `ceiling` may be 'sky' or '*water' to put that texture on the ceiling."""
    light = light or {}
    textures = [_checker_texture("wall"), _sky_texture(), _checker_texture("*water", 200, 210)]
    tex_of = {"wall": 0, "sky": 1, "*water": 2}
    bsp = Bsp(version=bspfile.BSP29, textures=textures)
    planes, vertices, texinfo, faces, edges, surfedges = [], [], [], [], [[0, 0]], []
    lighting = bytearray()
    for name, (axis, sign) in WALLS.items():
        normal = np.zeros(3)
        normal[axis] = sign
        # inside: normal . p - (-R) > 0; types 0-2 are for +x, +y, +z normals only
        planes.append((normal, -R, axis if sign > 0 else axis + 3))
        u, v = [(1, 2), (0, 2), (0, 1)][axis]
        # Square corners counter-clockwise about the normal, then reversed: Quake faces are
        # clockwise seen from the front.
        corners = []
        for cu, cv in ((-R, -R), (R, -R), (R, R), (-R, R)):
            p = np.zeros(3)
            p[axis] = -sign * R
            p[u], p[v] = cu, cv
            corners.append(p)
        c = np.array(corners)
        if np.cross(c[1] - c[0], c[2] - c[1]) @ normal > 0:
            c = c[::-1]
        first = len(surfedges)
        base = len(vertices)
        vertices.extend(c)
        for k in range(4):
            edges.append([base + k, base + (k + 1) % 4])
            surfedges.append(len(edges) - 1)
        svec = np.zeros(4)
        tvec = np.zeros(4)
        svec[u] = SCALE
        tvec[v] = -SCALE
        tex = ceiling if name == "ceiling" else "wall"
        special = tex != "wall"
        texinfo.append(((svec, tvec), tex_of[tex], TEX_SPECIAL if special else 0))
        if special or not lit:
            styles, ofs = (255, 255, 255, 255), -1
        else:
            styles, ofs = (0, 255, 255, 255), len(lighting)
            lighting += bytes([light.get(name, 128)]) * (LM * LM)
        faces.append((len(planes) - 1, 0, first, 4, len(texinfo) - 1, styles, ofs))

    bsp.planes = bspfile.empty("planes", len(planes))
    for i, (n, d, t) in enumerate(planes):
        bsp.planes[i] = (n, d, t)
    bsp.vertices = bspfile.empty("vertices", len(vertices))
    bsp.vertices["point"] = np.array(vertices)
    bsp.edges = bspfile.empty("edges", len(edges))
    bsp.edges["v"] = np.array(edges)
    bsp.surfedges = np.array(surfedges, dtype=np.int32)
    bsp.texinfo = bspfile.empty("texinfo", len(texinfo))
    for i, (vecs, miptex, flags) in enumerate(texinfo):
        bsp.texinfo[i] = (np.array(vecs), miptex, flags)
    bsp.faces = bspfile.empty("faces", len(faces))
    for i, f in enumerate(faces):
        bsp.faces[i] = f
    bsp.nodes = bspfile.empty("nodes", 6)
    for i in range(6):
        child = i + 1 if i < 5 else -2  # the last node's front is leaf 1
        bsp.nodes[i] = (i, (child, -1), (-R, -R, -R), (R, R, R), i, 1)
    bsp.leaves = bspfile.empty("leaves", 2)
    bsp.leaves[0] = (SOLID, -1, (0, 0, 0), (0, 0, 0), 0, 0, (0, 0, 0, 0))
    bsp.leaves[1] = (EMPTY, 0, (-R, -R, -R), (R, R, R), 0, 6, (0, 0, 0, 0))
    bsp.marksurfaces = np.arange(6, dtype=np.uint32)
    bsp.visibility = b"\x01"
    bsp.lighting = bytes(lighting)
    bsp.models = bspfile.empty("models", 1)
    bsp.models[0] = ((-R, -R, -R), (R, R, R), (0, 0, 0), (0, 0, 0, 0), 1, 0, 6)
    bsp.entities = ('{\n"classname" "worldspawn"\n}\n{\n"classname" "info_player_start"\n'
                    '"origin" "0 0 -22"\n"angle" "0"\n}\n')
    return bsp


def room_file(tmp_path: Path, name: str = "room", **kw) -> Path:
    path = tmp_path / f"{name}.bsp"
    write_bsp(path, make_room(**kw))
    return path


# GPU-free: culling ----------------------------------------------------------------------------
def test_pvs_row_decodes_zero_runs_and_bit_order():
    # 20 vis leaves -> 3 bytes a row. 0x05 = leaves 1 and 3 (bits 0 and 2); a zero run of 1
    # byte; then 0x08 = leaf 20 (bit 3 of the third byte).
    vis = b"\xff\xff" + b"\x05\x00\x01\x08"
    row = decompress_row(vis, 2, 20)
    assert row.shape == (20,)
    assert list(np.nonzero(row)[0]) == [0, 2, 19]


def test_pvs_unknown_means_everything_visible():
    assert decompress_row(b"\x00\x01", -1, 10).all()
    assert decompress_row(b"", 0, 10).all()
    assert decompress_row(b"\x01", 0, 30).all()  # runs off the end of the lump


def test_room_leaf_and_culling():
    bsp = make_room()
    scene = build_scene(bsp)
    culler = Culler(bsp, scene)
    assert point_leaf(bsp, (0, 0, 0)) == 1
    assert point_leaf(bsp, (500, 0, 0)) == 0  # inside the solid outside the walls
    faces, stats = culler.cull(np.zeros(3), frustum_planes(np.zeros(3), 0, 0, 90, 1.0))
    assert stats.leaf == 1 and stats.leaves == 1
    # Looking at the east wall with a 90 degree view: the west wall behind is cut.
    assert faces[list(WALLS).index("east")]
    assert not faces[list(WALLS).index("west")]


def test_frustum_keeps_boxes_ahead_and_drops_boxes_behind():
    planes = frustum_planes(np.zeros(3), 0.0, 90.0, 90.0, 4 / 3)  # looking along +y
    mins = np.array([[-10, 100, -10], [-10, -200, -10], [500, 100, 0], [-10, 5, -10]], float)
    maxs = mins + 20
    assert boxes_in_frustum(planes, mins, maxs).tolist() == [True, False, False, True]


def test_camera_matrix_puts_forward_at_screen_centre():
    cam = Camera(pos=np.array([10.0, 20.0, 30.0]), pitch=-20.0, yaw=135.0, aspect=1.5)
    forward, right, up = cam.axes()
    clip = cam.view_projection() @ np.append(cam.pos + 100 * forward, 1.0)
    assert abs(clip[0] / clip[3]) < 1e-9 and abs(clip[1] / clip[3]) < 1e-9
    rclip = cam.view_projection() @ np.append(cam.pos + 100 * forward + 10 * right, 1.0)
    uclip = cam.view_projection() @ np.append(cam.pos + 100 * forward + 10 * up, 1.0)
    assert rclip[0] > 0 and uclip[1] > 0  # right is right, up is up on screen


# GPU-free: scene --------------------------------------------------------------------------------
def test_shelf_packing_has_no_overlaps():
    rng = np.random.default_rng(5)
    w = rng.integers(1, 19, 300)
    h = rng.integers(1, 19, 300)
    xs, ys, height = pack_shelves(w, h, 128)
    grid = np.zeros((height, 128), int)
    for x, y, ww, hh in zip(xs, ys, w, h):
        grid[y:y + hh, x:x + ww] += 1
    assert grid.max() == 1
    assert (xs + w <= 128).all()


def test_room_scene_arrays():
    scene = build_scene(make_room({"east": 200}))
    assert len(scene.triangles) == 12  # six quads
    assert scene.drawn_faces == 6
    atlas = scene.lightmaps.atlas
    x, y, w, h = scene.lightmaps.rects[list(WALLS).index("east")]
    assert (w, h) == (LM, LM) == (5, 5)
    assert (atlas[y:y + h, x:x + w] == 200).all()
    wall = scene.textures[0]
    assert tuple(wall.rgba[0, 0, :3]) == tuple(PALETTE[WALL_A])
    assert tuple(wall.rgba[0, 4, :3]) == tuple(PALETTE[WALL_B])
    # Start: info_player_start at eye height, facing its angle.
    assert scene.camera_pos.tolist() == [0.0, 0.0, 0.0] and scene.camera_yaw == 0.0


def test_unlit_room_is_full_bright():
    scene = build_scene(make_room(lit=False))
    assert not scene.lightmaps.lit
    lu = scene.light_uv
    H, W = scene.lightmaps.atlas.shape[:2]
    texels = scene.lightmaps.atlas[(lu[:, 1] * H).astype(int), (lu[:, 0] * W).astype(int)]
    assert (texels == FULLBRIGHT).all()


def test_sky_and_liquid_kinds():
    scene = build_scene(make_room(ceiling="sky"))
    assert scene.textures[1].kind == KIND_SKY
    assert scene.textures[1].front is not None and (scene.textures[1].front[..., 3] == 0).all()
    assert scene.textures[2].kind == KIND_LIQUID


def test_texture_file_beside_level_replaces_embedded(tmp_path):
    from PIL import Image

    path = room_file(tmp_path)
    (tmp_path / "textures").mkdir()
    Image.new("RGB", (32, 32), (1, 250, 3)).save(tmp_path / "textures" / "wall.png")
    level = load_level(path)
    wall = level.scene.textures[0]
    assert wall.source.endswith("wall.png")
    assert tuple(wall.rgba[5, 5]) == (1, 250, 3, 255)
    assert (wall.width, wall.height) == (16, 16)  # coordinates still in the BSP's texels


def test_lit_file_gives_coloured_lightmaps(tmp_path):
    path = room_file(tmp_path)
    bsp = read_bsp(path)
    rgb = np.zeros((len(bsp.lighting), 3), np.uint8)
    rgb[:, 0] = 255
    path.with_suffix(".lit").write_bytes(b"QLIT" + struct.pack("<i", 1) + rgb.tobytes())
    level = load_level(path)
    lm = level.scene.lightmaps
    assert lm.coloured
    x, y, w, h = lm.rects[0]
    assert (lm.atlas[y:y + h, x:x + w] == (255, 0, 0)).all()


@pytest.mark.parametrize("name", ["d3_house.bsp", "d4_office.bsp"])
def test_reference_lightmap_extents_match_the_light_data(name):
    """Each lit face's lightmap, at the size computed from its extents, fills exactly the
    bytes up to the next face's (the original tools align offsets to 4 bytes)."""
    need_corpus()
    bsp = read_bsp(CORPUS / "reference_bsp" / name)
    pos, fid, first = face_corners(bsp)
    _, _, size = face_extents(bsp, pos, fid, first)
    nstyles = (bsp.faces["styles"] != 255).sum(axis=1)
    need = size[:, 0] * size[:, 1] * nstyles
    lit = np.nonzero(bsp.faces["lightofs"] >= 0)[0]
    lit = lit[np.argsort(bsp.faces["lightofs"][lit])]
    gap = np.diff(bsp.faces["lightofs"][lit]) - need[lit[:-1]]
    assert ((gap >= 0) & (gap < 4)).all()
    assert bsp.faces["lightofs"][lit[-1]] + need[lit[-1]] == len(bsp.lighting)
    scene = build_scene(bsp)
    assert scene.lightmaps.bad_faces == 0 and scene.lightmaps.own.sum() == len(lit)


@pytest.mark.parametrize("name", ["d3_house.bsp", "d4_office.bsp"])
def test_reference_pvs_cuts_faces(name):
    need_corpus()
    level = load_level(CORPUS / "reference_bsp" / name)
    cam = Camera(pos=level.scene.camera_pos, yaw=level.scene.camera_yaw)
    culled, stats = level.culler.cull(cam.pos, cam.frustum())
    everything, all_stats = level.culler.cull(cam.pos, None, use_pvs=False)
    assert level.bsp.leaves[stats.leaf]["contents"] == EMPTY
    assert stats.faces < all_stats.faces
    assert not (culled & ~everything).any()


# With OpenGL (EGL) ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def gl():
    pytest.importorskip("moderngl", reason="moderngl is not installed (pip install -e '.[view]'):"
                        " no OpenGL to draw with")
    from brushwork.viewer.headless import NoGLContext, create_context

    try:
        ctx = create_context()
    except NoGLContext as exc:
        pytest.skip(f"no OpenGL context: {exc} (install libegl1 libegl-mesa0 libgl1-mesa-dri)")
    yield ctx
    ctx.release()


def shot(gl, path: Path, *, pos=None, angles=(0.0, None), mode="textured", cull=True,
         size=(160, 120), time_s=0.0):
    from brushwork.viewer.headless import Offscreen

    level = load_level(path)
    yaw = level.scene.camera_yaw if angles[1] is None else angles[1]
    cam = Camera(pos=level.scene.camera_pos if pos is None else np.array(pos, float),
                 pitch=angles[0], yaw=yaw)
    off = Offscreen(level, size, ctx=gl)
    img, stats = off.render(cam, mode=mode, cull=cull, time_s=time_s)
    off.fbo.release()
    return img.astype(np.int32), stats


def centre(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    return img[h // 2 - 10:h // 2 + 10, w // 2 - 10:w // 2 + 10].reshape(-1, 3)


def test_lit_wall_brighter_than_wall_in_shadow(gl, tmp_path):
    path = room_file(tmp_path, light={"east": 220, "north": 40})
    east, _ = shot(gl, path, angles=(0, 0))
    north, _ = shot(gl, path, angles=(0, 90))  # +y: the north wall
    assert centre(east).mean() > 2.5 * centre(north).mean()


def test_views_textured_lightmap_texture(gl, tmp_path):
    path = room_file(tmp_path, light={"east": 64})
    textured, stats = shot(gl, path, mode="textured")
    lightmap, _ = shot(gl, path, mode="lightmap")
    texture, _ = shot(gl, path, mode="texture")
    assert stats.faces >= 1 and stats.leaf == 1
    # Light 64 halves the painted colours; the texture-only view shows them as painted.
    a, b = PALETTE[WALL_A].astype(int), PALETTE[WALL_B].astype(int)
    colours = {tuple(c) for c in centre(texture)}
    assert colours <= {tuple(a), tuple(b)} and len(colours) == 2
    assert abs(centre(textured).max(axis=0) - a / 2).max() <= 3
    # The lightmap view loses the texture: one grey everywhere on the wall (64 of 255).
    lm = centre(lightmap)
    assert (lm == lm[0]).all() and abs(lm[0] - 64).max() <= 2
    assert np.abs(textured - lightmap).mean() > 5


def test_level_without_light_draws_full_bright(gl, tmp_path):
    path = room_file(tmp_path, lit=False)
    img, _ = shot(gl, path)
    colours = {tuple(c) for c in centre(img)}
    assert colours == {tuple(PALETTE[WALL_A].astype(int)), tuple(PALETTE[WALL_B].astype(int))}


def test_sky_and_water_are_drawn(gl, tmp_path):
    sky, _ = shot(gl, room_file(tmp_path, "sky", ceiling="sky"), angles=(-89, 0))
    assert (centre(sky) == PALETTE[40]).all()
    water0, _ = shot(gl, room_file(tmp_path, "water", ceiling="*water"), angles=(-89, 0))
    water1, _ = shot(gl, tmp_path / "water.bsp", angles=(-89, 0), time_s=1.0)
    assert np.isin(centre(water0), [PALETTE[200], PALETTE[210]]).all()
    assert np.abs(water0 - water1).sum() > 0  # the surface ripples with time


def test_portals_and_leak_trail_overlays(gl, tmp_path):
    path = room_file(tmp_path)
    path.with_suffix(".prt").write_text("PRT1\n1\n1\n4 0 0 (64 -64 -64) (64 64 -64) "
                                        "(64 64 64) (64 -64 64)\n")
    plain, _ = shot(gl, path, mode="textured")
    portals, _ = shot(gl, path, mode="portals")
    c = centre(portals)
    assert (c[:, 2] > c[:, 0]).all()  # tinted blue where the portal is
    assert np.abs(plain - portals).mean() > 5
    path.with_suffix(".pts").write_text("100 -100 0\n100 100 0\n")
    trail, _ = shot(gl, path, mode="textured")
    red = (trail[..., 0] > 200) & (trail[..., 1] < 80)
    assert red.sum() > 20


def test_wireframe_draws_lines_on_black(gl, tmp_path):
    img, _ = shot(gl, room_file(tmp_path), mode="wireframe")
    dark = (img.sum(axis=2) == 0).mean()
    assert 0.5 < dark < 1.0


def _reference_levels() -> list[Path]:
    return REFERENCE + ERICW


@pytest.mark.parametrize("name", ["d3_house", "d4_office", "q1_cube", "q1_detail_fence2"])
def test_reference_levels_render(gl, name):
    need_corpus()
    path = next((p for p in _reference_levels() if p.stem == name), None)
    if path is None:
        pytest.skip(f"{name}.bsp not in the corpus")
    angles = (60.0, 90.0) if name == "q1_cube" else (0.0, None)
    img, stats = shot(gl, path, angles=angles)
    assert stats.faces > 0
    assert (img.sum(axis=2) > 30).mean() > 0.05  # something lit fills the view
    assert len({tuple(c) for c in img.reshape(-1, 3)[::7]}) > 20


@pytest.mark.parametrize("name", ["d3_house.bsp", "d4_office.bsp"])
def test_reference_culling_agrees_with_drawing_everything(gl, name):
    need_corpus()
    path = CORPUS / "reference_bsp" / name
    culled, cstats = shot(gl, path, size=(320, 240))
    full, fstats = shot(gl, path, size=(320, 240), cull=False)
    assert cstats.faces < fstats.faces
    differ = (np.abs(culled - full).max(axis=2) > 16).mean()
    assert differ < 0.005


# Command line -----------------------------------------------------------------------------------
def test_command_writes_screenshot_and_prints_stats(gl, tmp_path, capsys):
    from PIL import Image

    from brushwork.cli import main

    path = room_file(tmp_path)
    out = tmp_path / "shot.png"
    rc = main(["view", str(path), "--screenshot", str(out), "--size", "96x64",
               "--pos", "0", "0", "0", "--angles", "0", "0", "--mode", "texture", "--nocull"])
    assert rc == 0
    with Image.open(out) as im:
        assert im.size == (96, 64)
    line = capsys.readouterr().out
    assert "ms" in line and "leaf 1" in line and "faces" in line


def test_command_errors_are_one_line(tmp_path):
    bad = tmp_path / "bad.bsp"
    bad.write_bytes(b"IBSP" + b"\0" * 200)
    r = subprocess.run([sys.executable, "-m", "brushwork", "view", str(bad), "--screenshot",
                        str(tmp_path / "x.png")], check=False, capture_output=True,
                       text=True)
    assert r.returncode == 2
    assert "bad.bsp" in r.stderr and "not a Quake BSP" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.png").exists()


def test_window_runs_headless_for_a_few_frames(gl, tmp_path):
    from brushwork.viewer.window import open_window

    level = load_level(room_file(tmp_path, light={"east": 200}))
    cam = Camera(pos=level.scene.camera_pos, yaw=level.scene.camera_yaw)
    try:
        viewer = open_window(level, cam, size=(160, 120), max_frames=3, headless=True)
    except Exception as exc:  # noqa: BLE001 - pyglet's headless EGL window may be missing
        pytest.skip(f"pyglet cannot open a headless window: {exc}")
    assert viewer.frames >= 3
    assert viewer.last_frame is not None and viewer.last_frame.mean() > 10
    assert "leaf 1" in viewer.status()


# Levels compiled by our own stages -------------------------------------------------------------
DATA = Path(__file__).resolve().parent / "data"


def _compile(map_src: Path, folder: Path, *, vis: bool = True, fast: bool = False,
             light: bool = False) -> Path:
    import shutil

    try:
        from brushwork.bsp.compile import compile_map
    except ImportError as exc:
        pytest.skip(f"the bsp stage is not available: {exc}")
    folder.mkdir(parents=True, exist_ok=True)
    dst = folder / map_src.name
    shutil.copyfile(map_src, dst)
    wads = [CORPUS / "wads"] if (CORPUS / "wads").is_dir() else []
    result = compile_map(dst, wadpath=wads)
    assert not result.leaked
    if vis:
        from brushwork.vis.compile import vis_bsp

        vis_bsp(result.bsp_path, fast=fast, threads=1)
    if light:
        from brushwork.light.compile import light_bsp

        light_bsp(result.bsp_path, threads=1)
    return Path(result.bsp_path)


@pytest.fixture(scope="module")
def rooms(tmp_path_factory):
    """tests/data/view_rooms.map compiled twice: bsp + vis, and bsp + vis + light."""
    base = tmp_path_factory.mktemp("rooms")
    unlit = _compile(DATA / "view_rooms.map", base / "unlit")
    lit = _compile(DATA / "view_rooms.map", base / "lit", light=True)
    return unlit, lit


# Room A spans x 0..256, y 0..256, z 0..128 with a light at (200, 128, 100); a corridor leaves
# its east wall at y 96..160, turns north at x 448..512, then east again at y 448..512 to room
# B (x 768..1024, y 352..608).
def test_compiled_rooms_pvs_hides_the_far_room(gl, rooms):
    unlit, _ = rooms
    level = load_level(unlit)
    start = level.scene.camera_pos
    assert start.tolist() == [64.0, 128.0, 46.0]
    faces, _ = level.culler.cull(start, None)  # the PVS alone
    room_b = level.scene.face_mins[:, 0] >= 768
    assert room_b.any() and not (faces & room_b).any()
    culled, cstats = shot(gl, unlit, size=(320, 240))
    full, fstats = shot(gl, unlit, size=(320, 240), cull=False)
    assert cstats.faces < fstats.faces
    assert (np.abs(culled - full).max(axis=2) > 16).mean() < 0.001


def test_compiled_rooms_lit_wall_brighter_than_shadowed_corridor(gl, rooms):
    _, lit = rooms
    near_light, _ = shot(gl, lit, pos=(128, 40, 64), angles=(0, 0))  # room A's east wall
    corridor, _ = shot(gl, lit, pos=(480, 200, 48), angles=(0, 0))  # the bend's east wall
    assert centre(near_light).mean() > 2 * centre(corridor).mean() + 5


def test_compiled_rooms_lightmap_view_loses_the_texture(gl, rooms):
    _, lit = rooms
    textured, _ = shot(gl, lit, mode="textured")
    lightmap, _ = shot(gl, lit, mode="lightmap")
    # The brick pattern varies pixel to pixel; the smooth lightmap barely does.
    def roughness(img):
        grey = img.sum(axis=2).astype(float)
        return np.abs(np.diff(grey, axis=1)).mean() / max(grey.mean(), 1.0)

    assert roughness(textured) > 2 * roughness(lightmap)
    assert np.abs(textured - lightmap).mean() > 10


def test_compiled_rooms_without_light_draw_full_bright(gl, rooms):
    unlit, _ = rooms
    textured, _ = shot(gl, unlit, mode="textured")
    texture, _ = shot(gl, unlit, mode="texture")
    assert load_level(unlit).bsp.lighting == b""
    assert np.array_equal(textured, texture)


@pytest.fixture(scope="module")
def e1m1(tmp_path_factory):
    """e1m1 with fast vis: full vis takes most of a minute here, and the PVS of fast vis is a
    superset of the full one, so what it culls full vis culls too (bench/ shows full vis)."""
    need_corpus()
    return _compile(CORPUS / "d6_e1m1.map", tmp_path_factory.mktemp("e1m1"), fast=True)


# The start of e1m1: a room at the end of a hall; the camera looks down the hall (north).
def test_e1m1_culling_draws_far_fewer_faces(gl, e1m1):
    level = load_level(e1m1)
    start = level.scene.camera_pos
    cam = Camera(pos=start, yaw=level.scene.camera_yaw)
    _, stats = level.culler.cull(cam.pos, cam.frustum())
    _, every = level.culler.cull(cam.pos, None, use_pvs=False)
    assert level.bsp.leaves[stats.leaf]["contents"] == EMPTY
    assert stats.faces * 2 < every.faces
    img, _ = shot(gl, e1m1, size=(320, 240))
    assert (img.sum(axis=2) > 30).mean() > 0.5


def test_e1m1_culled_and_unculled_screenshots_agree(gl, e1m1):
    culled, _ = shot(gl, e1m1, size=(320, 240), angles=(0, 90))
    full, _ = shot(gl, e1m1, size=(320, 240), angles=(0, 90), cull=False)
    assert (np.abs(culled - full).max(axis=2) > 16).mean() < 0.001


def test_bsp2_level_renders_like_bsp29(gl, tmp_path):
    bsp = make_room({"east": 90})
    write_bsp(tmp_path / "a.bsp", bsp)
    bsp.version = bspfile.BSP2
    write_bsp(tmp_path / "b.bsp", bsp)
    assert read_bsp(tmp_path / "b.bsp").version == bspfile.BSP2
    a, _ = shot(gl, tmp_path / "a.bsp")
    b, _ = shot(gl, tmp_path / "b.bsp")
    assert np.array_equal(a, b) and a.mean() > 5


def test_glowing_colours_ignore_the_lightmap(gl, tmp_path):
    bsp = make_room({"east": 0})
    glow = 250  # one of the palette's last 32 colours, which Quake draws full bright
    bsp.textures[0] = _checker_texture("wall", glow, WALL_B)
    write_bsp(tmp_path / "glow.bsp", bsp)
    img, _ = shot(gl, tmp_path / "glow.bsp")
    colours = {tuple(c) for c in centre(img)}
    assert tuple(PALETTE[glow].astype(int)) in colours  # the glowing squares as painted
    assert (0, 0, 0) in colours  # the others unlit


def test_command_without_display_writes_a_screenshot_instead(gl, tmp_path):
    import os

    path = room_file(tmp_path)
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run([sys.executable, "-m", "brushwork", "view", str(path), "--size", "64x48"],
                       check=False, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "no display" in r.stderr and "room.png" in r.stderr
    assert path.with_suffix(".png").is_file()
    assert "leaf 1" in r.stdout


def test_locked_pvs_stays_while_the_camera_moves_on(rooms):
    for module in ("moderngl", "pyglet"):
        pytest.importorskip(module, reason=f"{module} is not installed (pip install -e "
                            "'.[view]'): the window cannot be made")
    from brushwork.viewer.window import Viewer

    unlit, _ = rooms
    level = load_level(unlit)
    viewer = Viewer(level, Camera(pos=level.scene.camera_pos.copy()))
    viewer.toggle_lock()  # in room A
    locked = viewer.locked_leaf
    assert locked == point_leaf(level.bsp, level.scene.camera_pos)
    in_b = np.array([896.0, 480.0, 64.0])
    room_b = level.scene.face_mins[:, 0] >= 768
    own, _ = level.culler.cull(in_b, None)
    kept, stats = level.culler.cull(in_b, None, pvs_leaf=locked)
    assert (own & room_b).any()  # from room B its own walls are drawn...
    assert not (kept & room_b).any()  # ...but not with room A's PVS locked
    assert stats.leaf != locked
    viewer.toggle_lock()
    assert viewer.locked_leaf is None


def test_replacement_texture_names_spell_star_as_hash(tmp_path):
    from PIL import Image

    path = room_file(tmp_path, ceiling="*water")
    (tmp_path / "textures").mkdir()
    Image.new("RGB", (8, 8), (9, 9, 200)).save(tmp_path / "textures" / "#water.tga")
    water = load_level(path).scene.textures[2]
    assert water.source.endswith("#water.tga") and water.kind == KIND_LIQUID


# The real window on a real X server ----------------------------------------------------------
def test_the_window_flies_with_its_keys(xvfb_display, tmp_path):
    """Keys pressed through the X server move and turn the camera, each the right way."""
    import json

    path = room_file(tmp_path, light={"east": 200})
    keys = ["w", "s", "a", "d", "e", "q", "Left", "Right", "Up", "Down"]
    env = dict(os.environ, DISPLAY=xvfb_display)
    env.pop("WAYLAND_DISPLAY", None)
    r = subprocess.run([sys.executable, str(Path(__file__).with_name("window_driver.py")),
                        str(path), *keys], capture_output=True, text=True, env=env,
                       timeout=120, check=False)
    if r.returncode == 3:
        pytest.skip(f"no OpenGL 3.3 window on Xvfb: {r.stderr.strip()[-300:]}")
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])

    def moved(name: str) -> np.ndarray:
        return np.subtract(got[name]["after"]["pos"], got[name]["before"]["pos"])

    def turned(name: str) -> tuple[float, float]:
        a, b = got[name]["before"], got[name]["after"]
        return b["pitch"] - a["pitch"], (b["yaw"] - a["yaw"] + 180.0) % 360.0 - 180.0

    yaw = np.radians(got["w"]["before"]["yaw"])
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])  # pitch 0 at the start
    right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    # held for 0.3 s at 320 units a second: some 100 units (at least 32 on a starved machine,
    # one tick of at most 0.1 s), never nothing
    for name, axis, sign in [("w", forward, 1), ("s", forward, -1), ("d", right, 1),
                             ("a", right, -1), ("e", np.array([0, 0, 1.0]), 1),
                             ("q", np.array([0, 0, 1.0]), -1)]:
        step = moved(name)
        assert sign * step @ axis > 10, (name, step)
        assert np.linalg.norm(step - (step @ axis) * axis) < 1e-6, (name, step)
    assert turned("Left")[1] > 3 and turned("Right")[1] < -3
    assert turned("Up")[0] < -3 and turned("Down")[0] > 3  # positive pitch looks down
    assert all(np.allclose(moved(k), 0) for k in ["Left", "Right", "Up", "Down"])
    assert all(not got[k]["held"] for k in keys)  # every release was seen too


def test_the_window_reloads_a_replaced_level_where_the_camera_stands(xvfb_display, tmp_path):
    """A compile replaces the open level's file: the window shows the new level, from where
    the camera had been flown to."""
    import json

    path = room_file(tmp_path, light={"east": 40, "west": 40, "north": 40, "south": 40})
    brighter = room_file(tmp_path, "new", light={"east": 250, "west": 250, "north": 250,
                                                 "south": 250})
    env = dict(os.environ, DISPLAY=xvfb_display)
    env.pop("WAYLAND_DISPLAY", None)
    r = subprocess.run([sys.executable, str(Path(__file__).with_name("window_driver.py")),
                        str(path), "--replace-with", str(brighter)], capture_output=True,
                       text=True, env=env, timeout=120, check=False)
    if r.returncode == 3:
        pytest.skip(f"no OpenGL 3.3 window on Xvfb: {r.stderr.strip()[-300:]}")
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    reload = got["reload"]
    assert reload["reloads"] == 1
    flown = got["w"]["after"]["pos"]
    assert np.linalg.norm(np.subtract(flown, got["w"]["before"]["pos"])) > 10
    assert np.allclose(reload["after"]["pos"], flown)  # the camera stayed where it was
    assert reload["after"]["yaw"] == got["w"]["after"]["yaw"]
    assert np.mean(reload["frame"]) > np.mean(reload["frame_before"]) + 20  # the new light
