"""All released levels of ../shared/corpus/realworld/ (slow: about ten minutes of CPU each
time; run with `pytest -m slow tests/test_realworld.py`).

Each compiles with the reference compiler's leak verdict (they are all sealed), passes
`brushwork check` and the tree checks of bench/bench_realworld.py, and has face and leaf
counts within 40% of the reference's.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REALWORLD = ROOT.parent / "shared" / "corpus" / "realworld"
WADS = REALWORLD.parent / "wads"


def _levels() -> list[dict]:
    table = REALWORLD / "EXPECTED.tsv"
    if not table.is_file():
        return []
    with open(table, newline="") as fh:
        return list(csv.DictReader(fh, delimiter="\t"))


LEVELS = _levels()


@pytest.mark.slow
@pytest.mark.skipif(not LEVELS, reason="../shared/corpus/realworld not present")
@pytest.mark.parametrize("row", LEVELS, ids=[r["level"] for r in LEVELS])
def test_released_level(row, tmp_path):
    from brushwork.bsp.compile import compile_map
    from brushwork.formats import bspfile
    from brushwork.geometry.check import check_file

    sys.path.insert(0, str(ROOT / "bench"))
    from bench_realworld import tree_problems

    src = REALWORLD / row["level"]
    r = compile_map(src, wadpath=[WADS], output=tmp_path / (src.stem + ".bsp"))
    assert ("yes" if r.leaked else "no") == row["anchor_leaks"]
    assert check_file(r.bsp_path).problems == []
    bsp = bspfile.read_bsp(r.bsp_path)
    assert tree_problems(bsp) == []
    for ours, theirs in ((len(bsp.faces), row["faces"]), (len(bsp.leaves), row["leafs"])):
        assert abs(ours / int(theirs) - 1) <= 0.4, (ours, theirs)
