"""QLIT version 1 files."""

import numpy as np
import pytest

from brushwork.errors import BrushworkError
from brushwork.formats.litfile import decode_lit, encode_lit, read_lit, write_lit


def test_round_trip(tmp_path):
    rgb = np.arange(30, dtype=np.uint8).reshape(10, 3)
    data = encode_lit(rgb)
    assert data[:4] == b"QLIT" and data[4:8] == b"\x01\0\0\0" and len(data) == 8 + 30
    assert np.array_equal(decode_lit(data), rgb)
    write_lit(tmp_path / "a.lit", rgb)
    assert np.array_equal(read_lit(tmp_path / "a.lit"), rgb)
    assert [p.name for p in tmp_path.iterdir()] == ["a.lit"]


def test_bad_files():
    with pytest.raises(BrushworkError, match="QLIT"):
        decode_lit(b"QLTT\x01\0\0\0abc")
    with pytest.raises(BrushworkError, match="version 2"):
        decode_lit(b"QLIT\x02\0\0\0abc")
    with pytest.raises(BrushworkError, match="multiple of 3"):
        decode_lit(b"QLIT\x01\0\0\0ab")
