"""The compiler window: loading, compiling on a worker thread, cancelling, the tree, the log.

Runs Qt without a screen (QT_QPA_PLATFORM=offscreen). Each test compiles a small level of
two rooms built here; the options are kept in an ini file of the test's own.
"""

from __future__ import annotations

import os

os.environ["QT_QPA_PLATFORM"] = "offscreen"  # before anything imports Qt

import argparse
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6.QtWidgets", reason="PySide6 is not installed: no window to test")
pytest.importorskip("pytestqt", reason="pytest-qt is not installed: cannot drive the window")

from PySide6.QtCore import QMimeData, QPointF, QSettings, Qt, QUrl
from PySide6.QtGui import QDragEnterEvent, QDropEvent
from PySide6.QtWidgets import QFileDialog

from brushwork.formats import bspfile
from brushwork.formats.mapbuild import box, hollow, level
from brushwork.gui import add_arguments
from brushwork.gui import window as window_module
from brushwork.gui.window import MainWindow

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"
COMPILE_TIMEOUT = 60_000  # ms: a generous ceiling, not a timing test


def two_rooms(hole: bool = False) -> str:
    """Two rooms joined by a doorway, a start in one and a light in the other; `hole`
    leaves the far wall out so the level leaks."""
    world = hollow(0, 0, 0, 256, 256, 128, "wall", skip=("+x",))
    world += hollow(272, 0, 0, 512, 256, 128, "wall", skip=("-x",) + (("+x",) if hole else ()))
    world += [box(256, -16, 0, 272, 96, 128, "wall"), box(256, 160, 0, 272, 272, 128, "wall"),
              box(256, 96, 96, 272, 160, 128, "wall")]
    return level(world, [{"classname": "info_player_start", "origin": "64 128 32"},
                         {"classname": "light", "origin": "400 128 64", "light": "300"}])


@pytest.fixture(autouse=True)
def private_settings(tmp_path):
    """Whatever asks for default QSettings gets a folder of the test's own."""
    folder = str(tmp_path / "settings")
    for fmt in (QSettings.Format.NativeFormat, QSettings.Format.IniFormat):
        QSettings.setPath(fmt, QSettings.Scope.UserScope, folder)
    yield


@pytest.fixture
def settings(tmp_path):
    return QSettings(str(tmp_path / "gui.ini"), QSettings.Format.IniFormat)


@pytest.fixture
def win(qtbot, settings):
    w = MainWindow(settings)
    qtbot.addWidget(w)
    w.show()
    w.threads.setValue(1)  # one core: the machine is shared, and the level is tiny
    return w


@pytest.fixture
def rooms(tmp_path):
    folder = tmp_path / "level"
    folder.mkdir()
    path = folder / "rooms.map"
    path.write_text(two_rooms())
    return path


def compile_and_wait(qtbot, win, status="done"):
    with qtbot.waitSignal(win.compileFinished, timeout=COMPILE_TIMEOUT) as blocker:
        assert win.start_compile()
    assert blocker.args == [status], win.log_text()
    finished(qtbot, win)


def finished(qtbot, win):
    """Wait until the window has heard that the worker's thread ended."""
    qtbot.waitUntil(lambda: any(s == "thread_finished" for s, _, _ in win.signal_log),
                    timeout=COMPILE_TIMEOUT)


def outputs(folder: Path) -> list[str]:
    """Files in the level's folder other than the map."""
    return sorted(p.name for p in folder.iterdir() if p.suffix != ".map")


def expand(win, item):
    item.setExpanded(True)  # the window fills children in when an item is opened
    return [item.child(i) for i in range(item.childCount())]


def top_items(win) -> dict[str, object]:
    return {win.tree.topLevelItem(i).text(0).split(" (")[0]: win.tree.topLevelItem(i)
            for i in range(win.tree.topLevelItemCount())}


# --- loading -------------------------------------------------------------------------------
def test_loading_lists_entities_and_their_brushes(win, rooms):
    assert not win.compile_button.isEnabled()
    assert win.open_map(rooms)
    assert win.compile_button.isEnabled()
    ents = top_items(win)["Entities"]
    assert ents.text(0) == "Entities (3)"
    names = [ents.child(i).text(0) for i in range(ents.childCount())]
    assert names == ["0: worldspawn — 13 brushes", "1: info_player_start at (64 128 32)",
                     "2: light at (400 128 64)"]
    brushes = expand(win, ents.child(0))
    assert len(brushes) == 13
    assert brushes[0].text(0) == "brush 0: 6 faces, wall"
    win.tree.setCurrentItem(brushes[0])
    details = win.details.toPlainText()
    assert "brush 0 of entity 0" in details and details.count(" wall") == 6
    win.tree.setCurrentItem(ents.child(2))
    assert '"origin" "400 128 64"' in win.details.toPlainText()


def test_unreadable_map_is_reported(win, tmp_path):
    bad = tmp_path / "bad.map"
    bad.write_text('{\n"classname" "worldspawn"\n{\n( 0 0 0 ) ( 1 0 0 )\n}\n')
    assert not win.open_map(bad)
    assert "bad.map:" in win.log_text() and "error:" in win.log_text()
    assert win.map_path is None and not win.compile_button.isEnabled()


# --- compiling -----------------------------------------------------------------------------
def test_compile_reports_every_stage_in_order_on_the_window_thread(qtbot, win, rooms, tmp_path):
    win.open_map(rooms)
    with qtbot.waitSignal(win.previewShown, timeout=COMPILE_TIMEOUT):
        compile_and_wait(qtbot, win)
    log = win.signal_log
    # every slot ran on the window's thread, none on the worker's
    assert {id(t) for _, _, t in log} == {id(win.thread())}
    assert all(t is not win.worker for _, _, t in log)
    # the stages start in order; each one's steps and progress come between its start and end
    assert [a[0] for s, a, _ in log if s == "stage"] == ["bsp", "vis", "light"]
    assert [a[0] for s, a, _ in log if s == "stage_end"] == ["bsp", "vis", "light"]
    # no wad key and no wad folder: the log says so in the window's terms, not a flag's
    assert '"wad" key' in win.log_text()
    assert "--wadpath" not in win.log_text()
    current, step, last = None, None, 0
    steps: dict[str, list[str]] = {}
    for slot, args, _ in log:
        if slot == "stage":
            current = args[0]
        elif slot == "stage_end":
            assert args[0] == current
            current = None
        elif slot == "step":
            assert args[0] == current
            step, last = args[1], 0
            steps.setdefault(current, []).append(step)
        elif slot == "progress":
            assert args[0] == current
            done, total = args[1:]
            assert last <= done <= total   # never backwards, never past the end
            last = done
    assert {"brushes", "tree", "portals", "faces", "write"} <= set(steps["bsp"])
    assert "full vis" in steps["vis"] and "direct light" in steps["light"]
    # the tree arrives after the bsp stage, the PVS after vis, the result last
    order = [s for s, _, _ in log if s in ("stage", "bsp_ready", "pvs_ready", "done")]
    assert order == ["stage", "bsp_ready", "stage", "pvs_ready", "stage", "done"]
    assert [s for s, _, _ in log][-2:] == ["preview", "thread_finished"]

    # the bars end full, each with the time it took
    for name, row in win.stage_rows.items():
        assert row.bar.maximum() == 100 and row.bar.value() == 100, name
        assert row.status.text().startswith("done in "), row.status.text()
    assert not win.cancel_button.isEnabled() and win.compile_button.isEnabled()
    assert win.view_button.isEnabled() and not win.leak_button.isEnabled()

    # the summary tables of each stage are in the log
    text = win.log_text()
    for title in ("bsp: rooms.map", "vis rooms.bsp", "light", "compile"):
        assert title in text
    assert "vis leaves" in text and "faces lit" in text

    # the BSP tree: its nodes and leaves as the file has them, leaves with their PVS
    bsp = bspfile.read_bsp(rooms.with_suffix(".bsp"))
    tops = top_items(win)
    assert tops["BSP tree"].text(0) == (f"BSP tree ({len(bsp.nodes)} nodes, "
                                        f"{len(bsp.leaves)} leaves, {len(bsp.faces)} faces)")
    model0 = tops["BSP tree"].child(0)
    assert model0.text(0).startswith("model 0 (world)")
    head = expand(win, model0)[0]
    assert head.text(0).startswith(f"node {int(bsp.models[0]['headnode'][0])}: ")
    # walk down to every leaf, opening nodes as a user would
    leaves, stack = [], [head]
    while stack:
        item = stack.pop()
        if win.payload(item)[1][0] == "leaf":
            leaves.append(item.text(0))
        else:
            stack.extend(expand(win, item))
    visleafs = int(bsp.models[0]["visleafs"])
    empty = [t for t in leaves if ": empty" in t]
    assert len(set(empty)) == visleafs
    assert all(f"sees {visleafs}" in t for t in empty)   # two rooms in view of each other
    assert any("solid (shared)" in t for t in leaves)
    first_empty = next(i for i in win.find_items("bspnode") if ": empty" in i.text(0))
    win.tree.setCurrentItem(first_empty)
    details = win.details.toPlainText()
    assert "contents: empty" in details and f"PVS: {visleafs} of {visleafs} leaves" in details
    assert "visofs -1" not in details   # the row vis wrote, read back from the file

    # the result: a frame of the level inside the window, or a sentence saying why not
    pix = win.preview.pixmap()
    if pix is not None and not pix.isNull():
        img = pix.toImage()
        assert (img.width(), img.height()) == (400, 300)
        centre = img.pixelColor(200, 150)
        assert max(centre.red(), centre.green(), centre.blue()) > 0
    else:
        assert win.preview.text().startswith("no preview:")

    shot = tmp_path / "window.png"
    assert win.grab().save(str(shot))
    assert shot.stat().st_size > 10_000


def test_viewer_buttons_start_the_viewer(qtbot, win, tmp_path, monkeypatch):
    leaky = tmp_path / "leaky.map"
    leaky.write_text(two_rooms(hole=True))
    win.open_map(leaky)
    win.nolight.setChecked(True)
    win.novis.setChecked(True)
    compile_and_wait(qtbot, win)
    text = win.log_text()
    assert "Leak: info_player_start reaches the void" in text
    assert "leaky.pts" in text   # the stage's warning names the point file
    assert (tmp_path / "leaky.pts").is_file()
    assert win.stage_rows["vis"].status.text() == "skipped"
    started = []
    monkeypatch.setattr(window_module.subprocess, "Popen", lambda cmd: started.append(cmd))
    assert win.leak_button.isEnabled()
    qtbot.mouseClick(win.leak_button, Qt.MouseButton.LeftButton)
    qtbot.mouseClick(win.view_button, Qt.MouseButton.LeftButton)
    command = [sys.executable, "-m", "brushwork", "view", str(tmp_path / "leaky.bsp")]
    assert started == [command, command]


def test_a_failing_compile_says_why(qtbot, win, tmp_path):
    (tmp_path / "lvl").mkdir()
    empty = tmp_path / "lvl" / "empty.map"
    empty.write_text(level([], [{"classname": "info_player_start", "origin": "0 0 0"}]))
    win.open_map(empty)
    compile_and_wait(qtbot, win, "failed")
    assert "error: the world has no brushes" in win.log_text()
    assert win.stage_rows["bsp"].status.text() == "failed"
    assert outputs(empty.parent) == []


# --- cancelling ----------------------------------------------------------------------------
def cancel_when(win, stage: str):
    """Cancel as soon as `stage` starts, from the worker's own thread (so it cannot miss)."""
    def hook(worker):
        worker.reporter.signals.stageStarted.connect(
            lambda name: name == stage and worker.cancel(),
            Qt.ConnectionType.DirectConnection)
    win.workerCreated.connect(hook)


def test_cancel_between_stages_leaves_no_output(qtbot, win, rooms):
    win.open_map(rooms)
    cancel_when(win, "vis")   # the bsp stage has written rooms.bsp and rooms.prt by then
    compile_and_wait(qtbot, win, "cancelled")
    assert outputs(rooms.parent) == []
    assert win.stage_rows["bsp"].bar.value() == 100
    assert win.stage_rows["vis"].status.text() == "cancelled"
    assert "compile cancelled; removed or put back: rooms.bsp, rooms.prt" in win.log_text()
    assert win.compile_button.isEnabled() and not win.view_button.isEnabled()
    assert list(top_items(win)) == ["Entities"]   # the cancelled run's tree is gone too


def test_cancel_button_stops_a_running_stage(qtbot, win, rooms):
    win.open_map(rooms)
    assert not win.cancel_button.isEnabled()
    win.start_compile()
    assert win.cancel_button.isEnabled()
    # as soon as the bsp stage shows progress, press Cancel
    qtbot.waitUntil(lambda: any(s == "progress" for s, _, _ in win.signal_log), timeout=30_000)
    with qtbot.waitSignal(win.compileFinished, timeout=COMPILE_TIMEOUT) as blocker:
        qtbot.mouseClick(win.cancel_button, Qt.MouseButton.LeftButton)
    assert blocker.args == ["cancelled"]
    finished(qtbot, win)
    assert outputs(rooms.parent) == []
    assert "cancelled" in [row.status.text() for row in win.stage_rows.values()]


def test_cancel_puts_back_the_previous_compile(qtbot, win, rooms):
    win.open_map(rooms)
    compile_and_wait(qtbot, win)
    folder = rooms.parent
    before = {n: ((folder / n).stat().st_ino, (folder / n).stat().st_mtime_ns,
                  (folder / n).read_bytes()) for n in outputs(folder)}
    assert set(before) == {"rooms.bsp", "rooms.prt", "rooms.lit"}
    cancel_when(win, "light")   # bsp and vis have replaced rooms.bsp by then
    compile_and_wait(qtbot, win, "cancelled")
    after = {n: ((folder / n).stat().st_ino, (folder / n).stat().st_mtime_ns,
                 (folder / n).read_bytes()) for n in outputs(folder)}
    assert after == before   # the very files of the finished compile, not copies


# --- options, files ------------------------------------------------------------------------
def test_options_are_remembered(qtbot, settings, tmp_path, rooms):
    first = MainWindow(settings)
    qtbot.addWidget(first)
    first.fast_vis.setChecked(True)
    first.extra.setChecked(True)
    first.bounce.setValue(3)
    first.threads.setValue(2)
    first.cluster.setText("tcp://render1:8786")
    first.lights_file.setText(str(tmp_path / "lights.rad"))
    first.wad_list.addItems([str(tmp_path / "wads"), str(tmp_path / "more")])
    first.open_map(rooms)
    first.close()

    second = MainWindow(QSettings(settings.fileName(), QSettings.Format.IniFormat))
    qtbot.addWidget(second)
    o = second.options()
    assert (o.fast_vis, o.extra, o.bounce, o.threads) == (True, True, 3, 2)
    assert o.wadpath == [str(tmp_path / "wads"), str(tmp_path / "more")]
    c = o.to_compile_options()
    assert c.lights_file == tmp_path / "lights.rad" and c.fast_vis and c.extra
    assert c.bsp.wadpath == [tmp_path / "wads", tmp_path / "more"]
    assert c.cluster == "tcp://render1:8786"
    second.cluster.setText("")
    assert second.options().to_compile_options().cluster is None
    # the default bounce count is "whatever the level says"
    second.bounce.setValue(-1)
    assert second.options().to_compile_options().bounce is None
    # recent files survive too, and open from the menu
    assert second.recent_files() == [str(rooms.resolve())]
    actions = second.recent_menu.actions()
    assert [a.text() for a in actions] == [str(rooms.resolve())]
    actions[0].trigger()
    assert second.map_path == rooms.resolve()


def test_open_dialog_and_drag_and_drop(qtbot, win, rooms, tmp_path, monkeypatch):
    monkeypatch.setattr(QFileDialog, "getOpenFileName", lambda *a, **k: (str(rooms), ""))
    win.choose_map()
    assert win.map_path == rooms.resolve()

    other = tmp_path / "other.map"
    other.write_text(two_rooms())
    for name, accepted in ((tmp_path / "notes.txt", False), (other, True)):
        mime = QMimeData()
        mime.setUrls([QUrl.fromLocalFile(str(name))])
        enter = QDragEnterEvent(QPointF(10, 10), Qt.DropAction.CopyAction, mime,
                                Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier)
        win.dragEnterEvent(enter)
        assert enter.isAccepted() == accepted
        if accepted:
            drop = QDropEvent(QPointF(10, 10), Qt.DropAction.CopyAction, mime,
                              Qt.MouseButton.LeftButton, Qt.KeyboardModifier.NoModifier)
            win.dropEvent(drop)
    assert win.map_path == other.resolve()
    assert win.recent_files()[:2] == [str(other.resolve()), str(rooms.resolve())]


def test_command_line_takes_an_optional_map():
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args([]).map is None
    assert parser.parse_args(["e1m1.map"]).map == Path("e1m1.map")


# --- a real level's tree -------------------------------------------------------------------
def test_reference_level_tree_opens_lazily(qtbot, win):
    path = CORPUS / "reference_bsp" / "d3_house.bsp"
    if not path.is_file():
        pytest.skip("../shared/corpus not present")
    from brushwork.geometry.bsputil import decompress_row
    from brushwork.gui.worker import load_tree

    tree = load_tree(path)
    win._fill_bsp(tree)
    bsp = tree.bsp
    # only what has been opened exists: the models and one placeholder each
    assert len(win.find_items("bspnode")) == len(bsp.models)
    head = expand(win, top_items(win)["BSP tree"].child(0))[0]
    assert len(win.find_items("bspnode")) == len(bsp.models) + 1
    assert len(expand(win, head)) == 2
    # each leaf's PVS size is its decoded row's
    visleafs = int(bsp.models[0]["visleafs"])
    for leaf in (1, visleafs // 2, visleafs):
        row = decompress_row(bsp.visibility, int(bsp.leaves[leaf]["visofs"]), visleafs)
        assert tree.pvs_size(leaf) == int(np.count_nonzero(row))
        assert f"sees {int(np.count_nonzero(row))}" in tree.label(("leaf", leaf))
    assert "portals" in tree.label(("leaf", 1))


def test_reporter_throttles_progress(qtbot):
    from brushwork.gui.worker import QtReporter

    r = QtReporter()
    r.stage = "bsp"
    got = []
    r.signals.progress.connect(lambda *a: got.append(a))
    r.begin("tree", 10)
    for _ in range(5000):   # far past its total, as the tree step counts nodes
        r.advance()
    r.end()
    assert ("bsp", 10, 10) in got and len(got) < 20
    assert all(done <= total for _, done, total in got)


# The real window on a real X server (the xcb platform, as on a desktop) ------------------------
def test_window_opens_on_xcb_and_fits_a_small_screen(xvfb_display, rooms):
    """Qt's xcb platform loads (every library it needs is there), the window maps, paints,
    and fits the 1280x720 screen."""
    import json
    import subprocess

    env = dict(os.environ, DISPLAY=xvfb_display, QT_QPA_PLATFORM="xcb")
    env.pop("WAYLAND_DISPLAY", None)
    r = subprocess.run([sys.executable, str(Path(__file__).with_name("gui_driver.py")),
                        str(rooms)], capture_output=True, text=True, env=env, timeout=120,
                       check=False)
    assert r.returncode == 0, f"exit {r.returncode}: {r.stderr[-3000:]}"
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["platform"] == "xcb"
    assert got["screen"] == [1280, 720]
    x, y, w, h = got["frame"]
    assert x >= 0 and y >= 0 and x + w <= 1280 and y + h <= 720, got
    assert got["visible"] and got["exposed"]
    assert "rooms.map" in got["title"]
    assert got["pixels_std"] > 5  # the window drew itself: not one flat colour
