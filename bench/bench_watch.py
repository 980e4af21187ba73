"""The watch loop's save-to-picture time: from saving the map to the viewer's first frame of
the recompiled level, warm (the watcher has compiled once, the viewer is open).

    python bench/bench_watch.py                 # d3_house, 3 saves
    python bench/bench_watch.py --saves 5 d5_start

Runs `brushwork watch LEVEL.map` as a user would, in a process of its own, opens the real
viewer window in this one (on $DISPLAY, or on a private Xvfb when there is none), then
saves the map with one light changed, again and again, each time waiting for the viewer to
draw the new level. Prints a line for each save and the median.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"


def start_display() -> subprocess.Popen | None:
    """A private X server when there is no display; None when there is one."""
    if os.environ.get("DISPLAY"):
        return None
    read, write = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x720x24",
                             "-nolisten", "tcp"], pass_fds=(write,),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as fh:
        os.environ["DISPLAY"] = ":" + fh.readline().strip()
    return proc


def change_a_light(text: str, n: int) -> str:
    """The map with its first light's brightness changed (a new value for each save)."""
    m = re.search(r'"classname" "light[^"]*"', text)
    start = text.rindex("{", 0, m.start())
    end = text.index("}", m.end())
    body = text[start:end]
    new = re.sub(r'\n"light" "[^"]*"', "", body) + f'"light" "{200 + 40 * (n % 5)}"\n'
    return text[:start] + new + text[end:]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("level", nargs="?", default="d3_house")
    ap.add_argument("--saves", type=int, default=3)
    args = ap.parse_args()
    src = CORPUS / f"{args.level}.map"
    if not src.is_file():
        print(f"bench_watch: {src} not present", file=sys.stderr)
        return 1
    folder = Path(tempfile.mkdtemp(prefix="brushwork-watch-"))
    level = folder / src.name
    shutil.copyfile(src, level)
    xvfb = start_display()
    watcher = subprocess.Popen([sys.executable, "-m", "brushwork", "watch", str(level),
                                "-wadpath", str(CORPUS / "wads"), "--quiet-time", "3600",
                                "-nocolor"], stderr=subprocess.PIPE, text=True)
    lines: list[str] = []

    def read() -> None:
        for line in watcher.stderr:
            lines.append(line.rstrip())

    threading.Thread(target=read, daemon=True).start()
    try:
        t0 = time.perf_counter()
        while not any("quick compile (" in line for line in lines):
            if watcher.poll() is not None or time.perf_counter() - t0 > 600:
                print("\n".join(lines), file=sys.stderr)
                return 1
            time.sleep(0.1)
        first = time.perf_counter() - t0
        print(f"first compile (kernels loading, cold process): {first:.2f} s")
        return measure(level, args.saves, lines)
    finally:
        watcher.terminate()
        watcher.wait()
        if xvfb is not None:
            xvfb.terminate()
        shutil.rmtree(folder, ignore_errors=True)


def measure(level: Path, saves: int, lines: list[str]) -> int:
    import pyglet

    from brushwork.viewer.camera import Camera
    from brushwork.viewer.level import load_level
    from brushwork.viewer.window import ViewerWindow

    bsp = level.with_suffix(".bsp")
    lv = load_level(bsp)
    win = ViewerWindow(lv, Camera(pos=lv.scene.camera_pos.copy(), yaw=lv.scene.camera_yaw),
                       size=(640, 480), watch=True)
    text = level.read_text()
    times: list[float] = []
    state = {"saved": 0.0, "n": 0, "mark": 0}

    def save(dt: float = 0.0) -> None:
        state["n"] += 1
        state["mark"] = len(lines)
        state["saved"] = time.perf_counter()
        level.write_text(change_a_light(text, state["n"]))

    def shown(at: float) -> None:
        if not state["saved"]:
            return
        seconds = at - state["saved"]
        times.append(seconds)
        compile_line = next((line for line in lines[state["mark"]:] if "quick compile (" in line),
                            "")
        took = re.search(r"\) ([\d.]+) s", compile_line)
        print(f"save {state['n']}: save to picture {seconds:.2f} s"
              f" (the watcher's compile {took.group(1) if took else '?'} s)")
        state["saved"] = 0.0
        if state["n"] < saves:
            pyglet.clock.schedule_once(save, 1.0)
        else:
            pyglet.clock.schedule_once(lambda dt: win.close(), 0.2)

    win.on_reloaded = shown
    pyglet.clock.schedule_once(save, 1.5)
    win.run()
    if times:
        print(f"median save to picture over {len(times)} saves: "
              f"{statistics.median(times):.2f} s")
    return 0 if len(times) == saves else 1


if __name__ == "__main__":
    raise SystemExit(main())
