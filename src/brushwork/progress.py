"""Progress and log reporting that stages call without knowing who listens.

A stage receives a `Reporter` and calls `begin`/`advance`/`end` around each step and
`warning`/`info` for its log. The command line renders it with rich, the window turns it
into Qt signals, tests collect it. `check_cancel` lets a listener stop a long step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from brushwork.errors import Cancelled


class Reporter:
    """Base reporter: records step times and messages, shows nothing."""

    def __init__(self) -> None:
        self.step_times: dict[str, float] = {}
        self.messages: list[tuple[str, str]] = []
        self.cancel_requested = False
        self._step: str | None = None
        self._t0 = 0.0

    # steps -----------------------------------------------------------------------------
    def begin(self, step: str, total: int | None = None) -> None:
        """Start a named step; `total` is the number of `advance` units, if known."""
        self.check_cancel()
        self._step = step
        self._t0 = time.perf_counter()

    def advance(self, n: int = 1) -> None:
        """Mark `n` more units of the current step done."""
        self.check_cancel()

    def end(self) -> None:
        """Finish the current step and record its time."""
        if self._step is not None:
            self.step_times[self._step] = self.step_times.get(self._step, 0.0) + (
                time.perf_counter() - self._t0)
        self._step = None

    # log -------------------------------------------------------------------------------
    def info(self, message: str) -> None:
        self.messages.append(("info", message))

    def warning(self, message: str) -> None:
        self.messages.append(("warning", message))

    # cancel ----------------------------------------------------------------------------
    def check_cancel(self) -> None:
        if self.cancel_requested:
            raise Cancelled()

    @property
    def warnings(self) -> list[str]:
        return [m for kind, m in self.messages if kind == "warning"]


@dataclass
class Summary:
    """Figures a stage reports at its end, shown as a table by the command line and window."""

    title: str
    rows: list[tuple[str, str]] = field(default_factory=list)

    def add(self, name: str, value: object) -> None:
        self.rows.append((name, str(value)))
