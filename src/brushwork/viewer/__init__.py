"""`brushwork view`: fly through a compiled level, or render one frame of it to a PNG.

The GPU-free parts (scene arrays, lightmap atlas, PVS and frustum culling, camera) live in
scene.py, culling.py and camera.py; render.py draws with moderngl; window.py is the pyglet
window and headless.py the EGL screenshot.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from brushwork.errors import BrushworkError, missing_file
from brushwork.progress import Reporter

MODES = ("textured", "lightmap", "texture", "wireframe", "portals")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected WIDTHxHEIGHT, e.g. 640x480, not {text!r}") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192):
        raise argparse.ArgumentTypeError("width and height must lie between 16 and 8192")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("level", help="the compiled level (LEVEL.bsp); LEVEL.lit, LEVEL.prt, "
                        "LEVEL.pts and textures/ beside it are used when present")
    parser.add_argument("--screenshot", metavar="OUT.png",
                        help="render one frame without a window, write it, print the stats "
                        "(without a display this happens anyway, to LEVEL.png)")
    parser.add_argument("--pos", nargs=3, type=float, metavar=("X", "Y", "Z"),
                        help="camera position (default: info_player_start at eye height)")
    parser.add_argument("--angles", nargs=2, type=float, metavar=("PITCH", "YAW"),
                        help="view angles in degrees; positive pitch looks down "
                        "(default: 0 and the start's angle)")
    parser.add_argument("--mode", choices=MODES, default="textured",
                        help="what to draw (default: textured)")
    parser.add_argument("--nocull", action="store_true",
                        help="draw every face: no PVS and no frustum culling")
    parser.add_argument("--size", type=_size, default=None, metavar="WxH",
                        help="image or window size (default 640x480 for screenshots, "
                        "1280x720 for the window)")
    parser.add_argument("--fov", type=float, default=90.0,
                        help="horizontal field of view in degrees (default 90)")
    parser.add_argument("--palette", metavar="PALETTE.lmp",
                        help="the 768-byte palette for the level's textures (default: the "
                        "one that ships)")
    parser.add_argument("--fullbright", action="store_true",
                        help="ignore the lightmaps and draw textures as painted")
    parser.add_argument("--time", type=float, default=0.0,
                        help="screenshot only: seconds of sky scroll and liquid ripple")


def _camera(args: argparse.Namespace, scene, size: tuple[int, int]):
    from brushwork.viewer.camera import Camera

    pos = np.array(args.pos, dtype=np.float64) if args.pos else scene.camera_pos.copy()
    pitch, yaw = (args.angles if args.angles else (0.0, scene.camera_yaw))
    if not 1.0 <= args.fov <= 170.0:
        raise BrushworkError(f"--fov must lie between 1 and 170 degrees, not {args.fov}")
    return Camera(pos=pos, pitch=float(pitch), yaw=float(yaw), fov_x=args.fov,
                  aspect=size[0] / size[1])


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    from brushwork.viewer.level import load_level

    path = Path(args.level)
    if not path.is_file():
        raise missing_file(path)
    level = load_level(path, palette=args.palette, fullbright=args.fullbright,
                       reporter=reporter)
    if args.mode == "portals" and level.portals is None:
        reporter.warning(f"no {path.with_suffix('.prt').name} beside the level: "
                         "no portals to show")
    screenshot = args.screenshot
    if not screenshot and not _have_display():
        # No display (a server, CI): show what the window would have shown, as a file.
        screenshot = str(path.with_suffix(".png"))
        reporter.warning(f"no display to open a window on: writing {screenshot} instead")
    if screenshot:
        from brushwork.viewer.headless import Offscreen, save_png

        size = args.size or (640, 480)
        camera = _camera(args, level.scene, size)
        off = Offscreen(level, size)
        try:
            pixels, stats = off.render(camera, mode=args.mode, cull=not args.nocull,
                                       time_s=args.time)
        finally:
            off.release()
        save_png(screenshot, pixels)
        print(stats.line())
        return 0
    from brushwork.viewer.window import open_window

    size = args.size or (1280, 720)
    # the window reads the level again whenever it is replaced (a compile, `brushwork watch`)
    open_window(level, _camera(args, level.scene, size), size=size, mode=args.mode,
                cull=not args.nocull, watch=True,
                loader=lambda: load_level(path, palette=args.palette,
                                          fullbright=args.fullbright))
    return 0


def _have_display() -> bool:
    if os.name != "posix" or _is_macos():
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _is_macos() -> bool:
    import sys

    return sys.platform == "darwin"
