"""Run in a child process by the window tests: opens the real viewer window on $DISPLAY,
presses keys through the X server (XTest), as a user's keyboard would, and prints what the
camera did after each key as one JSON object.

    python window_driver.py LEVEL.bsp KEY [KEY ...]

KEY is an X keysym name (w, a, Left, ...). Exit status 3 when no window can be opened.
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
    level = load_level(path)
    camera = Camera(pos=level.scene.camera_pos.copy(), yaw=float(level.scene.camera_yaw))
    try:
        from brushwork.viewer.window import ViewerWindow

        win = ViewerWindow(level, camera, size=(320, 240))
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

    def press_next(dt: float = 0.0) -> None:
        if not todo:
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
    win.run()
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
