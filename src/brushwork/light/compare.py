"""Compare two lightings of the same level luxel by luxel.

Two light tools that saw the same faces (the same compiled BSP) give lightmaps of the same
sizes, so their style-0 maps can be laid side by side. `compare_lightmaps` does that over
every face that both lit with style 0 first, and says how far apart the two are in the
terms a mapper judges by eye: the share of luxels within 8 and 16 (of 0-255), the median
and 90th percentile of the absolute difference, the correlation, and the ratio of the means.
A face that only one of the two gave a style-0 map counts as black in the other (as the
engine draws a face without one), and such faces are also counted apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from brushwork.formats.bspfile import Bsp
from brushwork.geometry.bsputil import lightmap_extents


def lightmap_sizes(bsp: Bsp) -> np.ndarray:
    """(faces, 2) luxels along s and t of every face's lightmap, as engines size them."""
    nf = len(bsp.faces)
    out = np.zeros((nf, 2), np.int64)
    origin = np.zeros((1, 2), np.int64)
    extents = np.zeros((1, 2), np.int64)
    vecs = bsp.texinfo["vecs"].astype(np.float64)
    pts = bsp.vertices["point"].astype(np.float64)
    for f in range(nf):
        face = bsp.faces[f]
        first, count = int(face["firstedge"]), int(face["numedges"])
        se = bsp.surfedges[first:first + count]
        vi = np.where(se >= 0, bsp.edges["v"][np.abs(se), 0], bsp.edges["v"][np.abs(se), 1])
        tv = vecs[int(face["texinfo"])]
        st = pts[vi] @ tv[:, :3].T + tv[:, 3]
        lightmap_extents(st.min(axis=0)[None], st.max(axis=0)[None], origin, extents)
        out[f] = extents[0] + 1
    return out


@dataclass
class FaceDiff:
    face: int
    luxels: int
    mean_ours: float
    mean_ref: float
    mean_abs: float


@dataclass
class Comparison:
    """How far one lighting is from a reference, over the style-0 luxels of either."""

    luxels: int
    within8: float
    within16: float
    median_abs: float
    p90_abs: float
    correlation: float
    mean_ratio: float
    faces_both: int
    faces_only_ours: int
    faces_only_ref: int
    worst: list[FaceDiff] = field(default_factory=list)
    ours: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ref: np.ndarray = field(default_factory=lambda: np.zeros(0))
    face_of: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def row(self) -> list[str]:
        return [f"{100 * self.within8:.1f}%", f"{100 * self.within16:.1f}%",
                f"{self.median_abs:.0f}", f"{self.p90_abs:.0f}", f"{self.correlation:.2f}",
                f"{self.mean_ratio:.2f}"]


HEADERS = ["within 8", "within 16", "median abs diff", "p90", "correlation",
           "mean ours / ref"]


def _style0(bsp: Bsp, f: int, n: int, lump: np.ndarray) -> np.ndarray | None:
    """Face f's style-0 map, wherever it is among the face's styles (None: it has none)."""
    face = bsp.faces[f]
    ofs = int(face["lightofs"])
    if ofs < 0:
        return None
    for k, style in enumerate(face["styles"]):
        if style == 255:
            break
        if style == 0:
            start = ofs + k * n
            return lump[start:start + n] if start + n <= len(lump) else None
    return None


def compare_lightmaps(ours: Bsp, ref: Bsp, worst: int = 20) -> Comparison:
    """Compare the style-0 lightmaps (8-bit lump) of two lightings of the same faces."""
    if len(ours.faces) != len(ref.faces):
        raise ValueError(f"the levels have different faces ({len(ours.faces)} and "
                         f"{len(ref.faces)})")
    sizes = lightmap_sizes(ref)
    a_lump = np.frombuffer(ours.lighting, np.uint8)
    b_lump = np.frombuffer(ref.lighting, np.uint8)
    a_parts, b_parts, faces_of = [], [], []
    both = only_a = only_b = 0
    diffs: list[FaceDiff] = []
    for f in range(len(ref.faces)):
        n = int(sizes[f, 0] * sizes[f, 1])
        a = _style0(ours, f, n, a_lump)
        b = _style0(ref, f, n, b_lump)
        if a is None and b is None:
            continue
        # a face without a style-0 map is black in style 0, as the engine draws it
        if b is None:
            only_a += 1
        elif a is None:
            only_b += 1
        else:
            both += 1
        a = np.zeros(n) if a is None else a.astype(np.float64)
        b = np.zeros(n) if b is None else b.astype(np.float64)
        a_parts.append(a)
        b_parts.append(b)
        faces_of.append(np.full(n, f, np.int64))
        diffs.append(FaceDiff(f, n, float(a.mean()), float(b.mean()),
                              float(np.abs(a - b).mean())))
    if not a_parts:
        return Comparison(0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan, both, only_a,
                          only_b)
    a = np.concatenate(a_parts)
    b = np.concatenate(b_parts)
    d = np.abs(a - b)
    corr = float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else math.nan
    diffs.sort(key=lambda x: -x.mean_abs * x.luxels)
    return Comparison(luxels=len(a), within8=float((d <= 8).mean()),
                      within16=float((d <= 16).mean()), median_abs=float(np.median(d)),
                      p90_abs=float(np.percentile(d, 90)), correlation=corr,
                      mean_ratio=float(a.mean() / b.mean()) if b.mean() > 0 else math.nan,
                      faces_both=both, faces_only_ours=only_a, faces_only_ref=only_b,
                      worst=diffs[:worst], ours=a, ref=b, face_of=np.concatenate(faces_of))
