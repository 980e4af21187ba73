"""Lights files: syntax, comments, case, errors with line and column."""

from pathlib import Path

import pytest

from brushwork.errors import BrushworkError
from brushwork.formats.radfile import lights_for_level, parse_rad


def test_entries_comments_and_case():
    text = ("// glowing textures\n"
            "\n"
            "LIGHT1_1   255 128 0  200   // orange lamp\n"
            "tlight02 1 1 1 50\n")
    table = parse_rad(text)
    assert set(table) == {"light1_1", "tlight02"}
    lamp = table["light1_1"]
    assert lamp.name == "LIGHT1_1"
    assert lamp.color == pytest.approx((1.0, 128 / 255, 0.0))
    assert lamp.intensity == 200
    assert table["tlight02"].color == (1.0, 1.0, 1.0)


def test_later_entry_wins():
    table = parse_rad("lamp 255 0 0 10\nLAMP 0 255 0 20\n")
    assert table["lamp"].intensity == 20
    assert table["lamp"].color == pytest.approx((0.0, 1.0, 0.0))


def test_bad_number_reports_line_and_column():
    with pytest.raises(BrushworkError) as err:
        parse_rad("a 1 1 1 10\nlamp 255 x 0 100\n", "lights.rad")
    assert err.value.line == 2 and err.value.column == 10
    assert "green" in str(err.value) and str(err.value).startswith("lights.rad:2:10: error")


def test_wrong_field_count():
    with pytest.raises(BrushworkError) as err:
        parse_rad("lamp 255 255 255\n")
    assert err.value.line == 1 and "5 fields" in err.value.message
    with pytest.raises(BrushworkError) as err:
        parse_rad("   lamp 1 2 3 4 5\n")
    assert err.value.column == 17


def test_negative_rejected():
    with pytest.raises(BrushworkError) as err:
        parse_rad("lamp 1 1 1 -5\n")
    assert err.value.column == 12


def test_level_files_order(tmp_path: Path):
    (tmp_path / "lights.rad").write_text("lamp 255 255 255 100\nother 1 1 1 5\n")
    (tmp_path / "level.rad").write_text("LAMP 255 0 0 300\n")
    table = lights_for_level(tmp_path / "level.bsp")
    assert table["lamp"].intensity == 300 and table["other"].intensity == 5
    given = tmp_path / "mine.txt"
    given.write_text("zzz 1 1 1 1\n")
    assert set(lights_for_level(tmp_path / "level.bsp", given)) == {"zzz"}
    with pytest.raises(BrushworkError):
        lights_for_level(tmp_path / "level.bsp", tmp_path / "missing.rad")
    assert lights_for_level(tmp_path / "sub.bsp") == {k: v for k, v in parse_rad(
        (tmp_path / "lights.rad").read_text()).items()}
