"""The command line's face of a Reporter: progress bars and tables in a terminal, plain lines
elsewhere, and the same plain lines in LEVEL.log.

Off a terminal (TrenchBroom's compile view, a CI log) nothing is wrapped and every line
starts with its stage (`bsp: tree 0.52 s`), or, for a warning about a place in a file, with
that place (`level.map:12: warning: bsp: ...`), so that tools can parse them.
"""

from __future__ import annotations

import os
import re
import sys
import time

from brushwork.progress import Reporter, Summary

# "file.map:12:" or "file.map:12:3:" at the start of a message
_PLACE = re.compile(r"^(\S+?:\d+(?::\d+)?): ")


class ConsoleReporter(Reporter):
    """Shows a progress bar for each step that has a total (in a terminal), prints warnings as
    they come, and keeps every line it shows (and the quiet ones) for the log file."""

    def __init__(self, quiet: bool = False, *, verbose: bool = False, progress: bool = True,
                 color: bool = True, stats: bool = True, stage: str = "",
                 terminal: bool | None = None) -> None:
        super().__init__()
        if terminal is None and not _may_be_terminal(sys.stderr):
            terminal = False
        if terminal is False:
            # plain lines: no need of rich, whose import costs 40 ms of CPU
            self.console = _Plain(sys.stderr)
            self.out = _Plain(sys.stdout)
        else:
            from rich.console import Console

            self.console = Console(stderr=True, highlight=False, soft_wrap=True,
                                   no_color=not color, force_terminal=terminal)
            self.out = Console(file=sys.stdout, highlight=False, soft_wrap=True,
                               no_color=not color, force_terminal=terminal)
        self.terminal = self.console.is_terminal
        self.quiet = quiet
        self.verbose = verbose
        self.bars = progress and not quiet and self.terminal
        self.stats = stats
        self.stage = stage
        self.log_lines: list[str] = []
        self._progress = None
        self._task = None

    def _named(self, text: str) -> str:
        return f"{self.stage}: {text}" if self.stage else text

    def _print(self, console, text: str, style: str | None = None) -> None:
        if isinstance(console, _Plain):
            console.print(text)
            return
        from rich.text import Text

        console.print(Text(text, style=style or ""), soft_wrap=True)

    # steps -----------------------------------------------------------------------------
    def begin(self, step: str, total: int | None = None) -> None:
        super().begin(step, total)
        if self.bars and total is not None and total > 1:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._progress = Progress(TextColumn("{task.description:<20}"), BarColumn(),
                                      MofNCompleteColumn(), TimeElapsedColumn(),
                                      TextColumn("left"), TimeRemainingColumn(),
                                      console=self.console, transient=False)
            self._progress.start()
            self._task = self._progress.add_task(self._named(step), total=total)

    def advance(self, n: int = 1) -> None:
        super().advance(n)
        if self._progress is not None:
            self._progress.update(self._task, completed=self.done)

    def end(self) -> None:
        step = self._step
        t0 = self._t0
        super().end()
        shown = False
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
            shown = True
        if step is None:
            return
        line = self._named(f"{step} {time.perf_counter() - t0:.2f} s")
        self.log_lines.append(line)
        if not self.quiet and not shown and (self.verbose or not self.terminal):
            self._print(self.console, line)

    # log -------------------------------------------------------------------------------
    def info(self, message: str) -> None:
        super().info(message)
        line = self._named(message)
        self.log_lines.append(line)
        if not self.quiet:
            self._print(self.console, line)

    def warning(self, message: str) -> None:
        super().warning(message)
        place = _PLACE.match(message)
        if place:
            line = f"{place.group(1)}: warning: {self._named(message[place.end():])}"
        else:
            line = f"warning: {self._named(message)}"
        self.log_lines.append(line)
        self._print(self.console, line, "yellow")

    def error(self, message: str) -> None:
        """The one line of a failed run (printed by the caller) goes to the log as well."""
        super().error(message)
        self.log_lines.append(message)

    def summary(self, summary: Summary) -> None:
        """A stage's figures: a table in a terminal, `stage: name value` lines elsewhere."""
        super().summary(summary)
        title = summary.title
        if self.stage and (title == self.stage or title.startswith((self.stage + " ",
                                                                     self.stage + ":"))):
            # "vis example.bsp" -> "vis: example.bsp"
            title = title[len(self.stage):].lstrip(": ")
        lines = ([self._named(title)] if title else []) + [
            self._named(f"  {name:<28} {value}") for name, value in summary.rows]
        self.log_lines.extend(lines)
        if self.quiet or not self.stats:
            return
        if self.terminal:
            from rich.table import Table

            table = Table(title=summary.title, show_header=False, title_justify="left")
            table.add_column("what")
            table.add_column("value", justify="right")
            for name, value in summary.rows:
                table.add_row(name, value)
            self.out.print(table)
        else:
            for line in lines:
                self._print(self.out, line)


def _may_be_terminal(stream) -> bool:
    """False where rich would surely find no terminal: not a tty, and no environment
    variable that tells rich otherwise."""
    if any(v in os.environ for v in ("FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE")):
        return True
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class _Plain:
    """What the reporter needs of a rich Console, off a terminal: whole lines, unchanged,
    to the stream that is current when each is written (tests swap them)."""

    is_terminal = False

    def __init__(self, stream) -> None:
        self._stderr = stream is sys.stderr

    def print(self, text: str) -> None:
        stream = sys.stderr if self._stderr else sys.stdout
        stream.write(text + "\n")
        stream.flush()
