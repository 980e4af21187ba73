"""The bsp stage, end to end: .map in, .bsp/.prt/.pts out, as a level designer uses it."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bspcheck import check_indices, max_plane_distance

from brushwork.bsp.compile import compile_map
from brushwork.formats import bspfile
from brushwork.formats import contents as C
from brushwork.formats.mapbuild import box, hollow, level
from brushwork.formats.prtfile import read_prt
from brushwork.formats.ptsfile import read_pts

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"
EXAMPLE = ROOT / "examples" / "example.map"

needs_corpus = pytest.mark.skipif(not CORPUS.is_dir(), reason="../shared/corpus not present")


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "brushwork", *args], capture_output=True,
                          text=True, timeout=300, check=False)


def two_rooms(hole: bool = False) -> str:
    """Two 256-unit rooms joined by a doorway; `hole` leaves the far wall out."""
    world = hollow(0, 0, 0, 256, 256, 128, "wall", skip=("+x",))
    world += hollow(256 + 16, 0, 0, 512, 256, 128, "wall", skip=("-x",) + (("+x",) if hole
                                                                          else ()))
    # the wall between them, with a doorway 64 wide and 96 high
    world += [box(256, -16, 0, 272, 96, 128, "wall"), box(256, 160, 0, 272, 272, 128, "wall"),
              box(256, 96, 96, 272, 160, 128, "wall")]
    return level(world, [{"classname": "info_player_start", "origin": "64 128 32"},
                         {"classname": "light", "origin": "400 128 64"}])


# --- the example level ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def example(tmp_path_factory):
    out = tmp_path_factory.mktemp("example")
    for f in ("example.map", "example.wad"):
        shutil.copy(ROOT / "examples" / f, out / f)
    result = compile_map(out / "example.map")
    return result


def test_example_compiles_sealed(example):
    assert not example.leaked
    assert example.bsp_path.exists() and example.prt_path.exists()
    assert example.pts_path is None
    bsp = bspfile.read_bsp(example.bsp_path)
    assert bsp.version == bspfile.BSP29
    assert len(bsp.models) == 2  # the world and the func_wall pillar
    assert 100 < len(bsp.faces) < 400
    contents = set(bsp.leaves["contents"].tolist())
    assert {C.SOLID, C.EMPTY, C.WATER, C.SKY} <= contents
    assert [t.name for t in bsp.textures if t] and all(t.mips for t in bsp.textures)
    check_indices(bsp)
    assert max_plane_distance(bsp) < 0.05


def test_example_faces_only_inside(example):
    """Every face lies inside the rooms (with their walls): nothing faces the void."""
    bsp = bspfile.read_bsp(example.bsp_path)
    m = bsp.models[0]
    for i in range(m["firstface"], m["firstface"] + m["numfaces"]):
        pts = bsp.face_vertices(i)
        assert (pts >= np.array([-16, -16, -80]) - 0.01).all()
        assert (pts <= np.array([1296, 1296, 352]) + 0.01).all()


def test_example_entities(example):
    bsp = bspfile.read_bsp(example.bsp_path)
    ents = bsp.entity_list()
    assert ents[0]["classname"] == "worldspawn"
    walls = [e for e in ents if e.get("classname") == "func_wall"]
    assert walls and walls[0]["model"] == "*1"
    assert any(e["classname"] == "info_player_start" for e in ents)


def test_prt_matches_bsp(example):
    bsp = bspfile.read_bsp(example.bsp_path)
    prt = read_prt(example.prt_path)
    assert prt.num_leafs == bsp.models[0]["visleafs"]
    assert prt.portals
    for a, b, w in prt.portals:
        assert 0 <= a < prt.num_leafs and 0 <= b < prt.num_leafs and a != b
        # the winding's plane faces leaf a: leaf a's centre is in front of it
        n = np.cross(w[0] - w[1], w[2] - w[1])
        n /= np.linalg.norm(n)
        leaf = bsp.leaves[a + 1]
        centre = (leaf["mins"] + leaf["maxs"]) / 2
        assert n @ centre - n @ w[0] > 0


def test_vgio_reads_it(example):
    vgio_bsp = pytest.importorskip("vgio.quake.bsp")
    with vgio_bsp.Bsp.open(str(example.bsp_path)) as b:
        assert len(b.faces) == len(bspfile.read_bsp(example.bsp_path).faces)
        assert len(b.models) == 2
        assert b.entities.startswith("{")


def test_same_input_same_bytes(tmp_path):
    text = two_rooms()
    a = compile_map(write(tmp_path, "a.map", text))
    first = a.bsp_path.read_bytes(), a.prt_path.read_bytes()
    b = compile_map(a.bsp_path.with_suffix(".map"))
    assert (b.bsp_path.read_bytes(), b.prt_path.read_bytes()) == first


# --- leaks ---------------------------------------------------------------------------------
def test_sealed_level_has_no_leak(tmp_path):
    r = compile_map(write(tmp_path, "sealed.map", two_rooms()))
    assert not r.leaked
    assert not (tmp_path / "sealed.pts").exists()
    bsp = bspfile.read_bsp(r.bsp_path)
    # two rooms and the doorway: a handful of empty leaves, not dozens
    assert 2 <= bsp.models[0]["visleafs"] <= 12


def test_leak_writes_point_file(tmp_path):
    r = compile_map(write(tmp_path, "leaky.map", two_rooms(hole=True)))
    assert r.leaked and r.leak_entity == "info_player_start"
    pts = read_pts(tmp_path / "leaky.pts")
    assert len(pts) > 10
    assert np.allclose(pts[0], [64, 128, 32])
    # it ends outside the level's bounds, after walking through the open wall
    lo, hi = np.array([-16, -16, -16]), np.array([528, 272, 144])
    assert ((pts[-1] < lo) | (pts[-1] > hi)).any()
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert steps.max() <= 8.0
    assert r.bsp_path.exists()  # the compile still finishes, as qbsp does


def test_leak_reported_on_command_line(tmp_path):
    p = write(tmp_path, "leaky.map", two_rooms(hole=True))
    proc = run_cli("bsp", str(p), "-q")
    assert proc.returncode == 0
    assert "leaks" in proc.stderr and "info_player_start" in proc.stderr
    assert "leaky.pts" in proc.stderr


def test_old_point_file_removed_when_sealed(tmp_path):
    p = write(tmp_path, "lvl.map", two_rooms(hole=True))
    compile_map(p)
    assert (tmp_path / "lvl.pts").exists()
    p.write_text(two_rooms())
    compile_map(p)
    assert not (tmp_path / "lvl.pts").exists()


def test_detail_does_not_seal(tmp_path):
    world = hollow(0, 0, 0, 256, 256, 128, "wall", skip=("+x",))
    text = level(world, [{"classname": "info_player_start", "origin": "64 128 32"}])
    text += "{\n\"classname\" \"func_detail\"\n" + box(256, -16, -16, 272, 272, 144, "wall") + "}\n"
    r = compile_map(write(tmp_path, "detail.map", text))
    assert r.leaked
    text2 = text.replace("func_detail", "func_group")
    r2 = compile_map(write(tmp_path, "group.map", text2))
    assert not r2.leaked


# --- contents, textures, sub-models ------------------------------------------------------------
def test_water_faces_seen_from_both_sides(tmp_path):
    world = hollow(0, 0, 0, 256, 256, 256, "wall") + [box(0, 0, 0, 256, 256, 64, "*water")]
    r = compile_map(write(tmp_path, "water.map", level(
        world, [{"classname": "info_player_start", "origin": "128 128 128"}])))
    bsp = bspfile.read_bsp(r.bsp_path)
    assert C.WATER in bsp.leaves["contents"]
    names = [bsp.textures[bsp.texinfo["miptex"][t]].name for t in bsp.faces["texinfo"]]
    water = [i for i, n in enumerate(names) if n == "*water"]
    sides = {int(bsp.faces["side"][i]) for i in water}
    assert sides == {0, 1}  # the surface from above and from below
    assert all(bsp.texinfo["flags"][bsp.faces["texinfo"][i]] & C.TEX_SPECIAL for i in water)


def test_skip_and_clip_make_no_faces(tmp_path):
    world = hollow(0, 0, 0, 256, 256, 128, "wall") + [box(64, 64, 0, 96, 96, 64, "skip"),
                                                      box(128, 128, 0, 160, 160, 64, "clip")]
    r = compile_map(write(tmp_path, "skip.map", level(
        world, [{"classname": "info_player_start", "origin": "200 200 32"}])))
    bsp = bspfile.read_bsp(r.bsp_path)
    names = {bsp.textures[bsp.texinfo["miptex"][t]].name for t in bsp.faces["texinfo"]}
    assert "skip" not in names and "clip" not in names
    # the skip brush is still solid: no face of the floor under it
    assert len(bsp.faces) < 30


def test_origin_brush_sets_origin(tmp_path):
    world = hollow(0, 0, 0, 512, 512, 256, "wall")
    door = ("{\n\"classname\" \"func_door_rotating\"\n" + box(100, 100, 0, 116, 200, 128, "door")
            + box(100, 100, 0, 116, 116, 16, "origin") + "}\n")
    text = level(world, [{"classname": "info_player_start", "origin": "300 300 32"}]) + door
    r = compile_map(write(tmp_path, "door.map", text))
    bsp = bspfile.read_bsp(r.bsp_path)
    ent = next(e for e in bsp.entity_list() if e["classname"] == "func_door_rotating")
    assert ent["model"] == "*1" and ent["origin"] == "108 108 8"
    m = bsp.models[1]
    assert np.allclose(m["origin"], [108, 108, 8])
    # the door's brush is stored around its origin
    assert np.allclose(m["mins"], [-8, -8, -8]) and np.allclose(m["maxs"], [8, 92, 120])


def test_missing_texture_is_a_warning(tmp_path):
    r = compile_map(write(tmp_path, "tex.map", two_rooms()))
    bsp = bspfile.read_bsp(r.bsp_path)
    tex = [t for t in bsp.textures if t is not None]
    assert [t.name for t in tex] == ["wall"] and tex[0].mips


def test_large_level_switches_to_bsp2(tmp_path):
    world = hollow(-40000, -200, 0, 40000, 200, 256, "wall")
    r = compile_map(write(tmp_path, "big.map", level(
        world, [{"classname": "info_player_start", "origin": "0 0 32"}])))
    bsp = bspfile.read_bsp(r.bsp_path)
    assert bsp.version == bspfile.BSP2
    check_indices(bsp)
    assert (bsp.leaves["maxs"][:, 0] > 32767).any()


def test_lightmap_limit(example):
    """No face's lightmap spans more than 16 luxels a side."""
    bsp = bspfile.read_bsp(example.bsp_path)
    for i in range(len(bsp.faces)):
        ti = bsp.texinfo[bsp.faces["texinfo"][i]]
        if ti["flags"] & C.TEX_SPECIAL:
            continue
        pts = bsp.face_vertices(i)
        for axis in range(2):
            s = pts @ ti["vecs"][axis][:3].astype(np.float64) + ti["vecs"][axis][3]
            luxels = np.ceil(s.max() / 16) - np.floor(s.min() / 16) + 1
            assert luxels <= 16


# --- bad input ----------------------------------------------------------------------------------
def test_bad_map_exit_2_no_output(tmp_path):
    p = write(tmp_path, "bad.map",
              '{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 ) foo\n}\n}\n')
    proc = run_cli("bsp", str(p), "-q")
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith(f"{p}:4:")
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "bad.bsp").exists() and not (tmp_path / "bad.prt").exists()
    assert list(tmp_path.iterdir()) == [p]


def test_missing_map_exit_2(tmp_path):
    proc = run_cli("bsp", str(tmp_path / "nope.map"))
    assert proc.returncode == 2 and "no such file" in proc.stderr


def test_degenerate_brush_is_dropped_with_warning(tmp_path):
    text = two_rooms().replace("{\n\"classname\" \"info_player_start\"",
                               "{\n\"classname\" \"func_group\"\n{\n"
                               "( 0 0 0 ) ( 1 0 0 ) ( 2 0 0 ) w 0 0 0 1 1\n"
                               "( 0 0 0 ) ( 0 1 0 ) ( 1 1 0 ) w 0 0 0 1 1\n"
                               "( 0 0 5 ) ( 0 1 5 ) ( 1 1 5 ) w 0 0 0 1 1\n"
                               "( 9 0 0 ) ( 9 1 0 ) ( 9 1 1 ) w 0 0 0 1 1\n}\n}\n"
                               "{\n\"classname\" \"info_player_start\"", 1)
    p = write(tmp_path, "deg.map", text)
    proc = run_cli("bsp", str(p), "-q")
    assert proc.returncode == 0
    assert "brush 0" in proc.stderr and "dropped" in proc.stderr


# --- real levels -----------------------------------------------------------------------------
CORPUS_LEVELS = ["d1_q1_sunlight", "d2_testshadows", "d3_house", "d4_office", "d5_start",
                 "d6_e1m1", "d7_lq_e0m1", "d8_lq_e1m1"]


@needs_corpus
@pytest.mark.parametrize("name", CORPUS_LEVELS)
def test_corpus_level_compiles(name, compiled_corpus):
    r = compiled_corpus(name)
    bsp = bspfile.read_bsp(r.bsp_path)
    check_indices(bsp)
    assert max_plane_distance(bsp) < 0.1
    assert len(bsp.faces) > 0 and bsp.models[0]["visleafs"] > 0
    vgio_bsp = pytest.importorskip("vgio.quake.bsp")
    if bsp.version == bspfile.BSP29:
        with vgio_bsp.Bsp.open(str(r.bsp_path)) as b:
            assert len(b.faces) == len(bsp.faces) and len(b.leafs) == len(bsp.leaves)


@needs_corpus
@pytest.mark.parametrize("name", ["d3_house", "d4_office"])
def test_close_to_reference(name, compiled_corpus):
    r = compiled_corpus(name)
    ours = bspfile.read_bsp(r.bsp_path)
    ref = bspfile.read_bsp(CORPUS / "reference_bsp" / f"{name}.bsp")
    assert abs(len(ours.leaves) - len(ref.leaves)) <= 0.3 * len(ref.leaves)
    assert abs(len(ours.faces) - len(ref.faces)) <= 0.3 * len(ref.faces)
    mins, maxs = ours.models[0]["mins"], ours.models[0]["maxs"]
    rmins, rmaxs = ref.models[0]["mins"], ref.models[0]["maxs"]
    if name == "d4_office":
        # the reference was compiled from this level moved by (-224, 0, -320): compare sizes
        assert np.abs((maxs - mins) - (rmaxs - rmins)).max() <= 2
        assert np.abs((mins + (-224, 0, -320)) - rmins).max() <= 1
    else:
        assert np.abs(mins - rmins).max() <= 1
        assert np.abs(maxs - rmaxs).max() <= 1


def _ericw_maps() -> list[str]:
    folder = CORPUS / "ericw-testmaps"
    if not folder.is_dir():
        return []
    return sorted(p.name for p in folder.glob("*.map")
                  if p.name.startswith(("q1_", "qbsp_")))


@needs_corpus
@pytest.mark.parametrize("name", _ericw_maps() or ["none"])
def test_ericw_testmap_compiles(name, tmp_path):
    if name == "none":
        pytest.skip("no ericw test maps")
    src = CORPUS / "ericw-testmaps" / name
    r = compile_map(src, wadpath=[CORPUS / "wads", src.parent],
                    output=tmp_path / name.replace(".map", ".bsp"))
    bsp = bspfile.read_bsp(r.bsp_path)
    check_indices(bsp)


def test_detail_makes_clusters(tmp_path):
    """Detail brushes inside a room split its space into leaves that vis sees as one
    cluster: the portal file is PRT2, with fewer clusters than leaves."""
    world = hollow(0, 0, 0, 512, 256, 128, "wall")
    text = level(world, [{"classname": "info_player_start", "origin": "32 128 32"}])
    pillars = "".join(box(x, 96, 0, x + 32, 160, 128, "wall") for x in (128, 256, 384))
    text += "{\n\"classname\" \"func_detail\"\n" + pillars + "}\n"
    r = compile_map(write(tmp_path, "detail.map", text))
    prt = read_prt(r.prt_path)
    bsp = bspfile.read_bsp(r.bsp_path)
    assert prt.num_clusters is not None and prt.leaf_clusters is not None
    assert prt.num_leafs == bsp.models[0]["visleafs"] == len(prt.leaf_clusters)
    assert 1 <= prt.num_clusters < prt.num_leafs
    for a, b, _w in prt.portals:
        assert a != b and 0 <= a < prt.num_clusters and 0 <= b < prt.num_clusters
