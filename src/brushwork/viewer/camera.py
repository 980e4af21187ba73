"""The fly camera: Quake view angles and the matrices GL wants. Plain numpy.

Quake's world has x forward (yaw 0), y left and z up; positive pitch looks down. The view
matrix maps that onto GL's eye space (x right, y up, looking down -z), which is a rotation,
so faces keep their winding: Quake faces are clockwise seen from the front.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from brushwork.viewer.culling import frustum_planes, view_axes


@dataclass
class Camera:
    """Where the eye is and where it looks. `fov_x` is the horizontal field of view."""

    pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pitch: float = 0.0
    yaw: float = 0.0
    fov_x: float = 90.0
    aspect: float = 4 / 3
    near: float = 4.0
    far: float = 32768.0

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return view_axes(self.pitch, self.yaw)

    def view(self) -> np.ndarray:
        forward, right, up = self.axes()
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = right, up, -forward
        m[:3, 3] = -m[:3, :3] @ np.asarray(self.pos, dtype=np.float64)
        return m

    def projection(self) -> np.ndarray:
        fx = 1.0 / math.tan(math.radians(self.fov_x) / 2)
        fy = fx * self.aspect
        n, f = self.near, self.far
        m = np.zeros((4, 4))
        m[0, 0], m[1, 1] = fx, fy
        m[2, 2] = (f + n) / (n - f)
        m[2, 3] = 2 * f * n / (n - f)
        m[3, 2] = -1.0
        return m

    def view_projection(self) -> np.ndarray:
        """Row-major 4x4; transpose (or `.T.tobytes()`) for GL's column-major uniform."""
        return self.projection() @ self.view()

    def frustum(self) -> np.ndarray:
        return frustum_planes(np.asarray(self.pos, dtype=np.float64), self.pitch, self.yaw,
                              self.fov_x, self.aspect, near=0.0)

    def move(self, forward: float, right: float, up: float) -> None:
        """Fly along the view direction (not the floor): how a level editor's camera moves."""
        f, r, _ = self.axes()
        self.pos = np.asarray(self.pos, dtype=np.float64) + f * forward + r * right + \
            np.array([0.0, 0.0, up])

    def turn(self, dpitch: float, dyaw: float) -> None:
        self.pitch = max(-89.0, min(89.0, self.pitch + dpitch))
        self.yaw = (self.yaw + dyaw) % 360.0
