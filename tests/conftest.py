"""Shared fixtures: corpus levels compiled once per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"


@pytest.fixture(scope="session")
def compiled_corpus(tmp_path_factory):
    """A function: corpus level name -> QbspResult, compiling each level at most once."""
    if not CORPUS.is_dir():
        pytest.skip("../shared/corpus not present")
    from brushwork.bsp.compile import compile_map

    folder = tmp_path_factory.mktemp("corpus")
    done: dict[str, object] = {}

    def get(name: str):
        if name not in done:
            done[name] = compile_map(CORPUS / f"{name}.map", wadpath=[CORPUS / "wads"],
                                     output=folder / f"{name}.bsp")
        return done[name]

    return get
