"""The same input gives the same bytes: small corpus levels through bsp, vis and light.

Each file is compared with a SHA-256 digest recorded from a known-good compile, so a change
meant only to reshape the code cannot change what a level compiles to. A change that is
meant to change the output (a fix in the tree, in light) updates the table on purpose:

    PYTHONPATH=src python tests/test_same_bytes.py --write

compiles the levels with the current code and rewrites DIGESTS below (without `--write` it only
prints the table). Say in the commit message why the bytes changed.
"""

from __future__ import annotations

import hashlib
import shutil
import sys
from pathlib import Path

import pytest

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"
LEVELS = ("d3_house", "d5_start")

# level -> output -> SHA-256. "bsp" is the .bsp as the bsp stage writes it, "vis" after vis,
# "light" after light.
DIGESTS = {
    "d3_house": {
        "bsp": "7cf95906545d6b5735e8e2d92fcf75b761c06848c0dab05615bdd9ce83277f2c",
        "prt": "97a5c752721caf8713b06fe610d559c29b11c6940050eb7639e91805ac404b43",
        "vis": "801bad306386a8271ebf4b74c0db6a6616d757508abb7b72bb2ea439abef283f",
        "light": "3a69f83078e337fcd8aadca036dd72e8b79ead9bc987e479381422f7a1353249",
        "lit": "f53f9276be1ad104657de26abf1fd528350a1eef15a4c370c4b97927684cfcfd",
    },
    "d5_start": {
        "bsp": "ef061b925b4906333742694ecee3e8555017fa4bf20871c07f32432f8e929da0",
        "prt": "ca8e35330d5ace9c3ae50ad63c2141fc8f1b7684dfb91e158fada5322f75c1c1",
        "vis": "c1555cde2c958519db70ef719c381138c04223c0be1f7e6aa8765107fb68135f",
        "light": "d1f394dc64fbb647529a76acbaa668955728a52a0e34eeb22810f86282937c69",
        "lit": "920f79d1b95f7549551261275f9720a15375ac16ba93ba75a1f36f9627c3aab9",
    },
}


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def compile_digests(name: str, folder: Path) -> dict[str, str]:
    """Compile corpus level `name` in `folder` through the three stages; each output's digest."""
    from brushwork.bsp.compile import compile_map
    from brushwork.light.compile import light_bsp
    from brushwork.vis.compile import vis_bsp

    src = folder / f"{name}.map"
    shutil.copyfile(CORPUS / f"{name}.map", src)
    result = compile_map(src, wadpath=[CORPUS / "wads"])
    bsp = result.bsp_path
    out = {"bsp": _sha(bsp), "prt": _sha(bsp.with_suffix(".prt"))}
    vis_bsp(bsp)
    out["vis"] = _sha(bsp)
    light_bsp(bsp)
    out["light"] = _sha(bsp)
    out["lit"] = _sha(bsp.with_suffix(".lit"))
    return out


@pytest.mark.skipif(not CORPUS.is_dir(), reason="../shared/corpus not present")
@pytest.mark.parametrize("name", LEVELS)
def test_corpus_level_compiles_to_the_recorded_bytes(name, tmp_path):
    assert compile_digests(name, tmp_path) == DIGESTS[name]


def _table() -> str:
    import tempfile

    lines = ["DIGESTS = {"]
    for level in LEVELS:
        with tempfile.TemporaryDirectory() as tmp:
            digests = compile_digests(level, Path(tmp))
        lines.append(f'    "{level}": {{')
        lines += [f'        "{key}": "{value}",' for key, value in digests.items()]
        lines.append("    },")
    return "\n".join(lines) + "\n}\n"


if __name__ == "__main__":
    if not CORPUS.is_dir():
        sys.exit(f"{CORPUS} not present")
    table = _table()
    print(table, end="")
    if "--write" in sys.argv[1:]:
        me = Path(__file__)
        text = me.read_text()
        start = text.index("DIGESTS = {\n")
        end = text.index("\n}\n", start) + 3
        me.write_text(text[:start] + table + text[end:])
        print(f"written to {me}")
