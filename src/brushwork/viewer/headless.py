"""One frame without a window: an EGL context, an offscreen framebuffer, a PNG.

This is what `brushwork view LEVEL.bsp --screenshot OUT.png` and the tests use. It needs an
EGL driver (Mesa's llvmpipe works without a GPU).
"""

from __future__ import annotations

import io
import os

import numpy as np

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import atomic_write
from brushwork.viewer.camera import Camera
from brushwork.viewer.level import Level
from brushwork.viewer.render import FrameStats, Renderer


class NoGLContext(BrushworkError):
    """No OpenGL 3.3 context could be made (no EGL driver, no moderngl)."""


def create_context():
    """A standalone OpenGL 3.3 context through EGL, or NoGLContext saying why not."""
    try:
        import moderngl
    except ImportError as exc:  # pragma: no cover - moderngl is a declared dependency
        raise NoGLContext(f"moderngl is not installed: {exc}") from None
    try:
        return moderngl.create_standalone_context(require=330, backend="egl")
    except Exception as exc:  # noqa: BLE001 - the EGL loader raises many kinds of error
        raise NoGLContext(f"cannot create an EGL OpenGL context: {exc}") from None


class Offscreen:
    """A context, a framebuffer and a renderer for one level: draw frames and read them."""

    def __init__(self, level: Level, size: tuple[int, int], ctx=None) -> None:
        self.ctx = ctx or create_context()
        self.size = size
        self.fbo = self.ctx.simple_framebuffer(size)
        self.renderer = Renderer(self.ctx, level.scene, level.culler, level.portals, level.leak)

    def render(self, camera: Camera, mode: str = "textured", cull: bool = True,
               time_s: float = 0.0) -> tuple[np.ndarray, FrameStats]:
        """The frame as an (h, w, 3) uint8 array, top row first, and its stats."""
        self.fbo.use()
        camera.aspect = self.size[0] / self.size[1]
        stats = self.renderer.draw(camera, mode=mode, cull=cull, time_s=time_s, finish=True)
        raw = self.fbo.read(components=3, alignment=1)
        img = np.frombuffer(raw, dtype=np.uint8).reshape(self.size[1], self.size[0], 3)
        return img[::-1].copy(), stats

    def release(self) -> None:
        self.ctx.release()


def save_png(path: str | os.PathLike, pixels: np.ndarray) -> None:
    """Write an (h, w, 3) uint8 image as PNG, atomically."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(pixels, "RGB").save(buf, format="PNG")
    atomic_write(path, buf.getvalue())
