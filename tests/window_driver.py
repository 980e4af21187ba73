"""Run in a child process by the window tests: opens the real viewer window on $DISPLAY,
presses keys through the X server (XTest), as a user's keyboard would, and prints what the
camera did after each key as one JSON object.

    python window_driver.py LEVEL.bsp KEY [KEY ...]
    python window_driver.py LEVEL.bsp --replace-with OTHER.bsp

KEY is an X keysym name (w, a, Left, ...). With --replace-with, the keys are W held for a
moment, then OTHER.bsp is moved over LEVEL.bsp (as a compile does) and what the window
showed before and after is printed. Exit status 3 when no window can be opened.
"""

from __future__ import annotations

import ctypes
import json
import sys

HOLD = 0.3  # seconds each key is held


def main() -> int:
    from brushwork.viewer.camera import Camera
    from brushwork.viewer.level import load_level

    path, names = sys.argv[1], sys.argv[2:]
    replacement = None
    if names[:1] == ["--replace-with"]:
        replacement, names = names[1], ["w"]
    level = load_level(path)
    camera = Camera(pos=level.scene.camera_pos.copy(), yaw=float(level.scene.camera_yaw))
    try:
        from brushwork.viewer.window import ViewerWindow

        win = ViewerWindow(level, camera, size=(320, 240), watch=replacement is not None)
    except Exception as exc:  # noqa: BLE001 - no GLX, no GL 3.3: the caller skips
        print(f"cannot open the window: {exc}", file=sys.stderr)
        return 3
    import pyglet

    x11 = ctypes.cdll.LoadLibrary("libX11.so.6")
    xtst = ctypes.cdll.LoadLibrary("libXtst.so.6")
    x11.XStringToKeysym.restype = ctypes.c_ulong
    x11.XStringToKeysym.argtypes = [ctypes.c_char_p]
    x11.XKeysymToKeycode.argtypes = [ctypes.c_void_p, ctypes.c_ulong]
    x11.XSetInputFocus.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_int, ctypes.c_ulong]
    xtst.XTestFakeKeyEvent.argtypes = [ctypes.c_void_p, ctypes.c_uint, ctypes.c_int,
                                       ctypes.c_ulong]
    dpy = ctypes.cast(win.window._x_display, ctypes.c_void_p)
    xwin = win.window._window
    results: dict[str, dict] = {}
    todo = list(names)

    def state() -> dict:
        c = win.viewer.camera
        return {"pos": [float(v) for v in c.pos], "pitch": c.pitch, "yaw": c.yaw}

    def send(name: str, down: bool) -> None:
        code = x11.XKeysymToKeycode(dpy, x11.XStringToKeysym(name.encode()))
        xtst.XTestFakeKeyEvent(dpy, code, int(down), 0)
        x11.XFlush(dpy)

    def frame() -> list[float]:
        import numpy as np

        ctx = win.ctx
        w, h = win.window.get_framebuffer_size()
        pixels = np.frombuffer(ctx.screen.read(components=3, alignment=1), np.uint8)
        return [float(v) for v in pixels.reshape(h * w, 3).mean(axis=0)]

    def replace(dt: float) -> None:
        import os

        results["reload"] = {"before": state(), "frame_before": frame()}
        win.on_reloaded = lambda at: results["reload"].update(
            after=state(), frame=frame(), reloads=win.reloads) or win.close()
        os.replace(replacement, path)

    def press_next(dt: float = 0.0) -> None:
        if not todo:
            if replacement is not None and "reload" not in results:
                pyglet.clock.schedule_once(replace, 0.3)
                return
            win.close()
            return
        x11.XSetInputFocus(dpy, xwin, 2, 0)  # RevertToParent, CurrentTime
        results[todo[0]] = {"before": state()}
        send(todo[0], True)
        pyglet.clock.schedule_once(release, HOLD)

    def release(dt: float) -> None:
        send(todo[0], False)
        pyglet.clock.schedule_once(record, 0.15)

    def record(dt: float) -> None:
        name = todo.pop(0)
        results[name]["after"] = state()
        results[name]["held"] = [k for k, v in win.keys.data.items() if v]
        press_next()

    pyglet.clock.schedule_once(press_next, 0.5)  # let the window map first
    pyglet.clock.schedule_once(lambda dt: win.close(), 60)  # a ceiling: never hang a test
    win.run()
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
