"""`brushwork check`: sound files pass (ours and other tools'), and every kind of defect is
found in a deliberately broken copy of a small compiled level."""

from __future__ import annotations

import copy
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import HEADER, LUMP_NAMES, Bsp, decode_bsp, encode_bsp
from brushwork.formats.litfile import encode_lit
from brushwork.formats.prtfile import PortalFile, read_prt
from brushwork.geometry.check import Kind, Part, check_data, check_prt, load_checked

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
CORPUS = ROOT.parent / "shared" / "corpus"
REFERENCE = CORPUS / "reference_bsp"


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    """tests/data/check_room.map after bsp, vis and light: a room, a pillar, a door."""
    from brushwork.pipeline import CompileOptions, compile_level

    folder = tmp_path_factory.mktemp("check_room")
    src = folder / "check_room.map"
    src.write_bytes((DATA / "check_room.map").read_bytes())
    result = compile_level(src, CompileOptions(threads=1))
    assert not result.leaked
    return result.bsp_path


@pytest.fixture
def level(room) -> Bsp:
    return decode_bsp(room.read_bytes(), str(room))


def kinds(problems) -> set[tuple[Part, Kind]]:
    return {(p.part, p.kind) for p in problems}


def broken(bsp: Bsp, change) -> list:
    """The problems of a copy of `bsp` after `change(copy)`, read back from its bytes."""
    b = copy.deepcopy(bsp)
    change(b)
    return check_data(encode_bsp(b), "broken.bsp").problems


def test_compiled_level_is_sound(room):
    report = check_data(room.read_bytes(), str(room), room.with_suffix(".lit").read_bytes())
    assert report.problems == []
    assert report.counts["models"] == 2 and len(report.bsp.visibility) > 0
    assert len(report.bsp.lighting) > 0


def reference_files():
    if not REFERENCE.is_dir():
        return []
    compiled = CORPUS / "ericw-testmaps" / "compiled"
    return (sorted(REFERENCE.glob("*.bsp")) + sorted(REFERENCE.glob("ericw/*.bsp"))
            + sorted(compiled.glob("*.bsp")))


@pytest.mark.skipif(not REFERENCE.is_dir(), reason="../shared/corpus/reference_bsp not present")
@pytest.mark.parametrize("path", reference_files(), ids=lambda p: p.name)
def test_reference_bsps_are_sound(path):
    lit = path.with_suffix(".lit")
    report = check_data(path.read_bytes(), str(path), lit.read_bytes() if lit.is_file() else None)
    assert [str(p) for p in report.problems] == []


# header and lumps -------------------------------------------------------------------------
def _patch_header(data: bytes, lump: str, ofs: int | None = None, length: int | None = None):
    fields = list(HEADER.unpack_from(data, 0))
    i = LUMP_NAMES.index(lump)
    if ofs is not None:
        fields[1 + 2 * i] = ofs
    if length is not None:
        fields[2 + 2 * i] = length
    return HEADER.pack(*fields) + data[HEADER.size:]


def test_lump_outside_the_file(room):
    data = _patch_header(room.read_bytes(), "faces", ofs=10 ** 8)
    assert kinds(check_data(data).problems) == {(Part.HEADER, Kind.LUMP_BOUNDS)}
    truncated = room.read_bytes()[:2000]
    assert (Part.HEADER, Kind.LUMP_BOUNDS) in kinds(check_data(truncated).problems)


def test_lump_not_whole_records(room):
    data = room.read_bytes()
    fields = HEADER.unpack_from(data, 0)
    length = fields[2 + 2 * LUMP_NAMES.index("planes")]
    problems = check_data(_patch_header(data, "planes", length=length - 3)).problems
    assert kinds(problems) == {(Part.PLANES, Kind.RECORD_SIZE)}


def test_not_a_bsp_is_an_error():
    with pytest.raises(BrushworkError, match="not a Quake BSP"):
        check_data(b"IBSP" + bytes(200), "x.bsp")
    with pytest.raises(BrushworkError, match="too short"):
        check_data(b"\x1d\0\0\0", "x.bsp")


# indices ----------------------------------------------------------------------------------
@pytest.mark.parametrize("part, change", [
    (Part.FACES, lambda b: b.faces["planenum"].__setitem__(3, len(b.planes) + 7)),
    (Part.FACES, lambda b: b.faces["texinfo"].__setitem__(3, len(b.texinfo))),
    (Part.FACES, lambda b: b.faces["firstedge"].__setitem__(3, len(b.surfedges) - 1)),
    (Part.SURFEDGES, lambda b: b.surfedges.__setitem__(5, -len(b.edges) - 4)),
    (Part.EDGES, lambda b: b.edges["v"].__setitem__((4, 1), len(b.vertices) + 1)),
    (Part.MARKSURFACES, lambda b: b.marksurfaces.__setitem__(2, len(b.faces) + 2)),
    (Part.NODES, lambda b: b.nodes["children"].__setitem__((1, 0), len(b.nodes) + 3)),
    (Part.NODES, lambda b: b.nodes["children"].__setitem__((1, 1), -len(b.leaves) - 2)),
    (Part.NODES, lambda b: b.nodes["planenum"].__setitem__(0, -1)),
    (Part.CLIPNODES, lambda b: b.clipnodes["children"].__setitem__((2, 0), len(b.clipnodes))),
    (Part.TEXINFO, lambda b: b.texinfo["miptex"].__setitem__(0, len(b.textures) + 1)),
    (Part.MODELS, lambda b: b.models["headnode"].__setitem__((1, 0), len(b.nodes))),
    (Part.LEAVES, lambda b: b.leaves["nummarksurfaces"].__setitem__(2, len(b.marksurfaces))),
])
def test_index_out_of_range(level, part, change):
    problems = broken(level, change)
    assert (part, Kind.INDEX) in kinds(problems)


@pytest.mark.parametrize("part, change", [
    (Part.VERTICES, lambda b: b.vertices["point"].__setitem__((2, 1), np.nan)),
    (Part.PLANES, lambda b: b.planes["dist"].__setitem__(1, np.inf)),
    (Part.TEXINFO, lambda b: b.texinfo["vecs"].__setitem__((0, 0, 3), 1e30)),
    (Part.MODELS, lambda b: b.models["origin"].__setitem__((1, 0), np.nan)),
])
def test_numbers_not_finite(level, part, change):
    assert (part, Kind.NONFINITE) in kinds(broken(level, change))


def test_plane_normals_of_unit_length(level):
    def zero(b):
        b.planes["normal"][b.faces["planenum"][0]] = 0
    assert (Part.PLANES, Kind.PLANE) in kinds(broken(level, zero))

    def axial(b):  # an axial type whose normal is not that axis
        i = int(np.flatnonzero(b.planes["type"] == 0)[0])
        b.planes["normal"][i] = (0, 1, 0)
    assert (Part.PLANES, Kind.PLANE) in kinds(broken(level, axial))


# faces ------------------------------------------------------------------------------------
def _corner_vertex(b: Bsp, face: int, k: int) -> int:
    se = int(b.surfedges[b.faces["firstedge"][face] + k])
    return int(b.edges["v"][abs(se)][0 if se >= 0 else 1])


def _quad(b: Bsp) -> int:
    """The first face with 4 corners."""
    return int(np.flatnonzero(b.faces["numedges"] == 4)[0])


def test_open_edge_loop(level):
    def change(b):
        f = b.faces[0]
        b.surfedges[f["firstedge"] + 1] = b.surfedges[f["firstedge"] + 2]
    problems = broken(level, change)
    assert (Part.FACES, Kind.LOOP) in kinds(problems)


def test_corner_off_its_plane(level):
    def change(b):
        f = _quad(b)
        v = _corner_vertex(b, f, 0)
        n = b.planes["normal"][b.faces["planenum"][f]]
        b.vertices["point"][v] += n * 4
    problems = broken(level, change)
    assert (Part.FACES, Kind.OFF_PLANE) in kinds(problems)


def test_face_not_convex(level):
    def change(b):
        f = _quad(b)
        pts = b.face_vertices(f)
        centre = pts.mean(axis=0)
        # pull one corner in past its neighbours' diagonal, in the face's plane
        b.vertices["point"][_corner_vertex(b, f, 0)] = centre + (centre - pts[0]) * 0.5
    problems = broken(level, change)
    assert (Part.FACES, Kind.CONCAVE) in kinds(problems)


def test_face_wound_backwards(level):
    def change(b):
        f = b.faces[2]
        a, n = int(f["firstedge"]), int(f["numedges"])
        b.surfedges[a:a + n] = -b.surfedges[a:a + n][::-1]
    problems = broken(level, change)
    assert kinds(problems) == {(Part.FACES, Kind.WINDING)}


@pytest.mark.parametrize("length, at, lift, aside", [
    (1.0, 0.5, 0.3, -0.005), (0.002, 0.5, 0.0, -0.05), (1.0, 0.999, 0.06, -0.02)],
    ids=["along a line", "a crumb", "a needle"])
def test_slivers_are_sound(level, length, at, lift, aside):
    """A sliver whose corners lie on one line where two planes meet, or a crumb of float32
    rounding (the C++ qbsp leaves both), has an area vector of rounding noise, pointing
    anywhere: no winding to judge, and a triangle is convex whichever way it turns. All
    three here would wind backwards."""
    def sliver(b):
        f = b.faces[2]
        a, n = int(f["firstedge"]), int(f["numedges"])
        se = b.surfedges[a:a + n].astype(np.int64)
        ends = b.edges["v"][np.abs(se[0])]
        p0, p1 = b.vertices["point"][ends].astype(np.float64)
        p1 = p0 + length * (p1 - p0)
        normal = b.planes["normal"][f["planenum"]].astype(np.float64)
        side = np.cross(normal, p1 - p0)
        mid = p0 + at * (p1 - p0) + lift * normal + aside * side / np.linalg.norm(side)
        nv, ne = len(b.vertices), len(b.edges)
        b.vertices = np.concatenate([b.vertices, np.array([(p0,), (mid,), (p1,)],
                                                          b.vertices.dtype)])
        b.edges = np.concatenate([b.edges, np.array(
            [([nv, nv + 1],), ([nv + 1, nv + 2],), ([nv + 2, nv],)], b.edges.dtype)])
        b.surfedges = np.concatenate([b.surfedges, np.array([ne, ne + 1, ne + 2],
                                                            b.surfedges.dtype)])
        face = b.faces[2:3].copy()
        face["firstedge"], face["numedges"] = len(b.surfedges) - 3, 3
        face["lightofs"], face["styles"] = -1, 255
        b.faces = np.concatenate([b.faces, face])
    assert broken(level, sliver) == []


def test_faces_on_their_nodes(level):
    def twice(b):
        i = int(np.flatnonzero(b.nodes["numfaces"])[0])
        j = int(np.flatnonzero(b.nodes["numfaces"])[1])
        b.nodes["firstface"][j] = b.nodes["firstface"][i]
    assert (Part.FACES, Kind.NODE_FACES) in kinds(broken(level, twice))

    def other_plane(b):
        i = int(np.flatnonzero(b.nodes["numfaces"])[0])
        b.nodes["planenum"][i] = (b.nodes["planenum"][i] + 1) % len(b.planes)
    assert (Part.FACES, Kind.NODE_FACES) in kinds(broken(level, other_plane))


def test_a_face_naming_another_plane_it_lies_on_is_sound(level):
    """The C++ qbsp leaves slivers whose plane is not their node's though every corner lies
    on the node's plane; engines draw them right, so light and vis must take such files."""
    def same_plane_twice(b):
        i = int(np.flatnonzero(b.nodes["numfaces"])[0])
        b.planes = np.concatenate([b.planes, b.planes[[b.nodes["planenum"][i]]]])
        b.faces["planenum"][b.nodes["firstface"][i]] = len(b.planes) - 1
    assert broken(level, same_plane_twice) == []


def test_leaf_contents_engines_know(level):
    def change(b):
        b.leaves["contents"][1] = -40
    assert kinds(broken(level, change)) == {(Part.LEAVES, Kind.CONTENTS)}


def test_counts(level, room):
    assert (Part.MODELS, Kind.COUNT) in kinds(broken(level, lambda b: setattr(
        b, "models", b.models[:0])))
    data = bytearray(room.read_bytes())
    fields = HEADER.unpack_from(bytes(data), 0)
    struct.pack_into("<i", data, fields[1 + 2 * LUMP_NAMES.index("textures")], 10 ** 6)
    assert kinds(check_data(bytes(data)).problems) == {(Part.TEXTURES, Kind.COUNT)}


def test_portal_file_against_its_level(level, room):
    prt = read_prt(room.with_suffix(".prt"))
    assert check_prt(prt, level) == []
    fewer = PortalFile(num_leafs=prt.num_leafs - 1, portals=prt.portals)
    assert (Part.PORTALS, Kind.COUNT) in kinds(check_prt(fewer, level))
    a, b, w = prt.portals[0]
    w = w.copy()
    w[1, 2] = np.inf
    bad = PortalFile(num_leafs=prt.num_leafs, portals=[(a, b, w)] + prt.portals[1:])
    assert kinds(check_prt(bad, level)) == {(Part.PORTALS, Kind.NONFINITE)}


# trees ------------------------------------------------------------------------------------
def test_node_cycle(level):
    def change(b):
        head = int(b.models["headnode"][0][0])
        child = int(b.nodes["children"][head][0])
        assert child > 0
        b.nodes["children"][child][0] = head
    assert (Part.NODES, Kind.CYCLE) in kinds(broken(level, change))


def test_leaf_reached_twice(level):
    def change(b):
        ch = b.nodes["children"]
        node, side = np.nonzero(ch < -1)
        ch[node[1], side[1]] = ch[node[0], side[0]]
    assert (Part.LEAVES, Kind.REACHED_TWICE) in kinds(broken(level, change))


def test_leaf_in_two_models(level):
    def change(b):
        sub = int(b.models["headnode"][1][0])
        b.nodes["children"][sub][0] = -2        # leaf 1 belongs to the world
    assert (Part.LEAVES, Kind.REACHED_TWICE) in kinds(broken(level, change))


def test_world_leaves_beyond_visleafs(level):
    def change(b):
        b.models["visleafs"][0] -= 1
    assert (Part.LEAVES, Kind.VISLEAVES) in kinds(broken(level, change))

    def too_many(b):
        b.models["visleafs"][0] = len(b.leaves) + 5
    assert (Part.MODELS, Kind.VISLEAVES) in kinds(broken(level, too_many))


@pytest.mark.parametrize("above, sound", [(1.0, True), (2.0, True), (3.0, False)])
def test_a_flat_models_box(level, above, sound):
    """qbsp writes a model's box a unit inside its faces' on each side, so a flat model (a
    water sheet, a thin door) has mins up to 2 units above its maxs; more is broken."""
    def change(b):
        b.models["mins"][1][2] = b.models["maxs"][1][2] + above
    problems = broken(level, change)
    assert (problems == []) == sound
    assert sound or kinds(problems) == {(Part.MODELS, Kind.NESTING)}


def test_node_box_not_nested(level):
    def change(b):
        head = int(b.models["headnode"][0][0])
        b.nodes["maxs"][head] = b.nodes["mins"][head] + 8
    assert (Part.NODES, Kind.NESTING) in kinds(broken(level, change))


def test_clip_hull_cycle(level):
    def change(b):
        head = int(b.models["headnode"][0][1])
        c = b.clipnodes["children"][head]
        k = 0 if c[0] >= 0 else 1
        b.clipnodes["children"][int(c[k])][0] = head
    assert (Part.CLIPNODES, Kind.CYCLE) in kinds(broken(level, change))


def test_shared_clip_subtree_is_allowed(level):
    def change(b):  # both hulls of the door share hull 1's tree: odd, but finite
        b.models["headnode"][1][2] = b.models["headnode"][1][1]
    assert broken(level, change) == []


# visibility, lighting, textures, entities -------------------------------------------------
@pytest.mark.parametrize("lump, visofs, why", [
    (b"", 0, "outside the visibility lump"),
    (b"\x1f", 3, "outside the visibility lump"),
    (b"\x00", 0, "run past the end"),
    (b"\x1f\x00", 1, "run past the end"),
])
def test_visibility_rows(level, lump, visofs, why):
    def change(b):
        assert b.models["visleafs"][0] <= 8    # one byte a row
        b.visibility = lump
        b.leaves["visofs"][1:int(b.models["visleafs"][0]) + 1] = 0
        b.leaves["visofs"][1] = visofs
    problems = broken(level, change)
    assert kinds(problems) <= {(Part.VISIBILITY, Kind.VIS_ROW), (Part.VISIBILITY, Kind.INDEX)}
    assert problems and why in str(problems[0])


def test_lightmaps_inside_the_lighting_lump_and_lit(level, room):
    problems = broken(level, lambda b: setattr(b, "lighting", b.lighting[:len(b.lighting) // 2]))
    assert kinds(problems) == {(Part.LIGHTING, Kind.LIGHTMAP)}
    lit = encode_lit(np.zeros((len(level.lighting) - 1, 3), np.uint8))
    problems = check_data(room.read_bytes(), "x.bsp", lit).problems
    assert kinds(problems) == {(Part.LIT, Kind.LIGHTMAP)}
    problems = check_data(room.read_bytes(), "x.bsp", b"QLIT\2\0\0\0").problems
    assert kinds(problems) == {(Part.LIT, Kind.LIGHTMAP)}


def test_lightmap_too_wide(level):
    def change(b):
        lit = b.faces["texinfo"][b.faces["lightofs"] >= 0][0]
        b.texinfo["vecs"][lit, :, :3] *= 1000
    assert (Part.FACES, Kind.LIGHTMAP) in kinds(broken(level, change))


def _texture_header_offset(data: bytes) -> int:
    fields = HEADER.unpack_from(data, 0)
    tex = fields[1 + 2 * LUMP_NAMES.index("textures")]
    (first,) = struct.unpack_from("<i", data, tex + 4)
    return tex + first


@pytest.mark.parametrize("width, height, why", [
    (65536, 65536, "sides lie in"), (0, 64, "sides lie in"),
    (1024, 1024, "lies outside the textures lump"),
])
def test_miptex_sizes(room, width, height, why):
    data = bytearray(room.read_bytes())
    at = _texture_header_offset(bytes(data))
    struct.pack_into("<II", data, at + 16, width, height)
    problems = check_data(bytes(data)).problems
    assert kinds(problems) == {(Part.TEXTURES, Kind.MIPTEX)}
    assert why in str(problems[0])


@pytest.mark.parametrize("text, why", [
    ('{\n"classname" "worldspawn"\n}\n{\n"origin" \x01\x99garbage', "line 5"),
    ('{\n"classname" "worldspawn"\n"wad"\n}\n', "no value"),
    ('{\n"classname" "light"\n}\n{\n"classname" "worldspawn"\n}\n', "not worldspawn"),
    ('{\n"classname" "worldspawn"\n"message" "a\x07b"\n}\n', "control character"),
    ('{\n"classname" "worldspawn"\n', "no closing"),
    ("", "no entities"),
])
def test_entities_lump_parses(level, text, why):
    problems = broken(level, lambda b: setattr(b, "entities", text))
    assert kinds(problems) == {(Part.ENTITIES, Kind.ENTITIES)}
    assert why in str(problems[0])


# what the stages see ----------------------------------------------------------------------
def test_load_checked_names_the_file_and_ignores_what_a_stage_rewrites(level, tmp_path):
    b = copy.deepcopy(level)
    b.visibility = b"\x00"
    path = tmp_path / "bad_vis.bsp"
    path.write_bytes(encode_bsp(b))
    with pytest.raises(BrushworkError) as exc:
        load_checked(path)
    line = str(exc.value)
    assert line.startswith(f"{path}: error: visibility: ") and "\n" not in line
    assert len(load_checked(path, ignore=(Part.VISIBILITY,)).faces) == len(level.faces)


def test_a_stage_warns_of_a_backwards_face_and_goes_on(room, tmp_path, capsys):
    """A face wound backwards trips no kernel (engines cull it): check lists it, light warns
    of it in the usual one line and lights the level."""
    from brushwork.cli import main

    b = decode_bsp(room.read_bytes(), str(room))
    f = b.faces[2]
    a, n = int(f["firstedge"]), int(f["numedges"])
    b.surfedges[a:a + n] = -b.surfedges[a:a + n][::-1]
    path = tmp_path / "backwards.bsp"
    path.write_bytes(encode_bsp(b))
    warned: list[str] = []
    assert len(load_checked(path, warn=warned.append).faces) == len(b.faces)
    assert len(warned) == 1 and "wound anticlockwise" in warned[0]
    assert main(["check", str(path), "-q"]) == 1
    capsys.readouterr()
    assert main(["light", str(path)]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(err) == 1 and "backwards.bsp: faces: 1 faces are wound" in err[0]
    assert path.with_suffix(".lit").exists()


def test_command_exit_statuses(room, tmp_path):
    def run(*args):
        return subprocess.run([sys.executable, "-m", "brushwork", "check", *map(str, args)],
                              check=False, capture_output=True, text=True, cwd=ROOT,
                              env={"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin"})
    good = run(room)
    assert good.returncode == 0 and good.stdout.strip().endswith("sound"), good.stderr
    assert run(room.with_suffix("")).returncode == 0   # the .bsp may be left out
    b = decode_bsp(room.read_bytes())
    b.faces["planenum"][0] = len(b.planes) + 1
    b.vertices["point"][0] = np.nan
    bad = tmp_path / "bad.bsp"
    bad.write_bytes(encode_bsp(b))
    out = run(bad, "-q")
    assert out.returncode == 1
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith(f"{bad}: ")]
    assert any("faces:" in ln for ln in lines) and any("vertices:" in ln for ln in lines)
    assert lines[-1] == f"{bad}: {len(lines) - 1} problems"
    missing = run(tmp_path / "none.bsp")
    assert missing.returncode == 2 and missing.stderr.count("\n") == 1
    assert missing.stderr.startswith(f"{tmp_path / 'none.bsp'}: error: ")
