"""`brushwork watch`: a save gives a quick compile, a quiet spell a full one, a bad save
leaves the last good level in place, and the files appear together."""

from __future__ import annotations

import shutil
import threading
import time
from pathlib import Path

import numpy as np

from brushwork.bsp.options import QbspOptions
from brushwork.formats.bspfile import read_bsp
from brushwork.progress import Reporter
from brushwork.watch import WatchOptions, watch

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
WAIT = 120.0  # seconds: a ceiling for a compile on a busy machine, not a timing test


class Watching:
    """`watch` on a thread of its own, with each compile it reports."""

    def __init__(self, map_path: Path, quiet_time: float) -> None:
        self.results = []
        self.reporter = Reporter()
        self.stopped = False
        opts = WatchOptions(bsp=QbspOptions(), quiet_time=quiet_time, threads=1)
        self.thread = threading.Thread(target=watch, args=(map_path, opts, self.reporter),
                                       kwargs={"stop": lambda: self.stopped,
                                               "on_compiled": self.results.append},
                                       daemon=True)
        self.thread.start()

    def wait_for(self, n: int, *, messages: str | None = None) -> None:
        end = time.monotonic() + WAIT
        while len(self.results) < n and time.monotonic() < end:
            if messages and any(messages in m for _, m in self.reporter.messages):
                return
            time.sleep(0.05)
        if messages:
            assert any(messages in m for _, m in self.reporter.messages), \
                self.reporter.messages
        else:
            assert len(self.results) >= n, self.reporter.messages

    def stop(self) -> None:
        self.stopped = True
        self.thread.join(WAIT)


def save(path: Path, text: str) -> None:
    """Save as an editor does, and make sure the time stamp moves on."""
    before = path.stat().st_mtime_ns
    path.write_text(text)
    if path.stat().st_mtime_ns == before:
        time.sleep(0.02)
        path.write_text(text)


def test_each_save_compiles_and_a_quiet_spell_compiles_fully(tmp_path):
    for name in ("example.map", "example.wad", "example.rad"):
        shutil.copy(EXAMPLES / name, tmp_path / name)
    level = tmp_path / "example.map"
    w = Watching(level, quiet_time=1.0)
    try:
        w.wait_for(1)
        quick = w.results[0]
        assert not quick.full and not quick.leaked
        bsp = read_bsp(level.with_suffix(".bsp"))
        assert level.with_suffix(".prt").is_file() and level.with_suffix(".lit").is_file()
        # quick: no clip hulls (models point at no clip node), but lit
        assert (bsp.models["headnode"][:, 1] <= 0).all() or len(bsp.clipnodes) == 0
        assert len(bsp.lighting) > 0
        # left alone, the level is compiled fully: clip hulls and full vis
        w.wait_for(2)
        assert w.results[1].full
        full = read_bsp(level.with_suffix(".bsp"))
        assert len(full.clipnodes) > 0
        # a save with a change: a light taken out shows in the next compile
        text = level.read_text()
        lights = text.count('"classname" "light"')
        assert lights > 1
        start = text.index('"classname" "light"')
        cut_from = text.rindex("{", 0, start)
        cut_to = text.index("}", start) + 1
        save(level, text[:cut_from] + text[cut_to:])
        w.wait_for(3)
        assert not w.results[2].full
        ents = read_bsp(level.with_suffix(".bsp")).entity_list()
        assert sum(e.get("classname") == "light" for e in ents) == lights - 1
        # a bad save: the error is reported, the last good level stays
        good = level.with_suffix(".bsp").read_bytes()
        save(level, text[:200])
        w.wait_for(4, messages="quick compile failed")
        assert level.with_suffix(".bsp").read_bytes() == good
    finally:
        w.stop()
    assert not w.thread.is_alive()
    work = tmp_path / ".example.watch"
    assert not any(p.suffix == ".bsp" for p in work.iterdir()) if work.exists() else True
    assert np.isfinite(quick.seconds)


def test_watch_command_on_a_missing_map_is_one_error_line(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "brushwork", "watch", str(tmp_path / "nope")],
                       capture_output=True, text=True, timeout=120, check=False)
    assert r.returncode == 2
    assert r.stderr.strip() == f"{tmp_path / 'nope'}: error: no such file"
    assert list(tmp_path.iterdir()) == []
