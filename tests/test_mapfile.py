"""The .map reader: what a level designer would check, and exact error positions."""

from __future__ import annotations

from pathlib import Path

import pytest

from brushwork.errors import BrushworkError
from brushwork.formats.mapfile import parse_map, read_map, write_map

CORPUS = (Path(__file__).parents[1] / "../shared/corpus").resolve()

WORLD = '{\n"classname" "worldspawn"\n'   # lines 1-2 of every snippet below
CUBE = """{
( -64 -64 -16 ) ( -64 -63 -16 ) ( -64 -64 -15 ) rock 0 0 0 1 1
( -64 -64 -16 ) ( -64 -64 -15 ) ( -63 -64 -16 ) rock 0 0 0 1 1
( -64 -64 -16 ) ( -63 -64 -16 ) ( -64 -63 -16 ) rock 0 0 0 1 1
( 64 64 16 ) ( 64 65 16 ) ( 65 64 16 ) rock 0 0 0 1 1
( 64 64 16 ) ( 65 64 16 ) ( 64 64 17 ) rock 0 0 0 1 1
( 64 64 16 ) ( 64 64 17 ) ( 64 65 16 ) rock 0 0 0 1 1
}
"""


def corpus() -> Path:
    if not CORPUS.is_dir():
        pytest.skip("../shared/corpus not present")
    return CORPUS


def error_of(text: str) -> BrushworkError:
    with pytest.raises(BrushworkError) as info:
        parse_map(text, "bad.map")
    return info.value


# --- well-formed input -------------------------------------------------------------------

def test_quake_standard_cube() -> None:
    m = parse_map(WORLD + CUBE + "}\n")
    assert len(m.entities) == 1
    world = m.worldspawn
    assert world.classname == "worldspawn"
    assert len(world.brushes) == 1
    faces = world.brushes[0].faces
    assert len(faces) == 6
    first = faces[0]
    assert first.points == ((-64, -64, -16), (-64, -63, -16), (-64, -64, -15))
    assert first.texture == "rock"
    assert first.offset == (0, 0) and first.rotation == 0 and first.scale == (1, 1)
    assert first.uaxis is None and first.vaxis is None and first.q2 is None
    assert (first.line, first.column) == (4, 1)
    assert (world.brushes[0].line, world.brushes[0].column) == (3, 1)


def test_valve_220_face() -> None:
    text = WORLD + ('{\n( -112 -96 -32 ) ( -112 -95 -32 ) ( -112 -96 -31 ) sky4 '
                    '[ 0 1 0 -8.5 ] [ 0 0 -1 16 ] 90 0.5 2\n}\n}\n')
    face = parse_map(text).worldspawn.brushes[0].faces[0]
    assert face.texture == "sky4"
    assert face.uaxis == (0, 1, 0)
    assert face.vaxis == (0, 0, -1)
    assert face.offset == (-8.5, 16)
    assert face.rotation == 90
    assert face.scale == (0.5, 2)


def test_valve_detected_per_face_whatever_mapversion_says() -> None:
    text = ('{\n"mapversion" "220"\n"classname" "worldspawn"\n{\n'
            '( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) a 4 8 0 1 1\n'
            '( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) b [ 1 0 0 4 ] [ 0 1 0 8 ] 0 1 1\n}\n}\n')
    a, b = parse_map(text).worldspawn.brushes[0].faces
    assert a.uaxis is None and a.offset == (4, 8)
    assert b.uaxis == (1, 0, 0) and b.offset == (4, 8)


def test_quake2_columns_standard_and_valve() -> None:
    text = WORLD + ('{\n( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) e1u1/floor1_3 16 -16 0 1 1 1 33554432 0\n'
                    '( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) e1u1/clip [ 1 0 0 0 ] [ 0 -1 0 0 ] 0 1 1 '
                    '65536 128 2.5\n}\n}\n')
    std, valve = parse_map(text).worldspawn.brushes[0].faces
    assert std.texture == "e1u1/floor1_3"
    assert std.q2 == (1, 33554432, 0)
    assert isinstance(std.q2[0], int) and isinstance(std.q2[1], int)
    assert valve.q2 == (65536, 128, 2.5)


def test_numbers_names_comments_and_keys() -> None:
    text = ('// Game: Quake\r\n{ // the world\r\n"classname" "worldspawn"\r\n"message" ""\r\n'
            '"wad" "a.wad"\r\n"wad" "b.wad"\r\n'
            '{\r\n( 1e-05 -.5 2. ) ( 0 1 0 )// glued comment\r\n ( 1 0 0 ) *04water+1~#-/ '
            '-1.5e+2 3 45 -1.000000 1.000000 // trailing\r\n'
            '( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) "quoted name" 0 0 0 1 1\r\n'
            '( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) {fence 0 0 0 1 1\r\n}\r\n}\r\n')
    m = parse_map(text)
    world = m.worldspawn
    assert world.keys == {"classname": "worldspawn", "message": "", "wad": "b.wad"}
    assert list(world.keys) == ["classname", "message", "wad"]
    faces = world.brushes[0].faces
    assert len(faces) == 3   # fewer than 4 faces is kept for the geometry stage to judge
    assert faces[0].points[0] == (1e-05, -0.5, 2.0)
    assert faces[0].texture == "*04water+1~#-/"
    assert faces[0].offset == (-150.0, 3.0) and faces[0].rotation == 45
    assert faces[0].scale == (-1.0, 1.0)
    assert (faces[0].line, faces[0].column) == (8, 1)
    assert faces[1].texture == "quoted name"
    assert faces[2].texture == "{fence"


def test_point_entities_and_brush_entities() -> None:
    text = (WORLD + CUBE + "}\n"
            '{\n"classname" "light"\n"origin" "0 0 32"\n"light" "300"\n}\n'
            '{\n"classname" "func_door"\n' + CUBE + CUBE + "}\n")
    m = parse_map(text)
    assert [e.classname for e in m.entities] == ["worldspawn", "light", "func_door"]
    assert m.entities[1].brushes == []
    assert m.entities[1].keys["origin"] == "0 0 32"
    assert len(m.entities[2].brushes) == 2
    assert (m.entities[1].line, m.entities[1].column) == (12, 1)


def test_write_map_round_trip() -> None:
    text = (WORLD + '"wad" "gfx/base.wad"\n' + CUBE +
            '{\n( 0.125 -3 1e-05 ) ( 0 1 0 ) ( 1 0 0 ) "two words" [ 0.7071067811865476 0 '
            '0.7071067811865476 3.25 ] [ 0 -1 0 -7 ] 12.5 0.3 -0.25 7 8 1.5\n'
            '( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) +0slip 1 2 3 4 5\n}\n}\n'
            '{\n"classname" "info_player_start"\n"angle" ""\n}\n')
    m = parse_map(text, "round.map")
    again = parse_map(write_map(m), "round.map")
    assert again == m
    assert again.worldspawn.brushes[1].faces[0].uaxis == (0.7071067811865476, 0,
                                                          0.7071067811865476)
    assert again.worldspawn.brushes[1].faces[0].q2 == (7, 8, 1.5)


def test_write_map_round_trip_of_a_real_map() -> None:
    m = read_map(corpus() / "d5_start.map")
    assert parse_map(write_map(m), m.path) == m


# --- errors: message, line and column ------------------------------------------------------

@pytest.mark.parametrize("text, line, column, words", [
    (WORLD + '"wad" "gfx/base.wad\n}\n', 3, 7, "unterminated quoted string"),
    (WORLD + "{\n( 0 0 0 ( 0 1 0 ) ( 1 0 0 ) t 0 0 0 1 1\n}\n}\n", 4, 9,
     "expected ')' after the third coordinate, found '('"),
    (WORLD + "{\n( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 foo t 0 0 0 1 1\n}\n}\n", 4, 29,
     "expected ')' after the third coordinate, found 'foo'"),
    (WORLD + "{\n( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) t 0 0 0 abc 1\n}\n}\n", 4, 39,
     "expected a number for the x scale, found 'abc'"),
    (WORLD + "{\n( 0 0 0 ) ( 0 x 0 ) ( 1 0 0 ) t 0 0 0 1 1\n}\n}\n", 4, 15,
     "expected a number for the y coordinate of the second point, found 'x'"),
    (WORLD + "{\n( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) t [ 1 0 0 0 ] [ 0 1 0 0 0 ] 0 1 1\n}\n}\n",
     4, 55, "expected ']' after the v offset, found '0'"),
    (WORLD + "{\n( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) t 0 0 0 1 1 0 0.5 0\n}\n}\n", 4, 45,
     "expected a whole number for the Quake 2 flags, found '0.5'"),
    (WORLD + "{\npatchDef2\n{\ntoxic\n( 3 3 0 0 0 )\n}\n}\n}\n", 4, 1,
     "patchDef2 is not supported: brushwork reads Quake standard, Valve 220 and Quake 2"),
    (WORLD + "{\n  brushDef3\n{\n}\n}\n}\n", 4, 3, "brushDef3 is not supported"),
    (WORLD + CUBE[:-2], 10, 1, "unexpected end of file inside a brush (opened at line 3)"),
    (WORLD + "{\n( 0 0 0 ) ( 0 1 0 ) ( 1 0", 4, 26,
     "unexpected end of file inside a face (started at line 4)"),
    (WORLD, 3, 1, "unexpected end of file inside an entity (opened at line 1)"),
    ("junk\n" + WORLD + "}\n", 1, 1, "expected '{' to open an entity, found 'junk'"),
    (WORLD + "}\n\n  stray\n", 5, 3, "expected '{' to open an entity, found 'stray'"),
    (WORLD + '"targetname" }\n', 3, 14, "expected a quoted value after the key"),
    (WORLD + "classname\n}\n", 3, 1, "expected a quoted key"),
    ("", 1, 1, "no entities"),
    ("// only a comment\n", 1, 1, "no entities"),
    ('{\n"classname" "light"\n}\n', 1, 1, "the first entity must be worldspawn"),
])
def test_errors_say_where_and_what(text: str, line: int, column: int, words: str) -> None:
    err = error_of(text)
    assert words in err.message
    assert (err.path, err.line, err.column) == ("bad.map", line, column)
    assert str(err).startswith(f"bad.map:{line}:{column}: error: ")


def test_read_map_errors_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "broken.map"
    bad.write_bytes(b'{\r\n"classname" "worldspawn"\r\n{\r\n( 0 0 0 ) ( 0 1 0 ) ( 1 0 0 ) '
                    b'\xe9t\xe9 0 0 0 1 zz\r\n}\r\n}\r\n')
    with pytest.raises(BrushworkError) as info:
        read_map(bad)
    assert info.value.path == str(bad)
    assert (info.value.line, info.value.column) == (4, 43)
    with pytest.raises(BrushworkError):
        read_map(tmp_path / "missing.map")


def test_read_map_latin1(tmp_path: Path) -> None:
    f = tmp_path / "accents.map"
    f.write_bytes(b'{\n"classname" "worldspawn"\n"message" "Ch\xe2teau"\n}\n')
    assert read_map(f).worldspawn.keys["message"] == "Ch\u00e2teau"


# --- the corpus ------------------------------------------------------------------------------

# file: (entities at least, world brushes, all brushes, lights)
CORPUS_COUNTS = {
    "d1_q1_sunlight.map": (2, 6, 6, 0),
    "d2_testshadows.map": (9, 7, 33, 1),
    "d3_house.map": (33, 48, 50, 14),
    "d4_office.map": (102, 131, 150, 38),
    "d5_start.map": (98, 86, 253, 18),
    "d6_e1m1.map": (369, 1163, 1257, 198),
    "d7_lq_e0m1.map": (424, 667, 1074, 104),
    "d8_lq_e1m1.map": (1589, 1640, 3926, 296),
}


@pytest.mark.parametrize("name", sorted(CORPUS_COUNTS))
def test_corpus_maps_parse(name: str) -> None:
    m = read_map(corpus() / name)
    entities, world, total, lights = CORPUS_COUNTS[name]
    assert m.worldspawn.classname == "worldspawn"
    assert len(m.entities) == entities
    assert len(m.worldspawn.brushes) == world
    assert sum(len(e.brushes) for e in m.entities) == total
    assert sum(e.classname.startswith("light") for e in m.entities) == lights
    faces = [f for e in m.entities for b in e.brushes for f in b.faces]
    assert all(len(b.faces) >= 4 for e in m.entities for b in e.brushes)
    valve = name in ("d1_q1_sunlight.map", "d5_start.map", "d7_lq_e0m1.map", "d8_lq_e1m1.map")
    assert all((f.uaxis is not None) == valve for f in faces)


def test_corpus_house_has_fifty_brushes() -> None:
    m = read_map(corpus() / "d3_house.map")
    assert 45 <= len(m.worldspawn.brushes) <= 55
    assert m.worldspawn.keys["message"] == "House of Chaos"


def test_ericw_testmaps_parse_or_fail_cleanly() -> None:
    folder = corpus() / "ericw-testmaps"
    files = sorted(folder.glob("q1_*.map")) + sorted(folder.glob("qbsp_*.map"))
    assert files
    parsed = 0
    for f in files:
        try:
            m = read_map(f)
        except BrushworkError as err:
            assert err.path == str(f)
            continue
        assert m.entities[0].keys.get("classname") == "worldspawn", f
        parsed += 1
    assert parsed >= len(files) * 0.9


def test_q2_testmap_columns() -> None:
    m = read_map(corpus() / "ericw-testmaps" / "q2_alphatest_solid.map")
    faces = [f for e in m.entities for b in e.brushes for f in b.faces]
    assert any(f.q2 == (0, 33554432, 0) for f in faces)
    assert all(f.q2 is None or isinstance(f.q2[1], int) for f in faces)
