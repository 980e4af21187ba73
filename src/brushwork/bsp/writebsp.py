"""The write stage: lay the trees, faces and tables out as the lumps of a Quake BSP.

Nodes are numbered depth first, front before back, world first, then each sub-model.
All solid leaves share leaf 0, as Quake engines expect; the other leaves of the world are
its vis leaves, numbered from 1 in the same order. Faces are stored on the node whose plane
they lie on, so the engine can draw a node's faces from the side the camera is on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from brushwork.bsp.brushes import PlaneTable, TexInfoTable
from brushwork.bsp.hulls import HullData
from brushwork.bsp.merge import Face
from brushwork.bsp.tjunc import EdgeData
from brushwork.bsp.tree import Node, iter_nodes
from brushwork.formats import bspfile
from brushwork.formats import contents as C


@dataclass
class ModelData:
    """One model ready to write: its tree (hull 0), its faces and where it sits."""

    head: Node
    mins: np.ndarray
    maxs: np.ndarray
    origin: np.ndarray
    hulls: tuple[HullData | None, HullData | None] = (None, None)  # clip hulls 1 and 2


class _Planes:
    """Output planes: only the positive plane of each pair that something uses."""

    def __init__(self, table: PlaneTable) -> None:
        self.table = table
        self.index: dict[int, int] = {}
        self.rows: list[tuple] = []

    def out(self, pn: int) -> tuple[int, int]:
        """(output plane number, side) for a plane of the table."""
        pair = pn >> 1
        i = self.index.get(pair)
        if i is None:
            i = len(self.rows)
            self.index[pair] = i
            k = pair << 1
            self.rows.append((self.table.normals[k], self.table.dists[k], self.table.types[k]))
        return i, pn & 1


def assemble(models: list[ModelData], all_faces: list[Face], edges: EdgeData,
             planes: PlaneTable, texinfo: TexInfoTable,
             entities: str) -> tuple[bspfile.Bsp, dict[int, int]]:
    """Build the Bsp of the whole level in the wide in-memory layout.

    Also returns the BSP leaf number given to each tree leaf (by its index), which the
    portal file needs."""
    out_planes = _Planes(planes)
    faces_by_node: dict[int, list[int]] = {}
    for fi, face in enumerate(all_faces):
        faces_by_node.setdefault(face.node, []).append(fi)

    nodes: list[tuple] = []
    leaves: list[tuple] = [(C.SOLID, np.zeros(3), np.zeros(3), [])]
    face_order: list[int] = []           # output face -> index into all_faces
    leaf_of_id: dict[int, int] = {}
    model_rows = []
    clipnodes: list[tuple] = []

    for model in models:
        first_face = len(face_order)
        head_index = len(nodes)
        first_leaf = len(leaves)
        if model.head.is_leaf:
            # a model needs a node at its head: give it one with both sides the same leaf
            _emit_single_leaf_model(model, nodes, leaves, leaf_of_id, out_planes)
        else:
            _emit_nodes(model.head, nodes, leaves, leaf_of_id, face_order, faces_by_node,
                        out_planes)
        visleafs = len(leaves) - first_leaf
        headnodes = [head_index, 0, 0, 0]
        for h, hull in enumerate(model.hulls):
            if hull is not None:
                headnodes[h + 1] = len(clipnodes)
                _emit_clipnodes(hull, clipnodes, out_planes)
        model_rows.append((model.mins, model.maxs, model.origin, headnodes, visleafs,
                           first_face, len(face_order) - first_face))

    bsp = bspfile.Bsp(version=bspfile.BSP29)
    bsp.entities = entities
    # planes
    bsp.planes = bspfile.empty("planes", len(out_planes.rows))
    if out_planes.rows:
        bsp.planes["normal"] = [r[0] for r in out_planes.rows]
        bsp.planes["dist"] = [r[1] for r in out_planes.rows]
        bsp.planes["type"] = [r[2] for r in out_planes.rows]
    # faces, in node order
    nf = len(face_order)
    bsp.faces = bspfile.empty("faces", nf)
    new_index = np.empty(len(all_faces), dtype=np.int64)
    new_index.fill(-1)
    for out_i, fi in enumerate(face_order):
        new_index[fi] = out_i
    if nf:
        order = np.array(face_order)
        pn_side = [out_planes.out(all_faces[fi].planenum) for fi in face_order]
        bsp.faces["planenum"] = [p for p, _ in pn_side]
        bsp.faces["side"] = [s for _, s in pn_side]
        bsp.faces["firstedge"] = edges.face_first[order]
        bsp.faces["numedges"] = edges.face_count[order]
        bsp.faces["texinfo"] = [all_faces[fi].texinfo for fi in face_order]
        bsp.faces["styles"] = 255
        bsp.faces["lightofs"] = -1
    # nodes
    bsp.nodes = _records("nodes", nodes, ("planenum", "children", "mins", "maxs", "firstface",
                                          "numfaces"))
    # leaves and marksurfaces
    marks: list[int] = []
    bsp.leaves = bspfile.empty("leaves", len(leaves))
    faces_of_leaf: dict[int, list[int]] = {}
    for fi, face in enumerate(all_faces):
        if new_index[fi] < 0:
            continue
        for lid in face.leaves:
            faces_of_leaf.setdefault(lid, []).append(int(new_index[fi]))
    for i, (contents, mins, maxs, ids) in enumerate(leaves):
        row = bsp.leaves[i]
        row["contents"] = contents
        row["visofs"] = -1
        row["mins"] = mins
        row["maxs"] = maxs
        row["firstmarksurface"] = len(marks)
        mine: list[int] = []
        for lid in ids:
            mine.extend(faces_of_leaf.get(lid, ()))
        mine = sorted(set(mine))
        marks.extend(mine)
        row["nummarksurfaces"] = len(mine)
    bsp.marksurfaces = np.array(marks, dtype=bspfile.MARKSURFACE)
    # clip nodes
    bsp.clipnodes = bspfile.empty("clipnodes", len(clipnodes))
    if clipnodes:
        bsp.clipnodes["planenum"] = [c[0] for c in clipnodes]
        bsp.clipnodes["children"] = [c[1] for c in clipnodes]
    # texinfo and textures
    bsp.texinfo = bspfile.empty("texinfo", len(texinfo.vecs))
    if texinfo.vecs:
        bsp.texinfo["vecs"] = np.array(texinfo.vecs).reshape(-1, 2, 4)
        bsp.texinfo["miptex"] = texinfo.miptex
        bsp.texinfo["flags"] = texinfo.flags
    bsp.textures = list(texinfo.textures)
    # vertices, edges (edge 0 is a dummy that must still name a real vertex)
    points = edges.vertices if len(edges.vertices) else np.zeros((1, 3))
    bsp.vertices = bspfile.empty("vertices", len(points))
    bsp.vertices["point"] = points
    bsp.edges = bspfile.empty("edges", len(edges.edges))
    bsp.edges["v"] = edges.edges
    bsp.surfedges = np.asarray(edges.surfedges, dtype=bspfile.SURFEDGE)
    # models
    bsp.models = _records("models", model_rows, ("mins", "maxs", "origin", "headnode",
                                                 "visleafs", "firstface", "numfaces"))
    return bsp, leaf_of_id


def _records(lump: str, rows: list[tuple], fields: tuple[str, ...]) -> np.ndarray:
    """A lump's array from rows of values given in the order of `fields`."""
    arr = bspfile.empty(lump, len(rows))
    for k, name in enumerate(fields):
        if rows:
            arr[name] = [r[k] for r in rows]
    return arr


def _leaf_child(leaf: Node, leaves: list, leaf_of_id: dict[int, int]) -> int:
    if leaf.contents == C.SOLID:
        return -1
    idx = leaf_of_id.get(leaf.index)
    if idx is None:
        idx = len(leaves)
        leaf_of_id[leaf.index] = idx
        leaves.append((leaf.contents, leaf.mins, leaf.maxs, [leaf.index]))
    return -(idx + 1)


def _emit_nodes(head: Node, nodes: list, leaves: list, leaf_of_id: dict[int, int],
                face_order: list[int], faces_by_node: dict[int, list[int]],
                out_planes: _Planes) -> None:
    # pass 1: number the nodes depth first, front before back
    order = [n for n in iter_nodes(head) if not n.is_leaf]
    base = len(nodes)
    number = {id(n): base + i for i, n in enumerate(order)}
    for node in order:
        plane, side = out_planes.out(node.planenum)
        kids = node.children if side == 0 else node.children[::-1]
        children = []
        for child in kids:
            if child.is_leaf:
                children.append(_leaf_child(child, leaves, leaf_of_id))
            else:
                children.append(number[id(child)])
        mine = faces_by_node.get(node.index, [])
        firstface = len(face_order)
        face_order.extend(mine)
        nodes.append((plane, children, node.mins, node.maxs, firstface, len(mine)))


def _emit_single_leaf_model(model: ModelData, nodes: list, leaves: list,
                            leaf_of_id: dict[int, int], out_planes: _Planes) -> None:
    """A model whose drawing hull is one leaf (all its brushes are clip, say) still needs
    a node at its head: split its box in two at an axial plane through the middle, each
    half a leaf of its own, so that every leaf has exactly one parent."""
    leaf = model.head
    mins = np.asarray(model.mins, dtype=np.float64)
    maxs = np.asarray(model.maxs, dtype=np.float64)
    normal = np.array([0.0, 0.0, 1.0])
    plane, side = out_planes.out(out_planes.table.find(normal, float((mins[2] + maxs[2]) / 2)))
    if leaf.contents == C.SOLID:
        children = [-1, -1]
    else:
        first = _leaf_child(leaf, leaves, leaf_of_id)
        leaves[-(first + 1)] = (leaf.contents, mins, maxs, [leaf.index])
        leaves.append((leaf.contents, mins, maxs, []))
        children = [first, -len(leaves)]
        if side:
            children.reverse()
    nodes.append((plane, children, mins, maxs, 0, 0))


def _emit_clipnodes(hull: HullData, clipnodes: list, out_planes: _Planes) -> None:
    """A clip hull's nodes, numbered after those already written."""
    base = len(clipnodes)
    table = out_planes.table
    for k in range(len(hull.dists)):
        plane, side = out_planes.out(table.find(hull.normals[k], float(hull.dists[k])))
        kids = [int(c) + base if c >= 0 else int(c) for c in hull.children[k]]
        if side:
            kids.reverse()
        clipnodes.append((plane, kids))
