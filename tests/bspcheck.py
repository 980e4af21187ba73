"""Checks a user (or an engine) would make of a compiled BSP: every index in range, every
face's vertices on its plane; and small geometry helpers. Shared by the tests of several
stages."""

from __future__ import annotations

import numpy as np

from brushwork.formats.bspfile import Bsp


def check_indices(bsp: Bsp) -> None:
    """Every index in every lump points inside the lump it refers to."""
    nplanes, nfaces, nleaves = len(bsp.planes), len(bsp.faces), len(bsp.leaves)
    nnodes, nclip = len(bsp.nodes), len(bsp.clipnodes)
    if nnodes:
        assert (bsp.nodes["planenum"] >= 0).all() and (bsp.nodes["planenum"] < nplanes).all()
        ch = bsp.nodes["children"]
        assert (ch < nnodes).all()
        assert (-(ch[ch < 0] + 1) < nleaves).all()
        ff = bsp.nodes["firstface"].astype(np.int64)
        assert (ff + bsp.nodes["numfaces"] <= nfaces).all()
    if nfaces:
        f = bsp.faces
        assert (f["planenum"] >= 0).all() and (f["planenum"] < nplanes).all()
        assert np.isin(f["side"], (0, 1)).all()
        assert (f["texinfo"] >= 0).all() and (f["texinfo"] < len(bsp.texinfo)).all()
        assert (f["numedges"] >= 3).all()
        assert (f["firstedge"] >= 0).all()
        assert (f["firstedge"].astype(np.int64) + f["numedges"] <= len(bsp.surfedges)).all()
    if len(bsp.surfedges):
        assert (np.abs(bsp.surfedges) < len(bsp.edges)).all()
    if len(bsp.edges):
        assert (bsp.edges["v"] < len(bsp.vertices)).all()
    if len(bsp.texinfo):
        mt = bsp.texinfo["miptex"]
        assert (mt >= 0).all() and (mt < len(bsp.textures)).all()
    if nleaves:
        lf = bsp.leaves
        first = lf["firstmarksurface"].astype(np.int64)
        assert (first + lf["nummarksurfaces"] <= len(bsp.marksurfaces)).all()
    if len(bsp.marksurfaces):
        assert (bsp.marksurfaces < nfaces).all()
    if nclip:
        cp = bsp.clipnodes
        assert (cp["planenum"] >= 0).all() and (cp["planenum"] < nplanes).all()
        c = cp["children"]
        assert (c < nclip).all()
        assert np.isin(c[c < 0], (-1, -2, -3, -4, -5, -6)).all()
    for m in bsp.models:
        assert 0 <= m["headnode"][0] < max(nnodes, 1)
        for h in (1, 2):
            assert m["headnode"][h] < max(nclip, 1)
        assert m["firstface"] + m["numfaces"] <= nfaces


def max_plane_distance(bsp: Bsp) -> float:
    """The largest distance of a face vertex from its face's plane."""
    worst = 0.0
    normals = bsp.planes["normal"].astype(np.float64)
    dists = bsp.planes["dist"].astype(np.float64)
    for i in range(len(bsp.faces)):
        pts = bsp.face_vertices(i)
        pn = bsp.faces["planenum"][i]
        d = np.abs(pts @ normals[pn] - dists[pn])
        worst = max(worst, float(d.max()))
    return worst


def hull_point_contents(bsp: Bsp, hull: int, point, model: int = 0) -> int:
    """What the engine finds at a point in hull 0 (nodes) or hull 1/2 (clip nodes)."""
    p = np.asarray(point, dtype=np.float64)
    num = int(bsp.models[model]["headnode"][hull])
    if hull == 0:
        while num >= 0:
            node = bsp.nodes[num]
            pl = bsp.planes[node["planenum"]]
            d = float(pl["normal"].astype(np.float64) @ p - pl["dist"])
            num = int(node["children"][0] if d >= 0 else node["children"][1])
        return int(bsp.leaves[-(num + 1)]["contents"])
    while num >= 0:
        cn = bsp.clipnodes[num]
        pl = bsp.planes[cn["planenum"]]
        d = float(pl["normal"].astype(np.float64) @ p - pl["dist"])
        num = int(cn["children"][0] if d >= 0 else cn["children"][1])
    return num


def oriented(points, normal) -> np.ndarray:
    """Points as a winding, clockwise seen from the side `normal` points to."""
    w = np.array(points, dtype=np.float64)
    n = np.cross(w[0] - w[1], w[2] - w[1])
    if n @ np.asarray(normal, dtype=np.float64) < 0:
        w = w[::-1].copy()
    return w
