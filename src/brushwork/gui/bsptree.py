"""The compiled tree as the window shows it: labels and details of nodes and leaves.

Read from the written LEVEL.bsp (and LEVEL.prt for the portals), so what the tree view
shows is exactly what the engine will load, leaf numbers and all, and the PVS of a leaf is
the row vis stored for it. No Qt here: the tree widget asks for labels and children lazily.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brushwork.formats.bspfile import Bsp
from brushwork.formats.contents import CONTENTS_NAMES
from brushwork.formats.prtfile import PortalFile

# an item of the tree: ("node", index), ("leaf", index) or ("model", index)
Ref = tuple[str, int]
AXES = "xyz"


def contents_name(value: int) -> str:
    return CONTENTS_NAMES.get(int(value), f"contents {int(value)}")


@dataclass
class PvsInfo:
    """Per BSP leaf: how many leaves its PVS holds (-1: no row stored)."""

    counts: np.ndarray
    visleafs: int


def pvs_counts(bsp: Bsp) -> PvsInfo | None:
    """Decode each world leaf's visibility row; None when the level has no vis data."""
    from brushwork.geometry.bsputil import decompress_row

    if len(bsp.models) == 0 or not bsp.visibility:
        return None
    visleafs = int(bsp.models[0]["visleafs"])
    counts = np.full(len(bsp.leaves), -1, dtype=np.int64)
    offsets = bsp.leaves["visofs"]
    for leaf in range(1, min(visleafs, len(bsp.leaves) - 1) + 1):
        ofs = int(offsets[leaf])
        if ofs >= 0:
            counts[leaf] = int(decompress_row(bsp.visibility, ofs, visleafs).sum())
    return PvsInfo(counts, visleafs)


def portal_counts(prt: PortalFile | None, num_leaves: int) -> tuple[np.ndarray, list]:
    """Per BSP leaf: the number of vis portals that touch it, and their (leaf, leaf) pairs."""
    counts = np.zeros(num_leaves, dtype=np.int64)
    pairs: list[tuple[int, int]] = []
    if prt is None:
        return counts, pairs
    clusters = prt.leaf_clusters
    for a, b, _ in prt.portals:
        pairs.append((a, b))
    if clusters is None:
        for a, b in pairs:
            for v in (a, b):
                if 0 <= v + 1 < num_leaves:
                    counts[v + 1] += 1
    else:  # PRT2: portals join clusters; a leaf has its cluster's portals
        per_cluster = np.zeros(prt.num_nodes, dtype=np.int64)
        for a, b in pairs:
            per_cluster[a] += 1
            per_cluster[b] += 1
        for leaf, c in enumerate(clusters):
            if 0 <= leaf + 1 < num_leaves and 0 <= c < len(per_cluster):
                counts[leaf + 1] = per_cluster[c]
    return counts, pairs


class BspTree:
    """Labels, children and details of the nodes and leaves of a compiled level."""

    def __init__(self, bsp: Bsp, prt: PortalFile | None = None,
                 pvs: PvsInfo | None = None) -> None:
        self.bsp = bsp
        self.prt = prt
        self.pvs = pvs
        self.portals, self._pairs = portal_counts(prt, len(bsp.leaves))

    # structure -------------------------------------------------------------------------
    def roots(self) -> list[Ref]:
        return [("model", i) for i in range(len(self.bsp.models))]

    def children(self, ref: Ref) -> list[tuple[str, Ref]]:
        """(side name, child) pairs below an item."""
        kind, i = ref
        if kind == "model":
            head = int(self.bsp.models[i]["headnode"][0])
            return [("head", self._child(head))]
        if kind == "node":
            c = self.bsp.nodes[i]["children"]
            return [("front", self._child(int(c[0]))), ("back", self._child(int(c[1])))]
        return []

    @staticmethod
    def _child(value: int) -> Ref:
        return ("node", value) if value >= 0 else ("leaf", -value - 1)

    def has_children(self, ref: Ref) -> bool:
        return ref[0] != "leaf"

    # text ------------------------------------------------------------------------------
    def plane_text(self, planenum: int) -> str:
        p = self.bsp.planes[planenum]
        n = p["normal"]
        t = int(p["type"])
        if t < 3:
            return f"{AXES[t]} = {float(p['dist']):g}"
        return f"({n[0]:.3g} {n[1]:.3g} {n[2]:.3g})·p = {float(p['dist']):g}"

    def pvs_size(self, leaf: int) -> int | None:
        if self.pvs is None or leaf >= len(self.pvs.counts) or self.pvs.counts[leaf] < 0:
            return None
        return int(self.pvs.counts[leaf])

    def label(self, ref: Ref, side: str = "") -> str:
        kind, i = ref
        pre = f"{side}: " if side and side != "head" else ""
        if kind == "model":
            m = self.bsp.models[i]
            name = "world" if i == 0 else f"*{i}"
            return f"model {i} ({name}): {int(m['numfaces'])} faces"
        if kind == "node":
            node = self.bsp.nodes[i]
            return (f"{pre}node {i}: {self.plane_text(int(node['planenum']))}, "
                    f"{int(node['numfaces'])} faces")
        leaf = self.bsp.leaves[i]
        text = f"{pre}leaf {i}: {contents_name(leaf['contents'])}"
        if i == 0:
            return text + " (shared)"
        text += f", {int(leaf['nummarksurfaces'])} faces, {int(self.portals[i])} portals"
        size = self.pvs_size(i)
        if size is not None:
            text += f", sees {size}"
        return text

    def details(self, ref: Ref) -> str:
        kind, i = ref
        b = self.bsp
        if kind == "model":
            m = b.models[i]
            hulls = ", ".join(str(int(h)) for h in m["headnode"][1:])
            return "\n".join([
                f"model {i}" + (" (the world)" if i == 0 else ""),
                f"bounds: {_vec(m['mins'])} .. {_vec(m['maxs'])}",
                f"origin: {_vec(m['origin'])}",
                f"head node: {int(m['headnode'][0])}; clip hulls: {hulls}",
                f"faces: {int(m['numfaces'])} from {int(m['firstface'])}",
                f"vis leaves: {int(m['visleafs'])}",
            ])
        if kind == "node":
            node = b.nodes[i]
            pn = int(node["planenum"])
            p = b.planes[pn]
            front, back = (self.label(c) for _, c in self.children(ref))
            return "\n".join([
                f"node {i}",
                (f"plane {pn}: normal {_vec(p['normal'], '.4g')}, "
                 f"dist {float(p['dist']):g}, type {int(p['type'])}"),
                f"bounds: {_vec(node['mins'])} .. {_vec(node['maxs'])}",
                f"faces on the plane: {int(node['numfaces'])} from {int(node['firstface'])}",
                f"front: {front}",
                f"back: {back}",
            ])
        leaf = b.leaves[i]
        lines = [f"leaf {i}", f"contents: {contents_name(leaf['contents'])}",
                 f"bounds: {_vec(leaf['mins'])} .. {_vec(leaf['maxs'])}",
                 (f"faces: {int(leaf['nummarksurfaces'])} (marksurfaces from "
                  f"{int(leaf['firstmarksurface'])})"),
                 f"ambient sounds: {' '.join(str(int(a)) for a in leaf['ambient'])}"]
        if i > 0:
            others = [b_ + 1 if a + 1 == i else a + 1 for a, b_ in self._pairs
                      if self.prt is not None and self.prt.leaf_clusters is None
                      and i in (a + 1, b_ + 1)]
            text = f"portals: {int(self.portals[i])}"
            if others:
                text += " to leaves " + ", ".join(str(o) for o in others[:32])
                text += " ..." if len(others) > 32 else ""
            lines.append(text)
            size = self.pvs_size(i)
            if size is None:
                lines.append("PVS: not computed (run vis)")
            else:
                lines.append(f"PVS: {size} of {self.pvs.visleafs} leaves "
                             f"({100.0 * size / max(1, self.pvs.visleafs):.1f}%), "
                             f"visofs {int(leaf['visofs'])}")
        return "\n".join(lines)


def _vec(v, fmt: str = "g") -> str:
    return "(" + " ".join(format(float(x), fmt) for x in v) + ")"
