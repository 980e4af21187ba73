"""A level as the viewer holds it: the BSP, its drawable scene, culling tables, and the
overlays found beside it (LEVEL.prt portals, LEVEL.pts leak trail). No GPU here."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import Bsp
from brushwork.formats.ptsfile import read_pts
from brushwork.geometry.bsputil import load_palette
from brushwork.geometry.check import load_checked
from brushwork.progress import Reporter
from brushwork.viewer.culling import Culler
from brushwork.viewer.scene import Scene, build_scene, portal_geometry


@dataclass
class Level:
    path: Path
    bsp: Bsp
    scene: Scene
    culler: Culler
    portals: tuple[np.ndarray, np.ndarray] | None
    leak: np.ndarray | None


def load_level(path: str | os.PathLike, *, palette: str | os.PathLike | None = None,
               fullbright: bool = False, reporter: Reporter | None = None) -> Level:
    """Read LEVEL.bsp and what lies beside it, ready for a Renderer."""
    reporter = reporter or Reporter()
    path = Path(path)
    reporter.begin("read", None)
    bsp = load_checked(path, lit=True)   # the scene's arrays trust every index
    reporter.end()
    scene = build_scene(bsp, palette=load_palette(palette), level_path=path,
                        fullbright=fullbright, reporter=reporter)
    culler = Culler(bsp, scene)
    portals = None
    prt = path.with_suffix(".prt")
    if prt.is_file():
        try:
            portals = portal_geometry(prt)
        except BrushworkError as exc:
            reporter.warning(f"portals not shown: {exc}")
    leak = None
    pts = path.with_suffix(".pts")
    if pts.is_file():
        leak = read_pts(pts).astype(np.float32)
        reporter.warning(f"{pts.name}: the level leaks; the trail is drawn in red")
    return Level(path=path, bsp=bsp, scene=scene, culler=culler, portals=portals, leak=leak)
