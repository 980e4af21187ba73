"""The pyglet window: a fly camera over the Renderer, keys for the views, a line of stats.

Keys: WASD move, E / Q up / down, Shift faster, Ctrl slower, mouse (click to capture, Esc to
release) or arrow keys to look; C culling on/off, L lock the PVS where it is, Tab or 1-5
the view (textured, lightmap, texture, wireframe, portals), H help, Esc twice to quit.
The stats line is drawn from a Pillow-rendered texture, so no pyglet drawing shares the
moderngl state.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import moderngl
import numpy as np

from brushwork.viewer.camera import Camera
from brushwork.viewer.level import Level
from brushwork.viewer.render import MODES, FrameStats, Renderer

HELP = ("WASD move  E/Q up/down  Shift fast  Ctrl slow  mouse/arrows look  C cull  "
        "L lock PVS  Tab/1-5 view  Esc release mouse / quit")

SPEED = 320.0  # units per second, Quake's running speed
TURN = 120.0  # degrees per second with the arrow keys
MOUSE = 0.15  # degrees per pixel
IDLE = 1 / 15  # seconds between frames while only the sky and the water move

_TEXT_VS = """
#version 330
uniform vec4 u_rect;  // x, y, w, h in clip space
in vec2 in_corner;
out vec2 v_uv;
void main() {
    v_uv = vec2(in_corner.x, 1.0 - in_corner.y);
    gl_Position = vec4(u_rect.xy + in_corner * u_rect.zw, 0.0, 1.0);
}
"""
_TEXT_FS = """
#version 330
uniform sampler2D u_tex;
in vec2 v_uv;
out vec4 f_color;
void main() { f_color = texture(u_tex, v_uv); }
"""


class TextLine:
    """One line of text on screen: rendered by Pillow into a texture when it changes."""

    def __init__(self, ctx: moderngl.Context) -> None:
        from PIL import ImageFont

        self.ctx = ctx
        self.font = ImageFont.load_default()
        self.prog = ctx.program(vertex_shader=_TEXT_VS, fragment_shader=_TEXT_FS)
        corners = np.array([0, 0, 1, 0, 0, 1, 1, 1], dtype="f4")
        self.vao = ctx.vertex_array(self.prog, [(ctx.buffer(corners.tobytes()), "2f",
                                                 "in_corner")])
        self.tex: moderngl.Texture | None = None
        self.text = ""

    def set(self, text: str) -> None:
        if text == self.text and self.tex is not None:
            return
        from PIL import Image, ImageDraw

        self.text = text
        _, _, right, bottom = self.font.getbbox(text or " ")
        img = Image.new("RGBA", (right + 8, bottom + 6), (0, 0, 0, 160))
        ImageDraw.Draw(img).text((4, 3), text, font=self.font, fill=(255, 255, 255, 255))
        if self.tex is not None:
            self.tex.release()
        self.tex = self.ctx.texture(img.size, 4, img.tobytes())
        self.tex.filter = (moderngl.NEAREST, moderngl.NEAREST)

    def draw(self, screen_w: int, screen_h: int, line: int = 0) -> None:
        if self.tex is None:
            return
        w, h = self.tex.size
        ctx = self.ctx
        ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
        x0 = -1.0
        y0 = 1.0 - 2.0 * h * (line + 1) / screen_h
        self.prog["u_rect"].value = (x0, y0, 2.0 * w / screen_w, 2.0 * h / screen_h)
        self.tex.use(0)
        self.vao.render(moderngl.TRIANGLE_STRIP)
        ctx.disable(moderngl.BLEND)


class Viewer:
    """The window's state: camera, view mode, culling switches, and the per-frame update."""

    def __init__(self, level: Level, camera: Camera, mode: str = "textured",
                 cull: bool = True) -> None:
        self.level = level
        self.camera = camera
        self.mode = mode
        self.cull = cull
        self.locked_leaf: int | None = None
        self.stats: FrameStats | None = None
        self.t0 = time.perf_counter()
        self.frame_times: list[float] = []  # seconds between frames
        self.frames = 0
        self.last_frame: np.ndarray | None = None

    def toggle_lock(self) -> None:
        if self.locked_leaf is None:
            from brushwork.geometry.bsputil import point_leaf

            self.locked_leaf = point_leaf(self.level.bsp, self.camera.pos)
        else:
            self.locked_leaf = None

    def next_mode(self) -> None:
        self.mode = MODES[(MODES.index(self.mode) + 1) % len(MODES)]

    def status(self) -> str:
        s = self.stats
        if s is None:
            return ""
        frame = np.mean(self.frame_times[-30:]) * 1000.0 if self.frame_times else 0.0
        parts = [f"frame {frame:6.2f} ms", f"draw {s.frame_ms:5.2f} ms", f"leaf {s.leaf}",
                 f"leaves {s.leaves}", f"faces {s.faces}", self.mode]
        if not self.cull:
            parts.append("NO CULL")
        if self.locked_leaf is not None:
            parts.append(f"PVS locked at leaf {self.locked_leaf}")
        p = self.camera.pos
        parts.append(f"at {p[0]:.0f} {p[1]:.0f} {p[2]:.0f}")
        return "  ".join(parts)


class ViewerWindow:
    """The pyglet window around a Viewer: its event handlers, the fly keys and, when asked,
    a watch on the level file that reloads it in place with the camera where it stands."""

    def __init__(self, level: Level, camera: Camera, *, size: tuple[int, int] = (1280, 720),
                 mode: str = "textured", cull: bool = True, headless: bool = False,
                 max_frames: int | None = None, watch: bool = False,
                 loader: Callable[[], Level] | None = None) -> None:
        import pyglet

        if headless:
            pyglet.options["headless"] = True
        from pyglet.window import key

        self.pyglet = pyglet
        self.key = key
        config = pyglet.gl.Config(major_version=3, minor_version=3, forward_compatible=True,
                                  depth_size=24, double_buffer=True)
        self.window = pyglet.window.Window(size[0], size[1], resizable=True, config=config,
                                           caption=f"brushwork view - {level.path.name}",
                                           visible=not headless)
        self.ctx = moderngl.create_context()
        self.renderer = Renderer(self.ctx, level.scene, level.culler, level.portals, level.leak)
        self.text = TextLine(self.ctx)
        self.helpline = TextLine(self.ctx)
        self.helpline.set(HELP)
        self.viewer = Viewer(level, camera, mode, cull)
        self.max_frames = max_frames
        self.captured = False
        self.show_help = True
        self.last_text = 0.0
        self.last_draw = 0.0
        self.reloads = 0
        self.dirty = True  # something changed: draw at the next tick, not at the idle pace
        self.animated = _animated(level)
        self.reload_error: str | None = None
        self.on_reloaded = None  # called with the time the new level's first frame was drawn
        self._reloaded_at: float | None = None
        self._stamp = _file_stamp(level.path) if watch else None
        self._loading = None  # a thread reading the changed level
        self._loader = loader
        # The key-state handler gets a frame of its own below the window's handlers, so a
        # handler of ours for the same event never replaces it: both see every key.
        self.keys = key.KeyStateHandler()
        self.window.push_handlers(self.keys)
        self.window.push_handlers(on_draw=self.on_draw, on_key_press=self.on_key_press,
                                  on_mouse_press=self.on_mouse_press,
                                  on_mouse_motion=self.on_mouse_motion, on_close=self.on_close,
                                  on_resize=self.on_change, on_expose=self.on_change,
                                  on_activate=self.on_change)
        pyglet.clock.schedule_interval(self.update, 1 / 120)
        if watch:
            pyglet.clock.schedule_interval(self.poll, 0.02)

    # events --------------------------------------------------------------------------------
    def on_draw(self) -> None:
        viewer, ctx = self.viewer, self.ctx
        w, h = self.window.get_framebuffer_size()
        ctx.screen.use()
        ctx.viewport = (0, 0, w, h)
        viewer.camera.aspect = w / max(h, 1)
        t = time.perf_counter()
        viewer.stats = self.renderer.draw(viewer.camera, mode=viewer.mode, cull=viewer.cull,
                                          pvs_leaf=viewer.locked_leaf, time_s=t - viewer.t0)
        if self.last_draw:
            viewer.frame_times.append(t - self.last_draw)
            del viewer.frame_times[:-120]
        self.last_draw = t
        if t - self.last_text > 0.25:
            self.text.set(viewer.status())
            self.last_text = t
        self.text.draw(w, h, 0)
        if self.show_help:
            self.helpline.draw(w, h, 1)
        viewer.frames += 1
        if self._reloaded_at is not None:
            ctx.finish()
            if self.on_reloaded is not None:
                self.on_reloaded(time.perf_counter())
            self._reloaded_at = None
        if self.max_frames is not None and viewer.frames >= self.max_frames:
            viewer.last_frame = np.frombuffer(ctx.screen.read(components=3, alignment=1),
                                              np.uint8).reshape(h, w, 3)[::-1].copy()

    def on_key_press(self, symbol: int, modifiers: int):
        key, viewer = self.key, self.viewer
        self.dirty = True
        if symbol == key.ESCAPE:
            if self.captured:
                self.window.set_exclusive_mouse(False)
                self.captured = False
            else:
                self.window.close()
            return self.pyglet.event.EVENT_HANDLED
        if symbol == key.C:
            viewer.cull = not viewer.cull
        elif symbol == key.L:
            viewer.toggle_lock()
        elif symbol == key.TAB:
            viewer.next_mode()
        elif key._1 <= symbol <= key._5:
            viewer.mode = MODES[symbol - key._1]
        elif symbol == key.H:
            self.show_help = not self.show_help
        return None

    def on_mouse_press(self, x: int, y: int, button: int, modifiers: int) -> None:
        from pyglet.window import mouse

        if button == mouse.LEFT and not self.captured:
            self.window.set_exclusive_mouse(True)
            self.captured = True

    def on_mouse_motion(self, x: int, y: int, dx: int, dy: int) -> None:
        if self.captured:
            self.viewer.camera.turn(-dy * MOUSE, -dx * MOUSE)
            self.dirty = True

    def on_change(self, *args) -> None:
        """Resized, uncovered, focused: draw again soon (and let pyglet handle it too)."""
        self.dirty = True

    def on_close(self) -> None:
        _ = self.ctx.error  # pyglet checks glGetError on close; clear what moderngl left
        self.pyglet.clock.unschedule(self.update)
        self.pyglet.clock.unschedule(self.poll)

    def update(self, dt: float) -> None:
        """Move and turn the camera by the keys held down now."""
        key, keys = self.key, self.keys
        dt = min(dt, 0.1)
        speed = SPEED * dt
        if keys[key.LSHIFT] or keys[key.RSHIFT]:
            speed *= 3.0
        if keys[key.LCTRL] or keys[key.RCTRL]:
            speed *= 0.25
        fwd = (keys[key.W] - keys[key.S]) * speed
        right = (keys[key.D] - keys[key.A]) * speed
        up = (keys[key.E] - keys[key.Q]) * speed
        if fwd or right or up:
            self.viewer.camera.move(fwd, right, up)
            self.dirty = True
        turn = TURN * dt
        dyaw = (keys[key.LEFT] - keys[key.RIGHT]) * turn
        dpitch = (keys[key.DOWN] - keys[key.UP]) * turn
        if dyaw or dpitch:
            self.viewer.camera.turn(dpitch, dyaw)
            self.dirty = True
        if self.max_frames is not None:
            if self.viewer.frames >= self.max_frames:
                self.close()
            return
        # Frames are drawn when something changed, else at the idle pace: a software
        # renderer drawing 120 frames a second would take the cores a compile needs.
        if self.dirty or (self.animated and time.perf_counter() - self.last_draw >= IDLE):
            self.dirty = False
            self.window.draw(dt)

    # reloading -----------------------------------------------------------------------------
    def poll(self, dt: float = 0.0) -> None:
        """Start reading the level again when its file changed; swap it in once read."""
        path = self.viewer.level.path
        if self._loading is not None:
            if not self._loading.done():
                return
            future, self._loading = self._loading, None
            try:
                level = future.result()
            except Exception as exc:  # noqa: BLE001 - a half-written or bad file: keep the old
                self.reload_error = str(exc)
                return
            self.swap(level)
            return
        stamp = _file_stamp(path)
        if stamp is None or stamp == self._stamp:
            return
        self._stamp = stamp
        from concurrent.futures import ThreadPoolExecutor

        from brushwork.viewer.level import load_level

        pool = ThreadPoolExecutor(1)
        self._loading = pool.submit(self._loader or (lambda: load_level(path)))
        pool.shutdown(wait=False)

    def swap(self, level: Level) -> None:
        """Show `level` from where the camera stands now."""
        old = self.renderer
        self.renderer = Renderer(self.ctx, level.scene, level.culler, level.portals, level.leak)
        old.release()
        self.viewer.level = level
        self.animated = _animated(level)
        self.viewer.locked_leaf = None
        self.reloads += 1
        self.reload_error = None
        self._reloaded_at = time.perf_counter()
        self.dirty = True

    # running -------------------------------------------------------------------------------
    def close(self) -> None:
        _ = self.ctx.error
        self.window.close()
        self.pyglet.app.exit()

    def run(self) -> Viewer:
        # with max_frames (tests, headless runs) every tick draws; else update() decides
        self.pyglet.app.run(interval=0 if self.max_frames is not None else None)
        return self.viewer


def _animated(level: Level) -> bool:
    """Whether the level has surfaces that move by themselves (sky, liquids) and so need
    frames while nothing else changes."""
    from brushwork.viewer.scene import KIND_LIQUID, KIND_SKY

    return any(t.kind in (KIND_SKY, KIND_LIQUID) for t in level.scene.textures)


def _file_stamp(path) -> tuple[int, int, int] | None:
    """What tells that a file was replaced: inode, size, modification time."""
    import os

    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def open_window(level: Level, camera: Camera, *, size: tuple[int, int] = (1280, 720),
                mode: str = "textured", cull: bool = True, max_frames: int | None = None,
                headless: bool = False, watch: bool = False,
                loader: Callable[[], Level] | None = None) -> Viewer:
    """Run the window until it is closed (or for `max_frames` frames, which is how tests and
    `headless` runs use it); returns the viewer's final state. With `watch`, the level is
    read again (by `loader`, if given) whenever its file is replaced."""
    return ViewerWindow(level, camera, size=size, mode=mode, cull=cull, headless=headless,
                        max_frames=max_frames, watch=watch, loader=loader).run()
