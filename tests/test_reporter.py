"""The reporter contract: every step's progress stays within its total, long steps have a
total (a bar), work inside a step can still be cancelled, and every reporter has the same
methods (summary, error) whoever listens."""

from __future__ import annotations

from pathlib import Path

import pytest

from brushwork.errors import Cancelled
from brushwork.pipeline import CompileOptions, compile_level
from brushwork.progress import Reporter, Summary

ROOM = Path(__file__).parent / "data" / "check_room.map"   # a room, a door, two lights


class Recorder(Reporter):
    """Records each step's total and the units the stage advanced (before any clamping)."""

    def __init__(self, cancel_at: str | None = None) -> None:
        super().__init__()
        self.steps: list[list] = []
        self.cancel_at = cancel_at

    def begin(self, step, total=None):
        super().begin(step, total)
        self.steps.append([step, total, 0])
        if step == self.cancel_at:
            self.cancel_requested = True   # as the window's button does, mid-step

    def advance(self, n=1):
        self.steps[-1][2] += n
        super().advance(n)


def test_no_step_passes_its_total_and_the_slow_ones_have_bars(tmp_path):
    level = tmp_path / "room.map"
    level.write_bytes(ROOM.read_bytes())
    rec = Recorder()
    compile_level(level, CompileOptions(), rec)
    over = [(s, t, d) for s, t, d in rec.steps if t is not None and d > t]
    assert over == []
    names: dict[str, int | None] = {}
    for step, total, _ in rec.steps:
        names.setdefault(step, total)   # the first "write" and "read" are the bsp stage's
    # the steps that take seconds on a real level all count their units
    for step in ("map", "brushes", "tree", "tree 2", "portals", "faces", "models", "hulls", "merge",
                 "write", "read", "might see", "full vis", "direct light"):
        assert names.get(step), f"step {step!r} has no total: {sorted(names)}"


def test_cancel_stops_the_sub_model_step(tmp_path):
    level = tmp_path / "room.map"
    level.write_bytes(ROOM.read_bytes())
    rec = Recorder(cancel_at="models")
    with pytest.raises(Cancelled):
        compile_level(level, CompileOptions(novis=True, nolight=True), rec)
    assert rec.steps[-1][0] == "models" and rec.steps[-1][2] == 0


def test_every_reporter_keeps_summaries_errors_and_clamps_progress():
    r = Reporter()
    s = Summary("bsp")
    r.summary(s)
    r.error("x.map:1:1: error: expected a brush")
    assert r.summaries == [s]
    assert ("error", "x.map:1:1: error: expected a brush") in r.messages
    r.begin("tree", 5)
    r.advance(4)
    r.advance(4)
    assert r.done == 5
    part = r.part()
    part.warning("a sliver")
    assert r.warnings == ["a sliver"]
    r.cancel_requested = True
    with pytest.raises(Cancelled):
        part.check_cancel()
