"""Errors that reach the user as one line: file, line, column, what was expected."""

from __future__ import annotations


class BrushworkError(Exception):
    """A problem with the user's input. The command line prints it and exits with `status`
    (2: bad input)."""

    status = 2

    def __init__(self, message: str, path: str | None = None, line: int | None = None,
                 column: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.path = path
        self.line = line
        self.column = column

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = str(self.path)
            if self.line is not None:
                where += f":{self.line}"
                if self.column is not None:
                    where += f":{self.column}"
            where += ": "
        return f"{where}error: {self.message}"


class LeakError(BrushworkError):
    """A leak where the user asked a leak to be a failure (`--leaktest`): exit status 1."""

    status = 1


class Cancelled(Exception):
    """Raised inside a stage when the user asked to stop (the window's Cancel button)."""


def missing_file(path, hint: str = "") -> BrushworkError:
    """The one wording for an input file that is not there: `FILE: error: no such file`."""
    import os

    return BrushworkError("no such file" + (f" ({hint})" if hint else ""), os.fspath(path))


def read_input(path, what: str = "file") -> bytes:
    """A whole input file's bytes; a file that cannot be read is a BrushworkError naming it."""
    import os

    name = os.fspath(path)
    try:
        with open(name, "rb") as fh:
            return fh.read()
    except FileNotFoundError:
        raise missing_file(name) from None
    except OSError as exc:
        raise BrushworkError(f"cannot read the {what}: {exc.strerror or exc}", name) from None
