"""Drawing a Scene with moderngl: one vertex buffer, one index buffer refilled each frame with
the triangles culling kept, one draw call per texture.

The renderer does not own a window: it draws into whatever framebuffer is bound, so the
pyglet window and the headless screenshot share it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import moderngl
import numpy as np

from brushwork.viewer.camera import Camera
from brushwork.viewer.culling import Culler, CullStats
from brushwork.viewer.scene import KIND_SKY, Scene

MODES = ("textured", "lightmap", "texture", "wireframe", "portals")
_MODE_CODE = {"textured": 0, "lightmap": 1, "texture": 2, "wireframe": 3, "portals": 0}

VERTEX_SHADER = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
in vec2 in_uv;
in vec2 in_luv;
out vec3 v_pos;
out vec2 v_uv;
out vec2 v_luv;
void main() {
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    v_pos = in_pos;
    v_uv = in_uv;
    v_luv = in_luv;
}
"""

FRAGMENT_SHADER = """
#version 330
uniform sampler2D u_tex;
uniform sampler2D u_front;
uniform sampler2D u_light;
uniform int u_mode;      // 0 texture x lightmap, 1 lightmap, 2 texture, 3 flat colour
uniform int u_kind;      // 0 normal, 1 sky, 2 liquid, 3 fence
uniform float u_time;
uniform vec3 u_eye;
uniform vec2 u_texsize;
uniform vec3 u_flat;
uniform float u_dim;
in vec3 v_pos;
in vec2 v_uv;
in vec2 v_luv;
out vec4 f_color;
void main() {
    if (u_mode == 3) { f_color = vec4(u_flat, 1.0); return; }
    vec3 light = texture(u_light, v_luv).rgb;
    if (u_mode == 1) { f_color = vec4(light * u_dim, 1.0); return; }
    vec3 col;
    float glow = 0.0;
    if (u_kind == 1) {
        // Quake's sky: two layers scrolling over a squashed dome around the eye.
        vec3 dir = v_pos - u_eye;
        dir.z *= 3.0;
        vec2 d = normalize(dir).xy * (6.0 * 63.0);
        vec4 back = texture(u_tex, (u_time * 8.0 + d) / 128.0);
        vec4 front = texture(u_front, (u_time * 16.0 + d) / 128.0);
        col = mix(back.rgb, front.rgb, front.a);
    } else if (u_kind == 2) {
        // Liquids ripple: each axis shifted by a sine of the other, as Quake warps them.
        vec2 st = v_uv * u_texsize;
        vec2 w = st + 8.0 * sin(st.yx * 0.125 + u_time);
        col = texture(u_tex, w / u_texsize).rgb;
    } else {
        vec4 t = texture(u_tex, v_uv);
        if (u_kind == 3) {
            if (t.a < 0.5) discard;
        } else {
            // alpha 1: lit texel; alpha 0.5: a glowing colour that ignores the lightmap
            glow = clamp((1.0 - t.a) * 2.0, 0.0, 1.0);
        }
        col = t.rgb;
    }
    if (u_mode == 0) col *= mix(light * (255.0 / 128.0), vec3(1.0), glow);
    f_color = vec4(col * u_dim, 1.0);
}
"""

COLOUR_VERTEX = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
void main() { gl_Position = u_mvp * vec4(in_pos, 1.0); }
"""

COLOUR_FRAGMENT = """
#version 330
uniform vec4 u_color;
out vec4 f_color;
void main() { f_color = u_color; }
"""


@dataclass
class FrameStats:
    """One frame's figures, as the on-screen line shows them."""

    frame_ms: float
    leaf: int
    leaves: int
    faces: int
    triangles: int

    def line(self) -> str:
        return (f"{self.frame_ms:6.2f} ms  leaf {self.leaf}  leaves {self.leaves}  "
                f"faces {self.faces}  triangles {self.triangles}")


def _mat(m: np.ndarray) -> bytes:
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()


class Renderer:
    """Owns the GPU copies of a Scene and draws it from a Camera."""

    def __init__(self, ctx: moderngl.Context, scene: Scene, culler: Culler,
                 portals: tuple[np.ndarray, np.ndarray] | None = None,
                 leak: np.ndarray | None = None) -> None:
        self.ctx = ctx
        self.scene = scene
        self.culler = culler
        self.prog = ctx.program(vertex_shader=VERTEX_SHADER, fragment_shader=FRAGMENT_SHADER)
        self.colour = ctx.program(vertex_shader=COLOUR_VERTEX, fragment_shader=COLOUR_FRAGMENT)
        self.prog["u_tex"].value = 0
        self.prog["u_front"].value = 1
        self.prog["u_light"].value = 2
        vertices = np.hstack([scene.positions, scene.tex_uv, scene.light_uv]).astype("f4")
        self.vbo = ctx.buffer(vertices.tobytes() if len(vertices) else b"\0" * 28)
        self.ibo = ctx.buffer(reserve=max(scene.triangles.nbytes, 12), dynamic=True)
        self.vao = ctx.vertex_array(self.prog, [(self.vbo, "3f 2f 2f", "in_pos", "in_uv",
                                                 "in_luv")], index_buffer=self.ibo,
                                    index_element_size=4)
        self.textures = []
        self.fronts = []
        for tex in scene.textures:
            self.textures.append(self._upload(tex.rgba, mipmaps=tex.kind != KIND_SKY))
            self.fronts.append(self._upload(tex.front) if tex.front is not None else None)
        self.flat = [tuple(0.35 + 0.65 * tex.average) for tex in scene.textures]
        atlas = scene.lightmaps.atlas
        self.lightmap = ctx.texture((atlas.shape[1], atlas.shape[0]), 3,
                                    np.ascontiguousarray(atlas).tobytes())
        self.lightmap.filter = (moderngl.LINEAR, moderngl.LINEAR)
        self.lightmap.repeat_x = self.lightmap.repeat_y = False
        self.portal_tris = self.portal_lines = None
        self._line_buffers: list[moderngl.Buffer] = []
        if portals is not None and len(portals[0]):
            self.portal_tris = self._line_vao(portals[0])
            self.portal_lines = self._line_vao(portals[1])
        self.leak = self._line_vao(leak) if leak is not None and len(leak) > 1 else None

    def _upload(self, rgba: np.ndarray, mipmaps: bool = True) -> moderngl.Texture:
        h, w = rgba.shape[:2]
        tex = self.ctx.texture((w, h), 4, np.ascontiguousarray(rgba, dtype=np.uint8).tobytes())
        if mipmaps:
            tex.build_mipmaps()
            tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.NEAREST)
        else:
            tex.filter = (moderngl.LINEAR, moderngl.NEAREST)
        return tex

    def _line_vao(self, points: np.ndarray) -> tuple[moderngl.VertexArray, int]:
        buf = self.ctx.buffer(np.ascontiguousarray(points, dtype="f4").tobytes())
        self._line_buffers.append(buf)
        return self.ctx.vertex_array(self.colour, [(buf, "3f", "in_pos")]), len(points)

    def release(self) -> None:
        """Free the GPU copies, as a window that reloads its level does with the old ones."""
        for pair in (self.portal_tris, self.portal_lines, self.leak):
            if pair is not None:
                pair[0].release()
        for buf in self._line_buffers:
            buf.release()
        for tex in [*self.textures, *(f for f in self.fronts if f is not None), self.lightmap]:
            tex.release()
        for obj in (self.vao, self.vbo, self.ibo, self.prog, self.colour):
            obj.release()

    def cull(self, camera: Camera, cull: bool = True, pvs_leaf: int | None = None
             ) -> tuple[np.ndarray, CullStats]:
        if cull:
            return self.culler.cull(camera.pos, camera.frustum(), pvs_leaf=pvs_leaf)
        return self.culler.cull(camera.pos, None, use_pvs=False)

    def draw(self, camera: Camera, mode: str = "textured", cull: bool = True,
             pvs_leaf: int | None = None, time_s: float = 0.0, finish: bool = False
             ) -> FrameStats:
        """Draw one frame into the bound framebuffer; returns what was drawn and how long it
        took (CPU culling plus GL; with `finish` the GPU's work is waited for)."""
        if mode not in MODES:
            raise ValueError(f"unknown view mode {mode!r}; expected one of {', '.join(MODES)}")
        t0 = time.perf_counter()
        ctx = self.ctx
        faces, stats = self.cull(camera, cull, pvs_leaf)
        sc = self.scene
        keep = faces[sc.tri_face] if len(sc.tri_face) else np.zeros(0, bool)
        tris = sc.triangles[keep]
        groups = sc.tri_group[keep]
        if len(tris):
            self.ibo.write(np.ascontiguousarray(tris).tobytes())
        counts = np.bincount(groups, minlength=len(sc.textures)) if len(groups) else \
            np.zeros(len(sc.textures), np.int64)
        starts = np.cumsum(counts) - counts

        wire = mode == "wireframe"
        ctx.clear(0.0, 0.0, 0.0, 1.0) if wire else ctx.clear(0.1, 0.1, 0.12, 1.0)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.BLEND)
        ctx.front_face = "cw"
        if wire:
            ctx.disable(moderngl.CULL_FACE)
        else:
            ctx.enable(moderngl.CULL_FACE)
        ctx.wireframe = wire
        mvp = camera.view_projection()
        p = self.prog
        p["u_mvp"].write(_mat(mvp))
        p["u_mode"].value = _MODE_CODE[mode]
        p["u_time"].value = float(time_s)
        p["u_eye"].value = tuple(float(v) for v in camera.pos)
        p["u_dim"].value = 0.55 if mode == "portals" else 1.0
        self.lightmap.use(2)
        for g in np.nonzero(counts)[0].tolist():
            tex = sc.textures[g]
            p["u_kind"].value = tex.kind
            p["u_texsize"].value = (float(tex.width), float(tex.height))
            p["u_flat"].value = self.flat[g]
            self.textures[g].use(0)
            front = self.fronts[g]
            (front or self.textures[g]).use(1)
            self.vao.render(moderngl.TRIANGLES, vertices=int(counts[g]) * 3,
                            first=int(starts[g]) * 3)
        ctx.wireframe = False

        self.colour["u_mvp"].write(_mat(mvp))
        if mode == "portals" and self.portal_tris is not None:
            ctx.disable(moderngl.CULL_FACE)
            ctx.enable(moderngl.BLEND)
            ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
            ctx.depth_mask = False
            self.colour["u_color"].value = (0.2, 0.6, 1.0, 0.25)
            vao, n = self.portal_tris
            vao.render(moderngl.TRIANGLES, vertices=n)
            self.colour["u_color"].value = (0.5, 0.9, 1.0, 0.9)
            vao, n = self.portal_lines
            vao.render(moderngl.LINES, vertices=n)
            ctx.depth_mask = True
            ctx.disable(moderngl.BLEND)
        if self.leak is not None:
            ctx.disable(moderngl.DEPTH_TEST)
            self.colour["u_color"].value = (1.0, 0.15, 0.1, 1.0)
            vao, n = self.leak
            vao.render(moderngl.LINE_STRIP, vertices=n)
            ctx.enable(moderngl.DEPTH_TEST)
        if finish:
            ctx.finish()
        ms = (time.perf_counter() - t0) * 1000.0
        return FrameStats(frame_ms=ms, leaf=stats.leaf, leaves=stats.leaves, faces=stats.faces,
                          triangles=len(tris))
