"""Runs fuzz cases one after another in this process and reports each as a JSON line.

`python fuzz_driver.py CASES.json`: each case is {"argv": [...], "check": PATH or null}. Before a
case it prints {"start": i}, after it {"done": i, "code": ..., "errors": [...], ...}, so that a
crash (a segfault in a kernel) names the case it happened in and the caller can go on from
the next one. A run that exits 0 has its output checked with `brushwork check`.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import sys
import time
import traceback
from pathlib import Path

from procs import parents

CASE_SECONDS = 60  # a case still running after this is reported as hanging


def _children() -> list[int]:
    me = os.getpid()
    return [pid for pid, parent in parents().items() if parent == me]


class Hang(BaseException):
    pass


def _alarm(signum, frame):
    raise Hang


def run_case(case: dict) -> dict:
    from brushwork.cli import main

    err = io.StringIO()
    out = io.StringIO()
    result: dict = {}
    t0 = time.perf_counter()
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(CASE_SECONDS)
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            code = main(case["argv"])
        result["code"] = code
    except Hang:
        result["code"] = "hang"
    except SystemExit as exc:  # argparse
        result["code"] = exc.code if isinstance(exc.code, int) else 2
    except BaseException:  # noqa: BLE001 - the point is to report it
        result["code"] = "exception"
        result["traceback"] = traceback.format_exc()
    finally:
        signal.alarm(0)
    result["seconds"] = round(time.perf_counter() - t0, 3)
    text = err.getvalue()
    result["errors"] = [row for row in text.splitlines() if "error:" in row]
    result["traceback_in_stderr"] = "Traceback" in text
    if result["code"] == 0 and case.get("check"):
        check_err = io.StringIO()
        with contextlib.redirect_stderr(check_err), contextlib.redirect_stdout(io.StringIO()):
            try:
                result["check"] = main(["check", case["check"]])
            except BaseException:  # noqa: BLE001
                result["check"] = "exception"
        result["check_errors"] = [row for row in check_err.getvalue().splitlines()
                                  if "error:" in row][:3]
    left = _children()
    deadline = time.monotonic() + 2.0
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = _children()
    result["children"] = left
    return result


def main(path: str, first: int = 0) -> None:
    cases = json.loads(Path(path).read_text())
    for i in range(first, len(cases)):
        print(json.dumps({"start": i}), flush=True)
        result = run_case(cases[i])
        result["done"] = i
        print(json.dumps(result), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 0)
