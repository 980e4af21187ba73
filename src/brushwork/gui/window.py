"""The compiler window: options, a bar per stage, the tree, the log and the result.

Everything here runs on the window's thread; the compile itself runs in a CompileWorker
whose signals arrive through queued connections. The window only calls the library.
"""

from __future__ import annotations

import html
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PySide6.QtCore import QSize, Qt, QThread, QTimer, Signal, Slot
from PySide6.QtGui import QAction, QImage, QKeySequence, QPixmap
from PySide6.QtWidgets import (
    QCheckBox,
    QFileDialog,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QLineEdit,
    QListWidget,
    QMainWindow,
    QPlainTextEdit,
    QProgressBar,
    QPushButton,
    QSpinBox,
    QSplitter,
    QTextBrowser,
    QTreeWidget,
    QTreeWidgetItem,
    QVBoxLayout,
    QWidget,
)

from brushwork.errors import BrushworkError
from brushwork.gui import settings as S
from brushwork.gui.bsptree import BspTree
from brushwork.gui.worker import CompileWorker, Outcome
from brushwork.pipeline import STAGES
from brushwork.progress import Summary

ROLE = Qt.ItemDataRole.UserRole
QUEUED = Qt.ConnectionType.QueuedConnection
LEAK_LINK = "brushwork:leak"


class StageRow:
    """One stage's bar and the line under it: the current step and the time taken."""

    def __init__(self, name: str, grid: QGridLayout, row: int) -> None:
        self.name = name
        self.title = QLabel(f"<b>{name}</b>")
        self.bar = QProgressBar()
        self.bar.setObjectName(f"bar_{name}")
        self.bar.setTextVisible(True)
        self.status = QLabel("waiting")
        self.status.setObjectName(f"status_{name}")
        grid.addWidget(self.title, 2 * row, 0)
        grid.addWidget(self.bar, 2 * row, 1)
        grid.addWidget(self.status, 2 * row + 1, 1)
        self.step = ""
        self.steps_done = 0
        self.t0: float | None = None
        self.reset()

    def reset(self) -> None:
        self.bar.setRange(0, 100)
        self.bar.setValue(0)
        self.bar.setFormat("%p%")
        self.status.setText("waiting")
        self.step = ""
        self.steps_done = 0
        self.t0 = None

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self.status.setText("starting")

    def begin_step(self, step: str, total: int) -> None:
        self.step = step
        if total > 0:
            self.bar.setRange(0, total)
            self.bar.setValue(0)
            self.bar.setFormat(f"{step}: %v / %m")
        else:
            self.bar.setRange(0, 0)   # busy: the step does not say how long it is
        self.tick()

    def progress(self, done: int, total: int) -> None:
        if total > 0:
            if self.bar.maximum() != total:
                self.bar.setRange(0, total)
            self.bar.setValue(done)

    def end_step(self) -> None:
        self.steps_done += 1

    def tick(self) -> None:
        if self.t0 is not None:
            seconds = time.perf_counter() - self.t0
            self.status.setText(f"{self.step or 'starting'} · {seconds:.1f} s")

    def finish(self, seconds: float) -> None:
        self.t0 = None
        self.bar.setRange(0, 100)
        self.bar.setValue(100)
        self.bar.setFormat("%p%")
        self.status.setText(f"done in {seconds:.2f} s ({self.steps_done} steps)")

    def stop(self, why: str) -> None:
        running = self.t0 is not None
        self.t0 = None
        if self.bar.maximum() == 0:
            self.bar.setRange(0, 100)
        if running:
            self.status.setText(why)

    def skip(self) -> None:
        self.status.setText("skipped")
        self.bar.setFormat("skipped")


class MainWindow(QMainWindow):
    """`brushwork gui`: pick a .map, compile it with progress, look at what came out."""

    compileFinished = Signal(str)      # "done", "cancelled" or "failed"
    previewShown = Signal()
    workerCreated = Signal(object)     # the CompileWorker, just before it starts

    def __init__(self, settings=None) -> None:
        super().__init__()
        self.settings = settings if settings is not None else S.default_settings()
        self.map_path: Path | None = None
        self.mapfile = None
        self.bsp_tree: BspTree | None = None
        self.worker: CompileWorker | None = None
        self.last_outcome: Outcome | None = None
        self.leak_bsp: Path | None = None
        # every signal the window received from a worker: (slot, args, thread) in order
        self.signal_log: list[tuple[str, tuple, QThread]] = []
        self._payloads: dict[int, tuple] = {}
        self._running_stage: str | None = None
        self.setWindowTitle("brushwork")
        self.setAcceptDrops(True)
        self._build()
        self._load_options()
        self._update_recent_menu()
        self._timer = QTimer(self)
        self._timer.setInterval(100)
        self._timer.timeout.connect(self._tick)
        self._fit_screen(1280, 800)

    def _fit_screen(self, width: int, height: int) -> None:
        """Open at `width` x `height`, or smaller where the screen is (a laptop's 1280x720),
        leaving room for the title bar."""
        screen = self.screen()
        if screen is not None:
            room = screen.availableGeometry()
            width = min(width, room.width())
            height = min(height, room.height() - 40)
        self.resize(width, height)

    # building --------------------------------------------------------------------------
    def _build(self) -> None:
        menu = self.menuBar().addMenu("&File")
        self.open_action = QAction("&Open…", self, shortcut=QKeySequence.StandardKey.Open)
        self.open_action.triggered.connect(self.choose_map)
        menu.addAction(self.open_action)
        self.recent_menu = menu.addMenu("Open &recent")
        menu.addSeparator()
        self.compile_action = QAction("&Compile", self, shortcut=QKeySequence("F7"))
        self.compile_action.triggered.connect(self.start_compile)
        menu.addAction(self.compile_action)
        self.cancel_action = QAction("C&ancel", self, shortcut=QKeySequence("Esc"))
        self.cancel_action.triggered.connect(self.cancel_compile)
        menu.addAction(self.cancel_action)
        menu.addSeparator()
        quit_action = QAction("&Quit", self, shortcut=QKeySequence.StandardKey.Quit)
        quit_action.triggered.connect(self.close)
        menu.addAction(quit_action)

        # left: the level, its options, the stages
        left = QWidget()
        lv = QVBoxLayout(left)
        self.file_label = QLabel("No level: File ▸ Open, or drop a .map here")
        self.file_label.setWordWrap(True)
        lv.addWidget(self.file_label)

        opts = QGroupBox("Options")
        form = QFormLayout(opts)
        self.fast_vis = QCheckBox("fast vis only")
        self.novis = QCheckBox("skip vis")
        self.nolight = QCheckBox("skip light")
        self.extra = QCheckBox("extra samples (4 a luxel)")
        self.bounce = QSpinBox()
        self.bounce.setRange(-1, 16)
        self.bounce.setSpecialValueText("level's _bounce, else 1")
        self.threads = QSpinBox()
        self.threads.setRange(0, 256)
        self.threads.setSpecialValueText("all cores")
        self.cluster = QLineEdit()
        self.cluster.setPlaceholderText("none (tcp://HOST:8786 or local:N)")
        lights_row = QHBoxLayout()
        self.lights_file = QLineEdit()
        self.lights_file.setPlaceholderText("none")
        browse = QPushButton("…")
        browse.setMaximumWidth(30)
        browse.clicked.connect(self._choose_lights)
        lights_row.addWidget(self.lights_file)
        lights_row.addWidget(browse)
        self.wad_list = QListWidget()
        self.wad_list.setMaximumHeight(70)
        wad_buttons = QHBoxLayout()
        add_wad = QPushButton("Add folder…")
        add_wad.clicked.connect(self._add_wad_folder)
        remove_wad = QPushButton("Remove")
        remove_wad.clicked.connect(self._remove_wad_folder)
        wad_buttons.addWidget(add_wad)
        wad_buttons.addWidget(remove_wad)
        form.addRow("vis", self.fast_vis)
        form.addRow("", self.novis)
        form.addRow("light", self.nolight)
        form.addRow("", self.extra)
        form.addRow("bounces", self.bounce)
        form.addRow("lights file", lights_row)
        form.addRow("wad folders", self.wad_list)
        form.addRow("", wad_buttons)
        form.addRow("threads", self.threads)
        form.addRow("cluster", self.cluster)
        lv.addWidget(opts)

        stages = QGroupBox("Stages")
        grid = QGridLayout(stages)
        self.stage_rows = {name: StageRow(name, grid, i) for i, name in enumerate(STAGES)}
        lv.addWidget(stages)

        buttons = QHBoxLayout()
        self.compile_button = QPushButton("Compile")
        self.compile_button.clicked.connect(self.start_compile)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.clicked.connect(self.cancel_compile)
        buttons.addWidget(self.compile_button)
        buttons.addWidget(self.cancel_button)
        lv.addLayout(buttons)
        lv.addStretch(1)

        # middle: the tree and the details of the selected item
        self.tree = QTreeWidget()
        self.tree.setHeaderLabels(["Level"])
        # long labels scroll sideways instead of being cut short
        self.tree.header().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.tree.header().setStretchLastSection(False)
        self.tree.itemExpanded.connect(self._populate)
        self.tree.currentItemChanged.connect(self._show_details)
        self.details = QPlainTextEdit()
        self.details.setReadOnly(True)
        self.details.setPlaceholderText("select an item of the tree")
        middle = QSplitter(Qt.Orientation.Vertical)
        middle.addWidget(self.tree)
        middle.addWidget(self.details)
        middle.setSizes([500, 200])

        # right: the log, the result
        self.log = QTextBrowser()
        self.log.setOpenLinks(False)
        self.log.anchorClicked.connect(self._log_link)
        result = QWidget()
        rv = QVBoxLayout(result)
        rv.setContentsMargins(0, 0, 0, 0)
        self.preview = QLabel("no compiled level yet")
        self.preview.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.preview.setMinimumSize(QSize(320, 240))
        self.preview.setWordWrap(True)
        rv.addWidget(self.preview, 1)
        rb = QHBoxLayout()
        self.view_button = QPushButton("Open in viewer")
        self.view_button.clicked.connect(self.open_in_viewer)
        self.leak_button = QPushButton("Show leak in viewer")
        self.leak_button.clicked.connect(self.show_leak)
        rb.addWidget(self.view_button)
        rb.addWidget(self.leak_button)
        rv.addLayout(rb)
        right = QSplitter(Qt.Orientation.Vertical)
        right.addWidget(self.log)
        right.addWidget(result)
        right.setSizes([450, 330])

        main = QSplitter(Qt.Orientation.Horizontal)
        main.addWidget(left)
        main.addWidget(middle)
        main.addWidget(right)
        main.setSizes([330, 470, 480])
        self.setCentralWidget(main)
        self._set_running(False)

    def _set_running(self, running: bool) -> None:
        have_map = self.map_path is not None
        self.compile_button.setEnabled(have_map and not running)
        self.compile_action.setEnabled(have_map and not running)
        self.cancel_button.setEnabled(running)
        self.cancel_action.setEnabled(running)
        self.open_action.setEnabled(not running)
        self.recent_menu.setEnabled(not running)
        bsp = self._bsp_path()
        self.view_button.setEnabled(not running and bsp is not None and bsp.is_file())
        self.leak_button.setEnabled(not running and self.leak_bsp is not None)

    def _bsp_path(self) -> Path | None:
        return self.map_path.with_suffix(".bsp") if self.map_path else None

    # options ---------------------------------------------------------------------------
    def options(self) -> S.GuiOptions:
        """The options as the panel shows them."""
        return S.GuiOptions(
            fast_vis=self.fast_vis.isChecked(), novis=self.novis.isChecked(),
            nolight=self.nolight.isChecked(),
            bounce=None if self.bounce.value() < 0 else self.bounce.value(),
            extra=self.extra.isChecked(), lights_file=self.lights_file.text().strip(),
            wadpath=[self.wad_list.item(i).text() for i in range(self.wad_list.count())],
            threads=self.threads.value() or None, cluster=self.cluster.text().strip())

    def set_options(self, o: S.GuiOptions) -> None:
        self.fast_vis.setChecked(o.fast_vis)
        self.novis.setChecked(o.novis)
        self.nolight.setChecked(o.nolight)
        self.bounce.setValue(-1 if o.bounce is None else o.bounce)
        self.extra.setChecked(o.extra)
        self.lights_file.setText(o.lights_file)
        self.wad_list.clear()
        self.wad_list.addItems(o.wadpath)
        self.threads.setValue(o.threads or 0)
        self.cluster.setText(o.cluster)

    def _load_options(self) -> None:
        self.set_options(S.load_options(self.settings))

    def save_options(self) -> None:
        S.save_options(self.settings, self.options())

    def _choose_lights(self) -> None:
        name, _ = QFileDialog.getOpenFileName(self, "Lights file", "",
                                              "Lights files (*.rad *.txt);;All files (*)")
        if name:
            self.lights_file.setText(name)

    def _add_wad_folder(self) -> None:
        name = QFileDialog.getExistingDirectory(self, "A folder with wads")
        if name:
            self.wad_list.addItem(name)

    def _remove_wad_folder(self) -> None:
        for item in self.wad_list.selectedItems():
            self.wad_list.takeItem(self.wad_list.row(item))

    # files -----------------------------------------------------------------------------
    def choose_map(self) -> None:
        start = str(self.map_path.parent) if self.map_path else ""
        name, _ = QFileDialog.getOpenFileName(self, "Open a level", start,
                                              "Quake maps (*.map);;All files (*)")
        if name:
            self.open_map(name)

    def open_map(self, path) -> bool:
        """Load a .map: its entities and brushes fill the tree. False if it cannot be read."""
        if self.worker is not None and self.worker.isRunning():
            return False
        path = Path(path)
        from brushwork.formats.mapfile import read_map

        try:
            mapfile = read_map(path)
        except BrushworkError as exc:
            self._append_log("error", str(exc))
            self.statusBar().showMessage(f"cannot open {path.name}", 5000)
            return False
        self.map_path = path.resolve()
        self.mapfile = mapfile
        self.bsp_tree = None
        self.leak_bsp = None
        self.file_label.setText(f"<b>{html.escape(path.name)}</b><br>"
                                f"{html.escape(str(self.map_path.parent))}")
        self.setWindowTitle(f"{path.name} — brushwork")
        S.add_recent(self.settings, str(self.map_path))
        self._update_recent_menu()
        for row in self.stage_rows.values():
            row.reset()
        self._fill_entities()
        brushes = sum(len(e.brushes) for e in mapfile.entities)
        self.log.clear()
        self._append_log("info", f"loaded {path.name}: {len(mapfile.entities)} entities, "
                         f"{brushes} brushes")
        self.preview.setPixmap(QPixmap())
        self.preview.setText("not compiled in this session")
        self._set_running(False)
        return True

    def recent_files(self) -> list[str]:
        return S.load_recent(self.settings)

    def _update_recent_menu(self) -> None:
        self.recent_menu.clear()
        recent = self.recent_files()
        for p in recent:
            action = self.recent_menu.addAction(p)
            action.triggered.connect(lambda checked=False, p=p: self.open_map(p))
        if not recent:
            self.recent_menu.addAction("(none)").setEnabled(False)

    @staticmethod
    def _dropped_map(event) -> Path | None:
        mime = event.mimeData()
        if not mime.hasUrls():
            return None
        for url in mime.urls():
            if url.isLocalFile() and url.toLocalFile().lower().endswith(".map"):
                return Path(url.toLocalFile())
        return None

    def dragEnterEvent(self, event) -> None:
        if self._dropped_map(event) is not None:
            event.acceptProposedAction()
        else:
            event.ignore()

    def dropEvent(self, event) -> None:
        path = self._dropped_map(event)
        if path is not None:
            event.acceptProposedAction()
            self.open_map(path)

    # the tree --------------------------------------------------------------------------
    def _item(self, parent, text: str, payload: tuple, lazy: bool = False) -> QTreeWidgetItem:
        item = QTreeWidgetItem(parent, [text])
        key = len(self._payloads)
        self._payloads[key] = payload
        item.setData(0, ROLE, key)
        if lazy:
            QTreeWidgetItem(item, ["…"]).setData(0, ROLE, -1)
        return item

    def payload(self, item: QTreeWidgetItem | None) -> tuple | None:
        if item is None:
            return None
        key = item.data(0, ROLE)
        return self._payloads.get(key) if isinstance(key, int) else None

    def _fill_entities(self) -> None:
        self.tree.clear()
        self._payloads.clear()
        ents = self.mapfile.entities
        root = self._item(self.tree, f"Entities ({len(ents)})", ("entities",))
        for i, ent in enumerate(ents):
            n = len(ent.brushes)
            text = f"{i}: {ent.classname or '(no classname)'}"
            if n:
                text += f" — {n} brush{'es' if n != 1 else ''}"
            elif "origin" in ent.keys:
                text += f" at ({ent.keys['origin']})"
            self._item(root, text, ("entity", i), lazy=n > 0)
        root.setExpanded(True)

    def _drop_bsp(self) -> None:
        for i in range(self.tree.topLevelItemCount()):
            if self.payload(self.tree.topLevelItem(i)) == ("bsp",):
                self.tree.takeTopLevelItem(i)
                break
        self.bsp_tree = None
        self._show_details(self.tree.currentItem())

    def _fill_bsp(self, tree: BspTree) -> None:
        self._drop_bsp()
        self.bsp_tree = tree
        b = tree.bsp
        root = self._item(self.tree, f"BSP tree ({len(b.nodes)} nodes, {len(b.leaves)} leaves, "
                          f"{len(b.faces)} faces)", ("bsp",))
        for ref in tree.roots():
            self._item(root, tree.label(ref), ("bspnode", ref), lazy=True)
        root.setExpanded(True)

    @Slot(QTreeWidgetItem)
    def _populate(self, item: QTreeWidgetItem) -> None:
        """Make the children of an item the first time it is opened (d8 has ~20k nodes)."""
        if item.childCount() != 1 or item.child(0).data(0, ROLE) != -1:
            return
        item.takeChild(0)
        payload = self.payload(item)
        if payload is None:
            return
        if payload[0] == "entity":
            ent = self.mapfile.entities[payload[1]]
            for bi, brush in enumerate(ent.brushes):
                tex = sorted({f.texture for f in brush.faces})
                self._item(item, f"brush {bi}: {len(brush.faces)} faces, "
                           f"{', '.join(tex[:3])}{' …' if len(tex) > 3 else ''}",
                           ("brush", payload[1], bi))
        elif payload[0] == "bspnode" and self.bsp_tree is not None:
            for side, child in self.bsp_tree.children(payload[1]):
                self._item(item, self.bsp_tree.label(child, side), ("bspnode", child),
                           lazy=self.bsp_tree.has_children(child))

    def _relabel_bsp(self) -> None:
        """New PVS figures: rewrite the labels of the tree items made so far."""
        if self.bsp_tree is None:
            return
        stack = [self.tree.topLevelItem(i) for i in range(self.tree.topLevelItemCount())]
        while stack:
            item = stack.pop()
            p = self.payload(item)
            if p is not None and p[0] == "bspnode":
                side = ""
                parent = self.payload(item.parent()) if item.parent() else None
                if parent is not None and parent[0] == "bspnode" and parent[1][0] == "node":
                    side = "front" if item.parent().indexOfChild(item) == 0 else "back"
                item.setText(0, self.bsp_tree.label(p[1], side))
            stack.extend(item.child(i) for i in range(item.childCount()))
        self._show_details(self.tree.currentItem())

    def find_items(self, kind: str) -> list[QTreeWidgetItem]:
        """Tree items made so far whose payload is of `kind` (entity, brush, bspnode...)."""
        out = []
        stack = [self.tree.topLevelItem(i) for i in range(self.tree.topLevelItemCount())]
        while stack:
            item = stack.pop()
            p = self.payload(item)
            if p is not None and p[0] == kind:
                out.append(item)
            stack.extend(item.child(i) for i in range(item.childCount()))
        return out

    @Slot(QTreeWidgetItem, QTreeWidgetItem)
    def _show_details(self, item, _previous=None) -> None:
        self.details.setPlainText(self.details_text(self.payload(item)))

    def details_text(self, payload: tuple | None) -> str:
        if payload is None:
            return ""
        kind = payload[0]
        if kind == "entity" and self.mapfile is not None:
            ent = self.mapfile.entities[payload[1]]
            lines = [f"entity {payload[1]}: {ent.classname} (line {ent.line})",
                     f"brushes: {len(ent.brushes)}", ""]
            lines += [f'"{k}" "{v}"' for k, v in ent.keys.items()]
            return "\n".join(lines)
        if kind == "brush" and self.mapfile is not None:
            brush = self.mapfile.entities[payload[1]].brushes[payload[2]]
            lines = [f"brush {payload[2]} of entity {payload[1]} (line {brush.line})",
                     f"faces: {len(brush.faces)}", ""]
            for f in brush.faces:
                pts = " ".join("(" + " ".join(f"{c:g}" for c in p) + ")" for p in f.points)
                lines.append(f"{pts} {f.texture}")
            return "\n".join(lines)
        if kind == "bspnode" and self.bsp_tree is not None:
            return self.bsp_tree.details(payload[1])
        if kind == "bsp" and self.bsp_tree is not None:
            b = self.bsp_tree.bsp
            pvs = "computed" if self.bsp_tree.pvs is not None else "not computed"
            return "\n".join([f"{self._bsp_path()}", f"version: {b.version_name}",
                              f"models: {len(b.models)}", f"nodes: {len(b.nodes)}",
                              f"leaves: {len(b.leaves)}", f"planes: {len(b.planes)}",
                              f"faces: {len(b.faces)}", f"PVS: {pvs}"])
        if kind == "entities" and self.mapfile is not None:
            return f"{self.mapfile.path}\nentities: {len(self.mapfile.entities)}"
        return ""

    # compiling -------------------------------------------------------------------------
    def start_compile(self) -> bool:
        """Compile the open map on a worker thread. False if there is none or one runs."""
        if self.map_path is None or (self.worker is not None and self.worker.isRunning()):
            return False
        self.save_options()
        gui_opts = self.options()
        opts = gui_opts.to_compile_options()
        for row in self.stage_rows.values():
            row.reset()
        if opts.novis:
            self.stage_rows["vis"].skip()
        if opts.nolight:
            self.stage_rows["light"].skip()
        self._drop_bsp()   # the last compile's tree: this one brings its own
        self.log.clear()
        self._append_log("info", f"compiling {self.map_path.name}")
        self.leak_bsp = None
        self.last_outcome = None
        self.signal_log.clear()
        w = CompileWorker(self.map_path, opts, parent=self)
        sig = w.reporter.signals
        sig.stageStarted.connect(self._on_stage_started, QUEUED)
        sig.stepBegun.connect(self._on_step_begun, QUEUED)
        sig.progress.connect(self._on_progress, QUEUED)
        sig.stepEnded.connect(self._on_step_ended, QUEUED)
        sig.stageEnded.connect(self._on_stage_ended, QUEUED)
        sig.message.connect(self._on_message, QUEUED)
        sig.summary.connect(self._on_summary, QUEUED)
        w.bspReady.connect(self._on_bsp_ready, QUEUED)
        w.pvsReady.connect(self._on_pvs_ready, QUEUED)
        w.done.connect(self._on_done, QUEUED)
        w.preview.connect(self._on_preview, QUEUED)
        w.finished.connect(self._on_thread_finished, QUEUED)
        self.worker = w
        self._set_running(True)
        self.preview.setPixmap(QPixmap())
        self.preview.setText("compiling…")
        self.statusBar().showMessage(f"compiling {self.map_path.name}")
        self._timer.start()
        self.workerCreated.emit(w)
        w.start()
        return True

    def cancel_compile(self) -> None:
        """Stop the compile at the stage's next check; the worker then undoes its files."""
        if self.worker is not None and self.worker.isRunning():
            self.worker.cancel()
            self.cancel_button.setEnabled(False)
            self.statusBar().showMessage("cancelling…")

    def _record(self, slot: str, *args) -> None:
        self.signal_log.append((slot, args, QThread.currentThread()))

    @Slot(str)
    def _on_stage_started(self, stage: str) -> None:
        self._record("stage", stage)
        self._running_stage = stage
        if stage in self.stage_rows:
            self.stage_rows[stage].start()

    @Slot(str, str, int)
    def _on_step_begun(self, stage: str, step: str, total: int) -> None:
        self._record("step", stage, step, total)
        if stage in self.stage_rows:
            self.stage_rows[stage].begin_step(step, total)

    @Slot(str, int, int)
    def _on_progress(self, stage: str, done: int, total: int) -> None:
        self._record("progress", stage, done, total)
        if stage in self.stage_rows:
            self.stage_rows[stage].progress(done, total)

    @Slot(str, str, float)
    def _on_step_ended(self, stage: str, step: str, seconds: float) -> None:
        self._record("step_end", stage, step, seconds)
        if stage in self.stage_rows:
            self.stage_rows[stage].end_step()

    @Slot(str, float)
    def _on_stage_ended(self, stage: str, seconds: float) -> None:
        self._record("stage_end", stage, seconds)
        self._running_stage = None
        if stage in self.stage_rows:
            self.stage_rows[stage].finish(seconds)

    @Slot(str, str)
    def _on_message(self, kind: str, text: str) -> None:
        self._record("message", kind, text)
        self._append_log(kind, text)

    @Slot(object)
    def _on_summary(self, summary: Summary) -> None:
        self._record("summary", summary.title)
        rows = "".join(f"<tr><td>{html.escape(k)}</td><td align='right'>{html.escape(v)}"
                       "</td></tr>" for k, v in summary.rows)
        self.log.append(f"<p><b>{html.escape(summary.title)}</b></p>"
                        f"<table cellspacing='0' cellpadding='1'>{rows}</table>")

    @Slot(object)
    def _on_bsp_ready(self, tree: BspTree) -> None:
        self._record("bsp_ready", len(tree.bsp.nodes))
        self._fill_bsp(tree)

    @Slot(object)
    def _on_pvs_ready(self, tree: BspTree) -> None:
        """vis rewrote the level: same nodes and leaves, now with a PVS for each leaf."""
        self._record("pvs_ready", None if tree.pvs is None else tree.pvs.visleafs)
        if self.bsp_tree is None or len(self.bsp_tree.bsp.nodes) != len(tree.bsp.nodes):
            self._fill_bsp(tree)
        else:
            self.bsp_tree = tree
            self._relabel_bsp()

    @Slot(object)
    def _on_done(self, outcome: Outcome) -> None:
        self._record("done", outcome.status)
        self._timer.stop()
        self.last_outcome = outcome
        why = {"cancelled": "cancelled", "failed": "failed"}.get(outcome.status)
        if why:
            for row in self.stage_rows.values():
                row.stop(why)
        if outcome.status == "cancelled":
            removed = ", ".join(p.name for p in outcome.removed or []) or "nothing"
            self._append_log("warning", f"compile cancelled; removed or put back: {removed}")
            self.preview.setText("cancelled")
            self.statusBar().showMessage("cancelled", 5000)
            self._drop_bsp()   # it showed the cancelled run's tree, which is gone
        elif outcome.status == "failed":
            self.preview.setText("the compile failed: see the log")
            self.statusBar().showMessage("failed", 5000)
        else:
            res = outcome.result
            if res.leaked:
                if "vis" not in res.results:
                    self.stage_rows["vis"].skip()   # no portal file on a leak: no vis
                bsp_res = res.results.get("bsp")
                ent = getattr(bsp_res, "leak_entity", None) or "an entity"
                self.leak_bsp = res.bsp_path
                self.log.append(f"<p style='color:#c00000'><b>Leak:</b> {html.escape(ent)} "
                                "reaches the void. "
                                f"<a href='{LEAK_LINK}'>Show leak in viewer</a></p>")
            self.preview.setText("rendering a preview…")
            total = sum(res.stage_times.values())
            self.statusBar().showMessage(f"compiled {res.bsp_path.name} in {total:.2f} s")
        self.cancel_button.setEnabled(False)
        self.cancel_action.setEnabled(False)
        self.compileFinished.emit(outcome.status)

    @Slot()
    def _on_thread_finished(self) -> None:
        self._record("thread_finished")
        self._set_running(False)

    @Slot(object)
    def _on_preview(self, image) -> None:
        self._record("preview", isinstance(image, np.ndarray))
        if isinstance(image, np.ndarray):
            img = np.ascontiguousarray(image)
            h, w = img.shape[:2]
            qimg = QImage(img.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()
            self.preview.setPixmap(QPixmap.fromImage(qimg))
        else:
            self.preview.setPixmap(QPixmap())
            self.preview.setText(str(image))
        self.previewShown.emit()

    @Slot()
    def _tick(self) -> None:
        stage = self._running_stage
        if stage in self.stage_rows:
            self.stage_rows[stage].tick()

    # the log ---------------------------------------------------------------------------
    def _append_log(self, kind: str, text: str) -> None:
        colour = {"warning": "#b06000", "error": "#c00000"}.get(kind, "#505050")
        prefix = f"{kind}: " if kind in ("warning", "error") else ""
        body = html.escape(prefix + text).replace("\n", "<br>")
        self.log.append(f"<span style='color:{colour}'>{body}</span>")

    def log_text(self) -> str:
        return self.log.toPlainText()

    def _log_link(self, url) -> None:
        if url.toString() == LEAK_LINK:
            self.show_leak()

    # the viewer ------------------------------------------------------------------------
    def launch_viewer(self, bsp_path: Path) -> subprocess.Popen | None:
        """`brushwork view LEVEL.bsp` in its own process (it reads LEVEL.pts itself)."""
        try:
            return subprocess.Popen([sys.executable, "-m", "brushwork", "view", str(bsp_path)])
        except OSError as exc:
            self._append_log("error", f"cannot start the viewer: {exc}")
            return None

    def open_in_viewer(self) -> None:
        bsp = self._bsp_path()
        if bsp is not None and bsp.is_file():
            self.launch_viewer(bsp)

    def show_leak(self) -> None:
        if self.leak_bsp is not None and self.leak_bsp.is_file():
            self.launch_viewer(self.leak_bsp)

    # closing ---------------------------------------------------------------------------
    def closeEvent(self, event) -> None:
        if self.worker is not None and self.worker.isRunning():
            self.worker.cancel()
            self.worker.wait(30000)
        self.save_options()
        super().closeEvent(event)
