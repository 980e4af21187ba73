"""Smaller input checks: portal-file counts and numbers, lights-file bounds, and one wording
for a file that is not there, whichever command meets it."""

from __future__ import annotations

import pytest

from brushwork.cli import main as cli_main
from brushwork.errors import BrushworkError
from brushwork.formats.prtfile import decode_prt
from brushwork.formats.radfile import MAX_INTENSITY, parse_rad

SQUARE = "4 {a} {b} (64 0 0) (64 0 64) (64 64 64) (64 64 0)"


def prt1(count: int, portals: int, leaves: int = 3) -> str:
    rows = [SQUARE.format(a=i % (leaves - 1), b=i % (leaves - 1) + 1) for i in range(portals)]
    return "\n".join(["PRT1", str(leaves), str(count), *rows]) + "\n"


def test_prt_header_counts_fewer_portals_than_listed():
    decode_prt(prt1(7, 7), "ok.prt")
    with pytest.raises(BrushworkError) as info:
        decode_prt(prt1(2, 7), "short.prt")
    assert info.value.path == "short.prt" and info.value.line == 6  # the first extra portal
    assert "after the last of the 2 portals" in info.value.message
    with pytest.raises(BrushworkError, match="unexpected end"):
        decode_prt(prt1(9, 7), "long.prt")


@pytest.mark.parametrize("bad", ["nan", "inf", "1e400", "-1e300", "0x10", "1_0"])
def test_prt_coordinates_are_finite_numbers_in_range(bad):
    text = prt1(2, 2).replace("(64 64 64)", f"(64 {bad} 64)", 1)
    with pytest.raises(BrushworkError) as info:
        decode_prt(text, "bad.prt")
    assert info.value.line == 4 and "coordinate" in info.value.message


def test_prt_counts_are_bounded():
    with pytest.raises(BrushworkError, match="over"):
        decode_prt("PRT2\n1000000000000\n2\n0\n", "huge.prt")


@pytest.mark.parametrize("line, column", [
    ("light 255 255 255 1e300", 19), ("light 255 255 255 nan", 19),
    ("light 255 255 255 1e400", 19), ("light 1e9 255 255 300", 7),
    ("light 255 255 255 -5", 19), (f"light 255 255 255 {MAX_INTENSITY * 2:g}", 19),
])
def test_glow_values_are_bounded(line, column):
    assert parse_rad(f"light 255 255 255 {MAX_INTENSITY:g}", "ok.rad")["light"].intensity \
        == MAX_INTENSITY
    with pytest.raises(BrushworkError) as info:
        parse_rad("// lights\n" + line, "l.rad")
    assert (info.value.path, info.value.line, info.value.column) == ("l.rad", 2, column)


def test_lights_file_with_cr_line_ends():
    table = parse_rad("a 255 0 0 100\rb 0 255 0 200\r", "cr.rad")
    assert sorted(table) == ["a", "b"]


@pytest.mark.parametrize("argv, missing", [
    (["bsp", "{d}/nope.map"], "{d}/nope.map"),
    (["vis", "{d}/nope.bsp"], "{d}/nope.bsp"),
    (["light", "{d}/nope.bsp"], "{d}/nope.bsp"),
    (["view", "{d}/nope.bsp", "--screenshot", "{d}/x.png"], "{d}/nope.bsp"),
    (["light", "{d}/room.bsp", "--lights", "{d}/nope.rad"], "{d}/nope.rad"),
    (["vis", "{d}/room.bsp"], "{d}/room.prt"),
])
def test_a_missing_file_is_worded_one_way(tmp_path, capsys, argv, missing):
    if "room.bsp" in " ".join(argv):
        (tmp_path / "room.map").write_text(_room())
        assert cli_main(["bsp", str(tmp_path / "room.map")]) == 0
        (tmp_path / "room.prt").unlink()
        capsys.readouterr()
    code = cli_main([a.format(d=tmp_path) for a in argv])
    err = [row for row in capsys.readouterr().err.splitlines() if "error:" in row]
    assert code == 2
    assert len(err) == 1
    assert err[0].startswith(f"{missing.format(d=tmp_path)}: error: no such file")


def _room() -> str:
    from brushwork.formats.mapbuild import hollow, level

    return level(hollow(-64, -64, 0, 64, 64, 96, "wall"),
                 [{"classname": "info_player_start", "origin": "0 0 32"}])


def test_a_brace_in_a_value_is_a_value(tmp_path, capsys):
    """`"message" "}"` is a key and its value to an engine; the level it compiles to is sound."""
    text = _room().replace('"classname" "worldspawn"\n',
                           '"message" "}"\n"classname" "worldspawn"\n', 1)
    path = tmp_path / "brace.map"
    path.write_text(text)
    assert cli_main(["bsp", str(path)]) == 0
    assert cli_main(["check", str(tmp_path / "brace.bsp")]) == 0
