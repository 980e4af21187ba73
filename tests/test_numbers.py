"""Numbers from the user's files: every one that reaches geometry is finite and in range, or
the run stops with one line naming the file, line and column (the bad value itself)."""

from __future__ import annotations

import shutil

import pytest

from brushwork.cli import main as cli_main
from brushwork.errors import BrushworkError
from brushwork.formats import bspfile
from brushwork.formats.keyvalues import EntityKeys, key_number, key_numbers, key_vector
from brushwork.formats.mapbuild import box, entity, hollow, level
from brushwork.formats.mapfile import parse_map


def room_map(player_origin: str = "0 0 32", door_origin: str | None = None,
             light_keys: dict[str, str] | None = None) -> str:
    text = level(hollow(-128, -128, 0, 128, 128, 128, "wall"),
                 [{"classname": "info_player_start", "origin": player_origin},
                  {"classname": "light", "origin": "0 0 96", "light": "300",
                   **(light_keys or {})}])
    if door_origin is not None:
        text += entity({"classname": "func_door", "origin": door_origin},
                       [box(-16, -16, 0, 16, 16, 32, "door")])
    return text


def run(capsys, *argv: str) -> tuple[int, str]:
    """Exit status and the one error line (progress and warnings share stderr)."""
    code = cli_main(list(argv))
    err = capsys.readouterr().err
    assert "Traceback" not in err
    errors = [row for row in err.splitlines() if "error:" in row]
    assert len(errors) <= 1, errors
    return code, errors[0] if errors else ""


def value_column(text: str, line: int, key: str) -> int:
    """1-based column of the first character of `key`'s value on `line`."""
    row = text.splitlines()[line - 1]
    return row.index(f'"{key}" "') + len(key) + 5


@pytest.mark.parametrize("origin", ["1e300 0 0", "nan 0 0", "1e400 0 0", "x y z", "0 0",
                                    "0 " + "9" * 400 + " 0", "inf 0 0"],
                         ids=["1e300", "nan", "1e400", "xyz", "two", "400digits", "inf"])
@pytest.mark.parametrize("where", ["point", "brush"])
def test_bad_origin_is_an_error_at_the_value(tmp_path, capsys, origin, where):
    text = room_map(origin, None) if where == "point" else room_map("0 0 32", origin)
    path = tmp_path / "bad.map"
    path.write_text(text)
    before = path.read_bytes()
    code, err = run(capsys, "bsp", str(path))
    line = next(i for i, row in enumerate(text.splitlines(), 1)
                if f'"origin" "{origin}"' in row)
    assert code == 2
    start = value_column(text, line, "origin")
    name, at_line, at_column, rest = err.split(":", 3)
    assert (name, int(at_line)) == (str(path), line)
    assert start <= int(at_column) < start + len(origin)  # at the value, or its bad number
    assert rest.startswith(" error: the key 'origin' ")
    assert path.read_bytes() == before
    assert not (tmp_path / "bad.bsp").exists()


@pytest.mark.parametrize("face, column", [
    ("( 1e400 0 0 ) ( 1 0 0 ) ( 0 1 0 ) tex 0 0 0 1 1", 3),
    ("( 0 0 0 ) ( 1 0 0 ) ( 0 1 " + "7" * 400 + " ) tex 0 0 0 1 1", 27),
    ("( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) tex 1e309 0 0 1 1", 35),
    ("( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) tex 0 0 0 1 -2e6", 43),
    ("( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) tex [ 1e300 0 0 0 ] [ 0 1 0 0 ] 0 1 1", 37),
    ("( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) tex 0 0 0 1 1 99999999999 0 0", 45),
], ids=["point-1e400", "point-400digits", "offset", "scale", "valve-axis", "q2-contents"])
def test_face_numbers_out_of_range(face, column):
    text = '{\n"classname" "worldspawn"\n{\n' + face + "\n}\n}\n"
    with pytest.raises(BrushworkError) as info:
        parse_map(text, "f.map")
    assert (info.value.path, info.value.line, info.value.column) == ("f.map", 4, column)


def test_cr_only_line_ends_read_like_lf():
    text = room_map()
    lf = parse_map(text, "lf.map")
    for ending in ("\r", "\r\n"):
        other = parse_map(text.replace("\n", ending), "cr.map")
        assert other.entities == lf.entities
        assert [len(e.brushes) for e in other.entities] == [6, 0, 0]
        assert other.entities[1].keys.positions == lf.entities[1].keys.positions
    bad = text.replace('"0 0 32"', '"x 0 32"').replace("\n", "\r")
    with pytest.raises(BrushworkError) as info:
        key_vector(parse_map(bad, "cr.map").entities[1].keys, "origin")
    assert info.value.line == next(i for i, row in enumerate(text.splitlines(), 1)
                                   if '"0 0 32"' in row)


def test_key_readers():
    keys = EntityKeys({"a": "1 2 3", "b": "", "c": "5", "d": " -2e3  7 "}, path="k.map",
                      positions={"a": (4, 7), "d": (5, 9)})
    assert key_vector(keys, "a") == (1.0, 2.0, 3.0)
    assert key_vector(keys, "b") is None and key_vector(keys, "zz") is None
    assert key_numbers(keys, "c", 3, broadcast=True) == (5.0, 5.0, 5.0)
    assert key_number(keys, "d", 0.0) == -2000.0
    assert key_number(keys, "b", 9.0) == 9.0
    with pytest.raises(BrushworkError) as info:
        key_vector(keys, "d")
    assert (info.value.line, info.value.column) == (5, 9)
    with pytest.raises(BrushworkError) as info:
        key_number(EntityKeys({"x": "1 1e99"}, path="l.bsp", entity=3), "x", 0.0)
    assert str(info.value).startswith("l.bsp: error: entity 3: the key 'x' holds 1e99")


@pytest.fixture(scope="module")
def lit_room(tmp_path_factory):
    """A small compiled room (bsp only), to light with edited entities."""
    folder = tmp_path_factory.mktemp("room")
    path = folder / "room.map"
    path.write_text(room_map())
    assert cli_main(["bsp", str(path)]) == 0
    return folder / "room.bsp"


@pytest.mark.parametrize("key, value", [
    ("light", "1e300"), ("light", "nan"), ("origin", "x y z"), ("_color", "1e400 0 0"),
    ("wait", "inf"), ("mangle", "1e30 0 0"), ("style", "1e300"), ("delay", "9e99"),
])
def test_light_refuses_bad_entity_numbers(tmp_path, capsys, lit_room, key, value):
    path = tmp_path / "room.bsp"
    shutil.copy(lit_room, path)
    bsp = bspfile.read_bsp(path)
    ents = bsp.entity_list()
    light = next(e for e in ents if e.get("classname") == "light")
    light[key] = value
    bsp.entities = bspfile.unparse_entities(ents)
    bspfile.write_bsp(path, bsp)
    before = path.read_bytes()
    code, err = run(capsys, "light", str(path))
    assert code == 2
    assert err.startswith(f"{path}: error: entity {ents.index(light)}: the key '{key}'")
    assert path.read_bytes() == before
    assert not path.with_suffix(".lit").exists()


def test_worldspawn_bounce_is_bounded(tmp_path, capsys, lit_room):
    path = tmp_path / "room.bsp"
    shutil.copy(lit_room, path)
    bsp = bspfile.read_bsp(path)
    ents = bsp.entity_list()
    ents[0]["_bounce"] = "1000000"
    bsp.entities = bspfile.unparse_entities(ents)
    bspfile.write_bsp(path, bsp)
    code, err = run(capsys, "light", str(path))
    assert code == 2 and "_bounce" in err and err.startswith(f"{path}: error: entity 0")


@pytest.mark.parametrize("scale", ["0.001 0.001", "1 0.01", "-0.0005 1"])
def test_tiny_texture_scale_is_an_error_at_the_face(tmp_path, capsys, scale):
    """A scale that puts thousands of texels in a unit would cut a wall into millions of faces
    (each lightmap at most 16 luxels wide): refused at the face instead of running for ever."""
    text = room_map()
    rows = text.splitlines()
    line = next(i for i, row in enumerate(rows, 1) if row.endswith("wall 0 0 0 1 1"))
    rows[line - 1] = rows[line - 1][:-len("1 1")] + scale
    path = tmp_path / "scaled.map"
    path.write_text("\n".join(rows) + "\n")
    code, err = run(capsys, "bsp", str(path))
    assert code == 2
    assert err.startswith(f"{path}:{line}:1: error: the texture scale")
    assert not (tmp_path / "scaled.bsp").exists()
