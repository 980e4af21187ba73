"""The compile on its own thread, reporting through Qt signals.

`compile_level` runs in a QThread so the window keeps painting. Its reporter turns the
stages' begin/advance/end/warning calls into signals; the window's slots receive them by
queued connections, on the window's thread. Cancel only sets `cancel_requested`: the stage
raises Cancelled at its next check, and the worker puts the level's folder back as it was.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from PySide6.QtCore import QObject, QThread, Signal

from brushwork.errors import BrushworkError, Cancelled
from brushwork.gui.outputs import OutputGuard
from brushwork.pipeline import CompileOptions, CompileResult, compile_level, compile_summary
from brushwork.progress import Reporter, Summary

PROGRESS_INTERVAL = 0.04  # seconds between two progress signals of one step


class ReporterSignals(QObject):
    """The signals a QtReporter emits (a Reporter itself cannot be a QObject and keep its
    plain constructor)."""

    stageStarted = Signal(str)                 # stage
    stepBegun = Signal(str, str, int)          # stage, step, total (-1: unknown)
    progress = Signal(str, int, int)           # stage, done, total
    stepEnded = Signal(str, str, float)        # stage, step, seconds
    stageEnded = Signal(str, float)            # stage, seconds
    message = Signal(str, str)                 # kind (info, warning, error), text
    summary = Signal(object)                   # Summary


class QtReporter(Reporter):
    """A Reporter that emits Qt signals; progress is throttled so a step with many small
    units does not flood the window's event queue."""

    def __init__(self) -> None:
        super().__init__()
        self.signals = ReporterSignals()
        self.stage = ""
        self._total = 0
        self._shown_full = False
        self._last_emit = 0.0

    def begin(self, step: str, total: int | None = None) -> None:
        super().begin(step, total)
        self._total = int(total) if total else 0
        self._shown_full = False
        self._last_emit = time.perf_counter()
        self.signals.stepBegun.emit(self.stage, step, self._total if total else -1)

    def advance(self, n: int = 1) -> None:
        super().advance(n)
        now = time.perf_counter()
        # the bar shows full once, at once; otherwise no more often than PROGRESS_INTERVAL
        full = bool(self._total) and self.done >= self._total and not self._shown_full
        if full or now - self._last_emit >= PROGRESS_INTERVAL:
            self._last_emit = now
            self._shown_full = self._shown_full or full
            self.signals.progress.emit(self.stage, self.done, self._total)

    def end(self) -> None:
        step, t0 = self._step, self._t0
        super().end()
        if step is not None:
            if self._total:
                self.signals.progress.emit(self.stage, self._total, self._total)
            self.signals.stepEnded.emit(self.stage, step, time.perf_counter() - t0)

    def info(self, message: str) -> None:
        super().info(message)
        self.signals.message.emit("info", message)

    def warning(self, message: str) -> None:
        super().warning(message)
        self.signals.message.emit("warning", message)

    def error(self, message: str) -> None:
        super().error(message)
        self.signals.message.emit("error", message)

    def summary(self, summary: Summary) -> None:
        super().summary(summary)
        self.signals.summary.emit(summary)


@dataclass
class Outcome:
    """How a compile ended, for the window."""

    status: str                       # "done", "cancelled" or "failed"
    result: CompileResult | None = None
    removed: list[Path] | None = None
    error: str = ""


class CompileWorker(QThread):
    """Runs one compile of one map; create a new worker for each compile."""

    bspReady = Signal(object)     # BspTree, after the bsp stage
    pvsReady = Signal(object)     # BspTree again after the vis stage, now with the PVS
    done = Signal(object)         # Outcome
    preview = Signal(object)      # (h, w, 3) uint8 array, or a str saying why there is none

    def __init__(self, map_path: Path, options: CompileOptions, *, preview_size=(400, 300),
                 parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.map_path = Path(map_path)
        self.options = options
        self.preview_size = preview_size
        self.reporter = QtReporter()
        self.bsp_path = options.bsp.output or self.map_path.with_suffix(".bsp")
        self._stage: str | None = None
        self._stage_t0 = 0.0

    def cancel(self) -> None:
        """Ask the running stage to stop at its next check (safe from any thread)."""
        self.reporter.cancel_requested = True

    # on the worker's thread ------------------------------------------------------------
    def run(self) -> None:
        guard = OutputGuard.start(self.bsp_path)
        try:
            result = compile_level(self.map_path, self.options, self.reporter,
                                   on_stage=self._on_stage,
                                   on_stage_done=lambda _name, s: self.reporter.summary(s))
            self._finish_stage()
        except Cancelled:
            removed = guard.restore()
            self.reporter.info("cancelled: the level's folder is as it was before")
            self.done.emit(Outcome("cancelled", removed=removed))
            return
        except BrushworkError as exc:
            guard.discard()
            self.reporter.error(str(exc))
            self.done.emit(Outcome("failed", error=str(exc)))
            return
        except Exception as exc:  # noqa: BLE001 - a bug must reach the log, not kill the thread
            guard.discard()
            text = "".join(traceback.format_exception(exc)).rstrip()
            self.reporter.error(f"internal error: {exc}\n{text}")
            self.done.emit(Outcome("failed", error=str(exc)))
            return
        guard.discard()
        self.reporter.summary(compile_summary(result))
        self.done.emit(Outcome("done", result=result))
        if self.preview_size:
            self.preview.emit(render_preview(self.bsp_path, self.preview_size, self.reporter))

    def _on_stage(self, name: str) -> None:
        self._finish_stage()
        self._stage = name
        self._stage_t0 = time.perf_counter()
        self.reporter.stage = name
        self.reporter.signals.stageStarted.emit(name)

    def _finish_stage(self) -> None:
        """The previous stage is over: tell the window, and hand it what that stage made."""
        stage = self._stage
        if stage is None:
            return
        self._stage = None
        self.reporter.signals.stageEnded.emit(stage, time.perf_counter() - self._stage_t0)
        try:
            if stage == "bsp":
                self.bspReady.emit(load_tree(self.bsp_path))
            elif stage == "vis":
                self.pvsReady.emit(load_tree(self.bsp_path))
        except (BrushworkError, OSError) as exc:
            self.reporter.warning(f"the tree view cannot read {self.bsp_path.name}: {exc}")


def load_tree(bsp_path: Path):
    """The BspTree of a compiled level, with its portals when LEVEL.prt is there."""
    from brushwork.formats.bspfile import read_bsp
    from brushwork.formats.prtfile import read_prt
    from brushwork.gui.bsptree import BspTree, pvs_counts

    bsp = read_bsp(bsp_path)
    prt_path = Path(bsp_path).with_suffix(".prt")
    prt = None
    if prt_path.is_file():
        try:
            prt = read_prt(prt_path)
        except BrushworkError:
            prt = None
    return BspTree(bsp, prt, pvs_counts(bsp))


def render_preview(bsp_path: Path, size: tuple[int, int], reporter: Reporter | None = None):
    """One frame of the level from its start, or a sentence saying why it cannot be drawn.
    `reporter` gets the viewer's warnings (pass the compile's `part()`)."""
    try:
        from brushwork.viewer.camera import Camera
        from brushwork.viewer.headless import Offscreen
        from brushwork.viewer.level import load_level

        level = load_level(bsp_path, reporter=reporter.part() if reporter else None)
        scene = level.scene
        camera = Camera(pos=scene.camera_pos.copy(), pitch=0.0, yaw=float(scene.camera_yaw),
                        fov_x=90.0, aspect=size[0] / size[1])
        off = Offscreen(level, size)
        try:
            pixels, _ = off.render(camera)
        finally:
            off.release()
        return pixels
    except Exception as exc:  # noqa: BLE001 - no GL, no EGL, a driver error: say so, go on
        return f"no preview: {exc}"
