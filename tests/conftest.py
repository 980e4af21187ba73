"""Shared fixtures: corpus levels compiled once per test session."""

from __future__ import annotations

import os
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


@pytest.fixture(scope="session")
def xvfb_display():
    """A private X server (Xvfb, 1280x720) for tests that open real windows; its DISPLAY."""
    import shutil
    import subprocess

    if not shutil.which("Xvfb"):
        pytest.skip("Xvfb is not installed (Debian package xvfb): no X server to open a "
                    "window on")
    read, write = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x720x24",
                             "-nolisten", "tcp", "+extension", "GLX"], pass_fds=(write,),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as fh:
        number = fh.readline().strip()
    if not number:
        proc.kill()
        pytest.skip("Xvfb did not start")
    try:
        yield f":{number}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)
