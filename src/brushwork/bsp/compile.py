"""`brushwork bsp`: the whole bsp stage, from a .map to a .bsp and a .prt (like qbsp).

This module only strings the stages together and handles files; each step lives in its own
module: mapfile (read), brushes, tree, portals, outside, faces, merge, tjunc, writebsp.
"""

from __future__ import annotations

import argparse
import gc
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from brushwork.bsp.brushes import WORLD_CLASSES, BrushSet, load_brushes
from brushwork.bsp.external import expand_external_maps
from brushwork.bsp.faces import make_faces
from brushwork.bsp.hulls import HullBuilder
from brushwork.bsp.merge import Face, merge_faces, merge_windings, plane_normals, subdivide_faces
from brushwork.bsp.options import QbspOptions, add_options, options_from
from brushwork.bsp.outside import flood_outside, prune_tree
from brushwork.bsp.portals import all_portals, make_portals
from brushwork.bsp.spawn import leave_out_spawn_errors
from brushwork.bsp.tjunc import build_edges
from brushwork.bsp.tree import Tree, build_tree, iter_nodes
from brushwork.bsp.writebsp import ModelData, assemble
from brushwork.errors import BrushworkError, LeakError, missing_file
from brushwork.formats import bspfile
from brushwork.formats import contents as C
from brushwork.formats.mapfile import read_map
from brushwork.formats.prtfile import PortalFile, write_prt
from brushwork.formats.ptsfile import write_pts
from brushwork.formats.texinfoflags import write_flags
from brushwork.formats.wad import TextureSet, find_wads
from brushwork.geometry.winding import is_tiny, winding_plane
from brushwork.progress import Reporter, Summary
from brushwork.resident import large_blocks_returned, load_kernels


@dataclass
class QbspResult:
    bsp_path: Path
    prt_path: Path | None
    pts_path: Path | None
    leaked: bool
    leak_entity: str | None
    bsp: bspfile.Bsp
    summary: Summary
    counts: dict[str, int]
    trees: list[Tree] = field(default_factory=list)


def compile_map(map_path: str | os.PathLike, *, wadpath=(), reporter: Reporter | None = None,
                output: str | os.PathLike | None = None, noclip: bool = False,
                bsp2: bool = False, onepass: bool = False,
                options: QbspOptions | None = None) -> QbspResult:
    """Compile a .map into LEVEL.bsp and LEVEL.prt (and LEVEL.pts when it leaks).

    The options come either as keywords or, from the command line and the window, as one
    QbspOptions (which then wins)."""
    reporter = reporter or Reporter()
    opts = options or QbspOptions(wadpath=list(wadpath), output=output, noclip=noclip,
                                  bsp2=bsp2, onepass=onepass)
    opts = replace(opts, wadpath=[Path(p) for p in opts.wadpath],
                   output=Path(opts.output) if opts.output else None)
    # The trees are graphs of cycles (parents, children, portals) of hundreds of thousands
    # of objects: the cyclic collector walked them again and again as they grew (on
    # lq_e1m1 5 s of the main process's 11 s of CPU). Nothing here needs it: the garbage is
    # collected once the collector is back on.
    # the stage's kernels loaded before any level data (with the collector still on for
    # the garbage numba leaves), and LLVM's code pages given back (about 70 MB); the hull
    # worker forked later shares them
    load_kernels("bsp")
    collecting = gc.isenabled()
    gc.disable()
    try:
        with large_blocks_returned():
            return _compile(Path(map_path), opts, reporter)
    finally:
        if collecting:
            gc.enable()


def _compile(map_path: Path, opts: QbspOptions, reporter: Reporter) -> QbspResult:
    t_start = time.perf_counter()
    bsp_path = opts.output or map_path.with_suffix(".bsp")
    prt_path = bsp_path.with_suffix(".prt")
    pts_path = bsp_path.with_suffix(".pts")
    if not map_path.exists():
        raise missing_file(map_path)
    if not bsp_path.parent.is_dir():
        raise BrushworkError("the output folder does not exist", str(bsp_path.parent))

    reporter.begin("map", 2)  # the file parsed, the external maps it names put in
    mapfile = read_map(map_path)
    reporter.advance()
    mapfile = expand_external_maps(mapfile, reporter)
    reporter.advance()
    reporter.end()
    mapfile = leave_out_spawn_errors(mapfile, reporter, keep=opts.keepspawnerrors)
    world = mapfile.entities[0].keys

    reporter.begin("textures")
    wad_key = world.get("wad", "") or world.get("_wad", "")
    wads, wad_warnings = find_wads(wad_key, map_path.parent, list(opts.wadpath))
    for w in wad_warnings:
        reporter.warning(w)
    if not wad_key.strip():
        # no wad key: every wad in the wad folders, in name order, as a mapper would expect
        wads = sorted({p for d in opts.wadpath if d.is_dir() for p in d.glob("*.wad")})
        folders = ", ".join(str(d) for d in opts.wadpath)
        reporter.warning("worldspawn has no \"wad\" key: looking for textures in " +
                         (folders or "no folder: name the folder of the level's wads"))
    textures = TextureSet(wads, reporter)
    reporter.end()

    brushset = load_brushes(mapfile, textures, reporter)
    if not brushset.models[0]:
        raise BrushworkError("the world has no brushes", str(map_path))
    # the map's brushes as parsed (7 MB on e1m1) are Brushes now: only whether an entity
    # had any is still asked (by the entities lump)
    brush_entities = {ei for ei, ent in enumerate(mapfile.entities) if ent.brushes}
    mapfile = replace(mapfile, entities=[replace(ent, brushes=[]) for ent in mapfile.entities])
    brushset.entities = mapfile.entities

    # clip hulls 1 and 2 grow in a worker process while this one builds the drawing hull
    hulls = None if opts.noclip else HullBuilder(brushset, mapfile.entities)
    try:
        return _compile_trees(map_path, opts, reporter, t_start, mapfile, brushset, textures,
                              hulls, bsp_path, prt_path, pts_path, brush_entities)
    finally:
        if hulls is not None:
            hulls.cancel()


def _compile_trees(map_path, opts, reporter, t_start, mapfile, brushset, textures, hulls,
                   bsp_path, prt_path, pts_path, brush_entities) -> QbspResult:
    # the world ------------------------------------------------------------------------------
    world_tree = build_tree(brushset.models[0], brushset.planes, reporter, "tree")
    outside = make_portals(world_tree, reporter, "portals")
    next_index = _number(world_tree)
    flood = flood_outside(world_tree, outside, mapfile.entities, reporter)
    if not flood.leaked and not opts.onepass:
        # Second pass, as Quake 2's qbsp does: now that the faces of the first tree show
        # which sides are seen, split on those first. Sides buried in walls or facing the
        # void then no longer cut open space into extra leaves.
        exposed = make_faces(all_portals(world_tree.leaves), brushset.planes, reporter,
                             step="faces 1").exposed
        _dismantle(world_tree)
        world_tree = outside = flood = None
        world_tree = build_tree(brushset.models[0], brushset.planes, reporter, "tree 2",
                                exposed=exposed)
        outside = make_portals(world_tree, reporter, "portals 2")
        next_index = _number(world_tree)
        flood = flood_outside(world_tree, outside, mapfile.entities, reporter)
    leak = None
    if flood.leaked:
        # as qbsp: the point file, and no portal file (vis cannot run on a leaking level);
        # an old one belongs to another compile, so it goes too
        write_pts(pts_path, flood.leak_points)
        if prt_path.exists():
            prt_path.unlink()
        leak = leak_message(flood.leak_entity, pts_path)
        line = mapfile.entities[flood.leak_entity.entity].line or None
        if opts.leaktest:
            raise LeakError(f"{leak} (--leaktest: no .bsp written)", str(map_path), line)
        where = f"{map_path}:{line}: " if line else ""
        reporter.warning(f"{where}{leak}; no {prt_path.name} written, so vis cannot run "
                         "until the leak is sealed")
    elif pts_path.exists():
        pts_path.unlink()  # an old trail would mislead the editor
    prune_tree(world_tree.head)
    world_tree.leaves = [n for n in iter_nodes(world_tree.head) if n.is_leaf]
    world_portals = all_portals(world_tree.leaves)
    world_faces = make_faces(world_portals, brushset.planes, reporter,
                             outside_is_empty=flood.leaked)
    # Of the portal graph only the openings between two leaves are left to write (the
    # .prt): the rest goes now, before the models, the merge and the lumps are made
    world_portals = [(a, b, p.winding) for p in world_portals if len(p.nodes) == 2
                     for a, b in [p.nodes] if _seen_through(a) and _seen_through(b)]
    _drop_portals(world_tree)
    outside = None
    missing = world_faces.missing
    model_faces: list[list[Face]] = [world_faces.faces]
    trees = [world_tree]
    # sub-models: one step, each model's tree, portals and faces inside it ---------------------
    if len(brushset.models) > 1:
        reporter.begin("models", len(brushset.models) - 1)
    for mi in range(1, len(brushset.models)):
        part = reporter.part()
        tree = build_tree(brushset.models[mi], brushset.planes, part, "tree")
        make_portals(tree, part)
        prune_tree(tree.head)
        next_index = _number(tree, start=next_index)
        made = make_faces(all_portals(tree.leaves), brushset.planes, part,
                          outside_is_empty=True)
        _drop_portals(tree)
        missing += made.missing
        model_faces.append(made.faces)
        trees.append(tree)
        reporter.advance()
    if len(brushset.models) > 1:
        reporter.end()

    hull_trees: list[tuple] = [(None, None)] * len(brushset.models)
    if hulls is not None:
        hull_trees = hulls.result(reporter)
        hulls = None

    if missing:
        reporter.warning(f"{missing} faces left out: no brush side lies on their portal "
                         "(usually slivers between nearly coplanar brushes)")

    reporter.begin("merge", len(model_faces))
    merged: list[list[Face]] = []
    for f in model_faces:
        pieces = subdivide_faces(merge_faces(f, brushset.planes), brushset.planes,
                                 brushset.texinfo)
        merged.append([face for face in pieces if not is_tiny(face.winding)])
        reporter.advance()
    reporter.end()

    all_faces: list[Face] = []
    face_model: list[int] = []
    models: list[ModelData] = []
    for mi, (tree, flist) in enumerate(zip(trees, merged)):
        all_faces.extend(flist)
        face_model.extend([mi] * len(flist))
        origin = brushset.model_origins[mi]
        mins, maxs = _model_bounds(brushset.models[mi])
        models.append(ModelData(head=tree.head, mins=mins, maxs=maxs, origin=origin,
                                hulls=hull_trees[mi]))

    reporter.begin("tjunc")
    edges = build_edges(all_faces, model=face_model)
    if (edges.face_count < 3).any():
        # welding closed up a sliver: leave it out and share the edges again
        keep = [i for i in range(len(all_faces)) if edges.face_count[i] >= 3]
        all_faces = [all_faces[i] for i in keep]
        face_model = [face_model[i] for i in keep]
        edges = build_edges(all_faces, model=face_model)
    reporter.end()

    reporter.begin("write", 3)  # the lumps, the portal file, the files on disk
    entities = _entities_text(brushset, brush_entities)
    bsp, leaf_number = assemble(models, all_faces, edges, brushset.planes, brushset.texinfo,
                                entities)
    reporter.advance()
    version, reason = bspfile.choose_version(bsp)
    if opts.bsp2:
        version = bspfile.BSP2
    elif version == bspfile.BSP2:
        reporter.info(f"writing BSP2: the level exceeds the BSP29 limit on {reason}")
    bsp.version = version
    data = bspfile.encode_bsp(bsp)
    prt = _portal_file(world_tree, world_portals, leaf_number, int(bsp.models[0]["visleafs"]))
    reporter.advance()
    bspfile.atomic_write(bsp_path, data)
    if not flood.leaked:
        write_prt(prt_path, prt)
    # which faces light smooths (`_phong` on func_group/func_detail, whose entities are gone)
    write_flags(bsp_path, brushset.texinfo.phong)
    lit_path = bsp_path.with_suffix(".lit")
    if lit_path.exists():
        # the new level has no lighting yet: an old .lit is another compile's, and engines,
        # vis and the viewer would read it against this one
        lit_path.unlink()
    reporter.advance()
    reporter.end()

    counts = {
        "entities": len(mapfile.entities),
        "brushes": brushset.brush_count,
        "dropped brushes": brushset.dropped,
        "planes": len(bsp.planes),
        "texinfo": len(bsp.texinfo),
        "textures": len(bsp.textures),
        "faces": len(bsp.faces),
        "nodes": len(bsp.nodes),
        "leaves": len(bsp.leaves),
        "vis leaves": int(bsp.models[0]["visleafs"]),
        "portals": len(prt.portals),
        "clip nodes": len(bsp.clipnodes),
        "vertices": len(bsp.vertices),
        "edges": len(bsp.edges),
        "models": len(bsp.models),
        "filled leaves": flood.filled,
        "tjunctions fixed": edges.tjunctions_fixed,
    }
    summary = Summary(f"bsp: {map_path.name}")
    # the leak first: it is what a mapper must fix before anything else
    summary.add("leak", f"YES: {leak}" if leak else "no")
    for k, v in counts.items():
        summary.add(k, v)
    summary.add("BSP version", bsp.version_name)
    for step, t in reporter.step_times.items():
        summary.add(f"time {step}", f"{t:.2f} s")
    summary.add("time total", f"{time.perf_counter() - t_start:.2f} s")
    if textures.missing:
        summary.add("missing textures", len(textures.missing))
    return QbspResult(bsp_path=bsp_path, prt_path=None if flood.leaked else prt_path,
                      pts_path=pts_path if flood.leaked else None, leaked=flood.leaked,
                      leak_entity=flood.leak_entity.classname if flood.leaked else None,
                      bsp=bsp, summary=summary, counts=counts, trees=trees)


def leak_message(occupant, pts_path: Path) -> str:
    """What a mapper needs to find a leak: which entity, where, and the point file."""
    x, y, z = (f"{c:g}" for c in occupant.origin)
    return (f"the level leaks: {occupant.classname} (entity {occupant.entity}) at ({x} {y} {z}) "
            f"reaches the void; the point file {pts_path.name} traces the way out "
            "(load it in the editor)")


def _model_bounds(brushes) -> tuple[np.ndarray, np.ndarray]:
    """The box of all of a model's brushes, clip brushes too: the engine only tests
    collisions with a model inside its box, and clip brushes are all a model may have."""
    if not brushes:
        return np.zeros(3), np.zeros(3)
    return (np.min([b.mins for b in brushes], axis=0),
            np.max([b.maxs for b in brushes], axis=0))


def _number(tree: Tree, start: int = 0) -> int:
    """Give every node and leaf a unique index (faces refer to nodes and leaves by it);
    returns the next free index."""
    i = start
    for node in iter_nodes(tree.head):
        node.index = i
        i += 1
    return i


def _seen_through(node) -> bool:
    """Whether vis looks through this side of a portal (a leaf, not solid, not sky)."""
    return not node.is_outside_node and node.contents not in (C.SOLID, C.SKY)


def _drop_portals(tree: Tree) -> None:
    """Let a tree's portals go once its faces are made. Nodes and portals point at each
    other, and the cyclic collector is off during a compile (a full collection would walk
    every live object: 0.6 s on e1m1): without the nodes' references, counting frees them."""
    for node in iter_nodes(tree.head):
        for p in node.portals:
            p.nodes = []   # the outside node's portals too
        node.portals = {}
    tree.nodes = []
    tree.node_rows = None


def _dismantle(tree: Tree) -> None:
    """Let a whole tree go (the first pass's): its portals, and the parent and children
    links that make every node part of a cycle."""
    nodes = list(iter_nodes(tree.head))
    _drop_portals(tree)
    for node in nodes:
        node.parent = None
        node.children = []
    tree.leaves = []


def _portal_file(tree: Tree, portals, leaf_number: dict[int, int],
                 visleafs: int) -> PortalFile:
    """The portal file: `portals` are (front node, back node, winding) between world
    leaves that vis can see through (`_seen_through`).

    When detail brushes split the tree, the leaves below the first detail split of a branch
    make one cluster, and the file is PRT2: vis then works on the clusters only, as the
    detail inside a room cannot hide one part of it from another for long."""
    clusters = _clusters(tree, leaf_number)
    use_clusters = clusters is not None and len(set(clusters.values())) < visleafs
    out = []
    for a, b, winding in portals:
        la = leaf_number.get(a.index)
        lb = leaf_number.get(b.index)
        if la is None or lb is None:
            continue
        if use_clusters:
            ca, cb = clusters[la - 1], clusters[lb - 1]
            if ca != cb:
                out.append((ca, cb, winding))
        else:
            out.append((la - 1, lb - 1, winding))
    out = _merge_portals(out, tree.planes)
    if not use_clusters:
        return PortalFile(num_leafs=visleafs, portals=out)
    leaf_clusters = [clusters[i] for i in range(visleafs)]
    return PortalFile(num_leafs=visleafs, portals=out,
                      num_clusters=max(leaf_clusters) + 1 if leaf_clusters else 0,
                      leaf_clusters=leaf_clusters)


def _merge_portals(portals: list, planes) -> list:
    """Join coplanar portals between the same two leaves (or clusters) where their union
    is convex: the same openings in fewer pieces, so vis follows fewer chains."""
    if not portals:
        return []
    groups: dict[tuple[int, int, int], int] = {}   # (leaf a, leaf b, plane) -> group
    group = np.empty(len(portals), np.int64)
    pnums = np.empty(len(portals), np.int64)
    for i, (a, b, w) in enumerate(portals):
        pnums[i] = planes.find(*winding_plane(w))
        group[i] = groups.setdefault((a, b, int(pnums[i])), len(groups))
    merged = merge_windings([w for _a, _b, w in portals], group, plane_normals(planes, pnums))
    return [(portals[m.pieces[0]][0], portals[m.pieces[0]][1], m.winding) for m in merged]


def _clusters(tree: Tree, leaf_number: dict[int, int]) -> dict[int, int] | None:
    """Vis leaf -> cluster, or None when no detail brush split the tree."""
    if not any(n.detail_split for n in iter_nodes(tree.head)):
        return None
    out: dict[int, int] = {}
    stack = [(tree.head, -1)]
    groups: dict[int, int] = {}  # id of the node that starts a cluster -> cluster number
    while stack:
        node, owner = stack.pop()
        if node.is_leaf:
            vis = leaf_number.get(node.index)
            if vis is None or node.contents in (C.SOLID,):
                continue
            key = owner if owner >= 0 else -1 - node.index
            if key not in groups:
                groups[key] = len(groups)
            out[vis - 1] = groups[key]
            continue
        if owner < 0 and node.detail_split:
            owner = node.index
        stack.append((node.children[1], owner))
        stack.append((node.children[0], owner))
    return out


def _entities_text(brushset: BrushSet, brush_entities: set[int]) -> str:
    """The entities lump; `brush_entities` are the entities that had brushes in the map."""
    model_of = {ei: mi for mi, ei in enumerate(brushset.model_entities) if mi > 0}
    ents = []
    for ei, ent in enumerate(brushset.entities):
        classname = ent.keys.get("classname", "")
        if ei > 0 and classname.lower() in WORLD_CLASSES:
            continue
        keys = dict(ent.keys)
        if ei in model_of:
            mi = model_of[ei]
            keys["model"] = f"*{mi}"
            origin = brushset.model_origins[mi]
            if np.any(origin != 0):
                keys["origin"] = " ".join(f"{v:g}" for v in origin)
        elif ei in brush_entities and ei > 0:
            continue
        ents.append(keys)
    return bspfile.unparse_entities(ents)


# command line ---------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("map", type=Path, help="the .map file to compile (the .map may be "
                        "left out)")
    parser.add_argument("output", type=Path, nargs="?", help="the .bsp to write "
                        "(default: beside the map)")
    add_options(parser)


def precheck(args: argparse.Namespace) -> None:
    """The map read as `compile_map` reads it, before the kernels are compiled for it (a bad
    map's error must not wait for the compile)."""
    read_map(args.map)


def run(args: argparse.Namespace, reporter: Reporter) -> int:
    result = compile_map(args.map, reporter=reporter, options=options_from(args))
    if hasattr(reporter, "summary"):
        reporter.summary(result.summary)
    reporter.info("wrote " + ", ".join(str(p) for p in (result.bsp_path, result.prt_path,
                                                         result.pts_path)
                                     if p is not None and p.exists()))
    return 0
