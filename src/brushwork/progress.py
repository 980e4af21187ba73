"""Progress and log reporting that stages call without knowing who listens.

A stage receives a `Reporter` and calls `begin`/`advance`/`end` around each step,
`info`/`warning`/`error` for its log and `summary` for its figures. The command line renders
it with rich, the window turns it into Qt signals, tests collect it. `check_cancel` lets a
listener stop a long step.

The contract every reporter keeps, whoever listens: every method here exists on every
reporter (subclasses extend them, calling the base); a step's `done` never passes its
`total`; work done inside a step by a helper (a sub-model's tree, a worker's pieces) goes
through `part()`, so it can still be cancelled and its warnings still reach the log.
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
        self.summaries: list[Summary] = []
        self.cancel_requested = False
        self.total: int | None = None   # units of the current step, when known
        self.done = 0                   # units done so far, never more than `total`
        self._step: str | None = None
        self._t0 = 0.0
        self._held: list[str] = []

    # steps -----------------------------------------------------------------------------
    def begin(self, step: str, total: int | None = None) -> None:
        """Start a named step; `total` is the number of `advance` units, if known."""
        self.check_cancel()
        self._step = step
        self._t0 = time.perf_counter()
        self.total = total
        self.done = 0

    def advance(self, n: int = 1) -> None:
        """Mark `n` more units of the current step done (counted up to `total` at most)."""
        self.check_cancel()
        self.done += n
        if self.total is not None and self.done > self.total:
            self.done = self.total

    def end(self) -> None:
        """Finish the current step and record its time."""
        if self._step is not None:
            self.step_times[self._step] = self.step_times.get(self._step, 0.0) + (
                time.perf_counter() - self._t0)
        self._step = None
        self._release()

    # log -------------------------------------------------------------------------------
    def hold(self, message: str) -> None:
        """An info line about how the run will go (the kernels' tier), said only once the
        input has proved good: it comes out before the first step's end or the next line,
        and a run that fails first ends with its one error line alone."""
        self._held.append(message)

    def _release(self) -> None:
        held, self._held = self._held, []
        for message in held:
            self.info(message)

    def info(self, message: str) -> None:
        self._release()
        self.messages.append(("info", message))

    def warning(self, message: str) -> None:
        self._release()
        self.messages.append(("warning", message))

    def error(self, message: str) -> None:
        """The one line of a failed run (the caller prints it; a log keeps it)."""
        self._held = []
        self.messages.append(("error", message))

    def summary(self, summary: Summary) -> None:
        """A stage's figures, as the stage ends."""
        self._release()
        self.summaries.append(summary)

    def part(self) -> Reporter:
        """A reporter for work inside the current step: its own steps show nothing, but it
        checks this reporter's cancel and passes its messages on."""
        return _Part(self)

    # cancel ----------------------------------------------------------------------------
    def check_cancel(self) -> None:
        if self.cancel_requested:
            raise Cancelled()

    @property
    def warnings(self) -> list[str]:
        return [m for kind, m in self.messages if kind == "warning"]


class _Part(Reporter):
    """See `Reporter.part`."""

    def __init__(self, parent: Reporter) -> None:
        super().__init__()
        self.parent = parent

    def check_cancel(self) -> None:
        self.parent.check_cancel()

    def hold(self, message: str) -> None:
        self.parent.hold(message)

    def info(self, message: str) -> None:
        self.parent.info(message)

    def warning(self, message: str) -> None:
        self.parent.warning(message)

    def error(self, message: str) -> None:
        self.parent.error(message)

    def summary(self, summary: Summary) -> None:
        self.parent.summary(summary)


@dataclass
class Summary:
    """Figures a stage reports at its end, shown as a table by the command line and window."""

    title: str
    rows: list[tuple[str, str]] = field(default_factory=list)

    def add(self, name: str, value: object) -> None:
        self.rows.append((name, str(value)))
