"""Point files: what the bsp stage writes on a leak is what the viewer reads back."""

from __future__ import annotations

import numpy as np
import pytest

from brushwork.errors import BrushworkError
from brushwork.formats.ptsfile import decode_pts, read_pts, write_pts


def test_round_trip_three_decimals(tmp_path):
    pts = np.array([[0, 0, 32], [-128.25, 64.5, 1e-4], [1, 2, 3]], dtype=np.float64)
    write_pts(tmp_path / "a.pts", pts)
    assert (tmp_path / "a.pts").read_text().splitlines()[1] == "-128.250 64.500 0.000"
    assert np.allclose(read_pts(tmp_path / "a.pts"), np.round(pts, 3))


def test_blank_lines_skipped_and_a_bad_line_named():
    assert decode_pts(b"1 2 3\n\n4 5 6\n").shape == (2, 3)
    assert decode_pts(b"").shape == (0, 3)
    with pytest.raises(BrushworkError) as exc:
        decode_pts(b"1 2 3\n4 five 6\n", "leak.pts")
    assert str(exc.value).startswith("leak.pts:2: error: expected three numbers")
    with pytest.raises(BrushworkError, match="leak.pts:1: error"):
        decode_pts(b"1 2\n", "leak.pts")
