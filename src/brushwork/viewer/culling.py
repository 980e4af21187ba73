"""What the camera could see: its leaf, that leaf's PVS, and the view frustum. Plain numpy.

Each frame the viewer finds the leaf the camera is in by walking the world's node tree,
decodes that leaf's row of the visibility lump (cached: the camera stays in a leaf for many
frames), keeps the PVS leaves whose boxes touch the frustum, and marks the faces those
leaves list. Brush models are culled by their faces' boxes against the frustum only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from brushwork.formats.bspfile import Bsp
from brushwork.geometry.bsputil import decompress_row, point_leaf, ranges, tree_arrays
from brushwork.viewer.scene import Scene


@dataclass
class CullStats:
    """What one frame's culling kept."""

    leaf: int
    leaves: int  # world leaves drawn (in the PVS and the frustum)
    faces: int  # faces drawn (world and brush models)


class Culler:
    """Per-frame culling for one level, with the tables it needs built once."""

    def __init__(self, bsp: Bsp, scene: Scene) -> None:
        self.bsp = bsp
        self.scene = scene
        self.num_leaves = len(bsp.leaves)
        self.visleafs = int(bsp.models[0]["visleafs"]) if len(bsp.models) else 0
        self.visleafs = min(self.visleafs, max(self.num_leaves - 1, 0))
        lv = bsp.leaves
        ms_index = ranges(lv["firstmarksurface"], lv["nummarksurfaces"])
        ms_index = ms_index[ms_index < len(bsp.marksurfaces)]
        counts = lv["nummarksurfaces"].astype(np.int64)
        self.ms_leaf = np.repeat(np.arange(self.num_leaves), counts)[:len(ms_index)]
        self.ms_face = bsp.marksurfaces[ms_index].astype(np.int64)
        keep = self.ms_face < len(bsp.faces)
        self.ms_leaf, self.ms_face = self.ms_leaf[keep], self.ms_face[keep]
        self.leaf_mins = lv["mins"].astype(np.float64)
        self.leaf_maxs = lv["maxs"].astype(np.float64)
        self.world_leaf = np.zeros(self.num_leaves, dtype=bool)
        self.world_leaf[1:1 + self.visleafs] = True
        drawn = scene.face_group >= 0
        self.world_face = drawn & (scene.face_model == 0)
        self.model_face = drawn & (scene.face_model > 0)
        self._pvs_cache: dict[int, np.ndarray] = {}
        self.tree = tree_arrays(bsp)

    def pvs(self, leaf: int) -> np.ndarray:
        """Boolean mask over BSP leaves that `leaf` may see (all world leaves if unknown)."""
        cached = self._pvs_cache.get(leaf)
        if cached is not None:
            return cached
        mask = self.world_leaf.copy()
        if 1 <= leaf <= self.visleafs and self.bsp.visibility:
            row = decompress_row(self.bsp.visibility, int(self.bsp.leaves[leaf]["visofs"]),
                                 self.visleafs)
            mask[1:1 + self.visleafs] = row
            mask[leaf] = True
        self._pvs_cache[leaf] = mask
        return mask

    def faces_of_leaves(self, leaf_mask: np.ndarray) -> np.ndarray:
        """Boolean mask over faces listed by any leaf in `leaf_mask`."""
        faces = np.zeros(len(self.bsp.faces), dtype=bool)
        faces[self.ms_face[leaf_mask[self.ms_leaf]]] = True
        return faces

    def cull(self, eye: np.ndarray, planes: np.ndarray | None, *, use_pvs: bool = True,
             pvs_leaf: int | None = None) -> tuple[np.ndarray, CullStats]:
        """Faces to draw from `eye`. `planes` is the frustum (None: no frustum test);
        `pvs_leaf` replaces the camera's leaf when the PVS is locked."""
        leaf = point_leaf(self.bsp, eye, tree=self.tree)
        if not use_pvs:
            faces = self.world_face | self.model_face
            if planes is not None:
                faces &= boxes_in_frustum(planes, self.scene.face_mins, self.scene.face_maxs)
            return faces, CullStats(leaf=leaf, leaves=int(self.world_leaf.sum()),
                                    faces=int(faces.sum()))
        source = leaf if pvs_leaf is None else pvs_leaf
        leaves = self.pvs(source)
        if planes is not None:
            leaves = leaves & boxes_in_frustum(planes, self.leaf_mins, self.leaf_maxs)
        faces = self.faces_of_leaves(leaves) & self.world_face
        faces |= self.model_face
        if planes is not None:
            faces &= boxes_in_frustum(planes, self.scene.face_mins, self.scene.face_maxs)
        return faces, CullStats(leaf=leaf, leaves=int(leaves.sum()), faces=int(faces.sum()))


# Frustum -------------------------------------------------------------------------------------
def view_axes(pitch: float, yaw: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward, right, up for Quake view angles in degrees (positive pitch looks down)."""
    p, y = math.radians(pitch), math.radians(yaw)
    forward = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), -math.sin(p)])
    right = np.array([math.sin(y), -math.cos(y), 0.0])
    up = np.cross(right, forward)
    return forward, right, up


def frustum_planes(eye: np.ndarray, pitch: float, yaw: float, fov_x: float, aspect: float,
                   near: float = 0.0) -> np.ndarray:
    """The view frustum's side planes and near plane as rows (nx, ny, nz, d); a point p is
    inside when n . p >= d for every row. `fov_x` in degrees, `aspect` = width / height."""
    forward, right, up = view_axes(pitch, yaw)
    tx = math.tan(math.radians(fov_x) / 2)
    ty = tx / aspect
    # Inward normals of the four sides: each is perpendicular to the edge direction it bounds
    # (e.g. forward - right * tx on the left) and to the other screen axis.
    normals = [forward * tx + right, forward * tx - right, forward * ty + up, forward * ty - up]
    rows = []
    for n in normals:
        n = n / np.linalg.norm(n)
        rows.append((*n, float(n @ eye)))
    rows.append((*forward, float(forward @ eye) + near))
    return np.array(rows, dtype=np.float64)


def boxes_in_frustum(planes: np.ndarray, mins: np.ndarray, maxs: np.ndarray) -> np.ndarray:
    """Boolean per box: not entirely behind any plane (conservative: may keep a few boxes
    that are just outside a corner)."""
    mins = np.asarray(mins, dtype=np.float64)
    maxs = np.asarray(maxs, dtype=np.float64)
    inside = np.ones(len(mins), dtype=bool)
    for nx, ny, nz, d in planes:
        n = np.array([nx, ny, nz])
        # The box corner furthest along the normal.
        far = np.where(n >= 0, maxs, mins)
        inside &= far @ n >= d - 1e-3
    return inside
