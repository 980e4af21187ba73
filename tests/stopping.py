"""A reporter that cancels a run part-way: for the tests that stop vis and resume it."""

from __future__ import annotations

from brushwork.progress import Reporter


class StopAfter(Reporter):
    """Asks to cancel once the full vis has advanced past `n` portals."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n = n

    def advance(self, n: int = 1) -> None:
        if self._step == "full vis":
            self.n -= n
            if self.n < 0:
                self.cancel_requested = True
        super().advance(n)
