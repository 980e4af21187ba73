"""Portal files round-trip, read other compilers' variants, and report bad input by line."""

from __future__ import annotations

import numpy as np
import pytest

from brushwork.errors import BrushworkError
from brushwork.formats.prtfile import PortalFile, decode_prt, encode_prt, read_prt, write_prt


def _square(x: float) -> np.ndarray:
    return np.array([[x, 0, 0], [x, 0, 64], [x, 64.5, 64], [x, 64.5, 0]], dtype=np.float64)


def test_prt1_round_trip(tmp_path):
    prt = PortalFile(num_leafs=3, portals=[(0, 1, _square(64)), (1, 2, _square(128.125))])
    path = tmp_path / "level.prt"
    write_prt(path, prt)
    text = path.read_text()
    assert text.splitlines()[:3] == ["PRT1", "3", "2"]
    assert text.splitlines()[3] == "4 0 1 (64 0 0) (64 0 64) (64 64.5 64) (64 64.5 0)"
    back = read_prt(path)
    assert back.num_leafs == 3 and back.num_clusters is None
    assert [(a, b) for a, b, _ in back.portals] == [(0, 1), (1, 2)]
    np.testing.assert_allclose(back.portals[1][2], _square(128.125))
    # deterministic
    assert encode_prt(prt) == text
    assert not list(tmp_path.glob(".*tmp"))


def test_six_decimals_and_no_negative_zero():
    w = np.array([[1 / 3, -0.0, -1e-9], [1, 2, 3], [4, 5, 6]], dtype=np.float64)
    line = encode_prt(PortalFile(2, [(0, 1, w)])).splitlines()[3]
    assert line == "3 0 1 (0.333333 0 0) (1 2 3) (4 5 6)"


def test_prt2_round_trip(tmp_path):
    prt = PortalFile(num_leafs=4, portals=[(0, 1, _square(0))], num_clusters=2,
                     leaf_clusters=[0, 0, 1, 1])
    path = tmp_path / "d.prt"
    write_prt(path, prt)
    lines = path.read_text().splitlines()
    assert lines[:4] == ["PRT2", "4", "2", "1"]
    assert lines[5:] == ["0 1 -1", "2 3 -1"]
    back = read_prt(path)
    assert back.num_leafs == 4 and back.num_clusters == 2
    assert back.leaf_clusters == [0, 0, 1, 1]


def test_prt1_am_and_other_compilers_spacing():
    text = ("PRT1-AM\n2\n1\n3\n4 0 1 (0 0 0 ) (0 0 64 ) (0 64 64 ) (0 64 0 ) \n"
            "0\n0\n1\n")
    prt = decode_prt(text)
    assert prt.num_leafs == 3 and prt.num_clusters == 2
    assert prt.leaf_clusters == [0, 0, 1]
    assert prt.portals[0][2].shape == (4, 3)
    # ericw-tools style: trailing spaces, CRLF line ends
    text = "PRT1\r\n2\r\n1\r\n3 0 1 (1.5 2 3) (4 5 6) (7 8 9) \r\n"
    assert decode_prt(text).portals[0][2][0, 0] == 1.5


@pytest.mark.parametrize("text,line,fragment", [
    ("", 1, "empty"),
    ("PRT9\n1\n0\n", 1, "not a portal file"),
    ("PRT1\n2\nx\n", 3, "number of portals"),
    ("PRT1\n2\n1\n3 0 5 (0 0 0) (1 1 1) (2 2 2)\n", 4, "leaf 5"),
    ("PRT1\n2\n2\n3 0 1 (0 0 0) (1 1 1) (2 2 2)\n3 0 1 (0 0 0) (1 q 1) (2 2 2)\n", 5,
     "coordinate"),
    ("PRT1\n2\n1\n3 0 1 (0 0 0) (1 1 1)\n", 4, "end of portal file"),
])
def test_errors_name_the_line(tmp_path, text, line, fragment):
    path = tmp_path / "bad.prt"
    path.write_text(text)
    with pytest.raises(BrushworkError) as info:
        read_prt(path)
    assert info.value.line == line
    assert info.value.path == str(path)
    assert fragment in info.value.message


def test_missing_file(tmp_path):
    with pytest.raises(BrushworkError, match="no such file"):
        read_prt(tmp_path / "nope.prt")
