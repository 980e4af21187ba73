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
        "bsp": "db5e3cb946b9daa7827eb21b6e355b60a7fa926583f79a413f7cd0422dce699d",
        "prt": "2eafd109d1889631add5a617b4cdb7efe47a0fbf44fdbc89360f50c97589f5d1",
        "vis": "9bcf44251e92316d433cfc808bf2c5a6712041eaeab26c3934d8b22fce971aa4",
        "light": "201c3a55be7990b10a3da735ad6ee7520446fa1ab6d746e29ed76831bed966cd",
        "lit": "c60578bda30e93f096b89855f623bcefe04a4dfa2f0c8ac9ea6499d968c3bba0",
    },
    "d5_start": {
        "bsp": "ef061b925b4906333742694ecee3e8555017fa4bf20871c07f32432f8e929da0",
        "prt": "ca8e35330d5ace9c3ae50ad63c2141fc8f1b7684dfb91e158fada5322f75c1c1",
        "vis": "98e8f36e44610e4e926ff926d09a5658f99815acc7054191647a3a0affa7e930",
        "light": "1947671ecd7f2b633793d9aa8371918258827cbe3b4cea2b2f98eb2618961a72",
        "lit": "1e7a81f51926404f4c6a3ab83a7105c9c54a0372007b1e334d224666eb762e9e",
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
