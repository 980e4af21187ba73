"""The terminal face of a Reporter: rich progress bars, warnings and summary tables."""

from __future__ import annotations

import sys
import time

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from brushwork.progress import Reporter, Summary


class ConsoleReporter(Reporter):
    """Shows a progress bar for each step that has a total, and prints warnings as they come."""

    def __init__(self, quiet: bool = False) -> None:
        super().__init__()
        self.console = Console(stderr=True, highlight=False)
        self.quiet = quiet
        self._progress: Progress | None = None
        self._task = None
        self._last_refresh = 0.0

    def begin(self, step: str, total: int | None = None) -> None:
        super().begin(step, total)
        if self.quiet:
            return
        if total is not None and total > 1 and self.console.is_terminal:
            self._progress = Progress(TextColumn("{task.description:<14}"), BarColumn(),
                                      MofNCompleteColumn(), TimeElapsedColumn(),
                                      TextColumn("left"), TimeRemainingColumn(),
                                      console=self.console, transient=False)
            self._progress.start()
            self._task = self._progress.add_task(step, total=total)

    def advance(self, n: int = 1) -> None:
        super().advance(n)
        if self._progress is not None:
            self._progress.advance(self._task, n)

    def end(self) -> None:
        step = self._step
        t0 = self._t0
        super().end()
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
        elif not self.quiet and step is not None and not self.console.is_terminal:
            self.console.print(f"{step:<14} {time.perf_counter() - t0:7.2f} s")

    def info(self, message: str) -> None:
        super().info(message)
        if not self.quiet:
            self.console.print(message)

    def warning(self, message: str) -> None:
        super().warning(message)
        self.console.print(f"[yellow]warning:[/yellow] {message}")

    def summary(self, summary: Summary) -> None:
        """Print a stage's figures as a two-column table."""
        table = Table(title=summary.title, show_header=False, title_justify="left")
        table.add_column("what")
        table.add_column("value", justify="right")
        for name, value in summary.rows:
            table.add_row(name, value)
        Console(file=sys.stdout).print(table)
