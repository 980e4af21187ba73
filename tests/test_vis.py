"""The vis stage: PVS by construction on small portal graphs, compression, the command,
conservativeness on real levels."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from stopping import StopAfter

from brushwork.errors import BrushworkError
from brushwork.formats.bspfile import Bsp, empty, read_bsp, write_bsp
from brushwork.formats.prtfile import PortalFile, read_prt, write_prt
from brushwork.geometry.bsputil import decompress_row
from brushwork.vis import compile as vis
from brushwork.vis.compile import compress_pvs, vis_bsp

CORPUS = Path(__file__).resolve().parents[1].parent / "shared" / "corpus"
S = 64.0


# ---------------------------------------------------------------------------------------
# levels made of 64-unit cells on a grid: each cell a leaf, a portal between neighbours
def _face(a: tuple[int, int], b: tuple[int, int]) -> np.ndarray:
    (ax, ay), (bx, by) = a, b
    if ax != bx:
        x = max(ax, bx) * S
        w = np.array([[x, ay * S, 0], [x, ay * S, S], [x, ay * S + S, S], [x, ay * S + S, 0]])
        toward_a = np.array([np.sign(ax - bx), 0, 0])
    else:
        y = max(ay, by) * S
        w = np.array([[ax * S, y, 0], [ax * S, y, S], [ax * S + S, y, S], [ax * S + S, y, 0]])
        toward_a = np.array([0, np.sign(ay - by), 0])
    # the winding's plane (normal cross(p0 - p1, p2 - p1)) faces leaf a
    if np.cross(w[0] - w[1], w[2] - w[1]) @ toward_a < 0:
        w = w[::-1].copy()
    return w.astype(np.float64)


def cell_level(tmp_path: Path, cells: list[tuple[int, int]], name: str = "cells") -> Path:
    """A minimal BSP (leaves and a world model) and its portal file."""
    index = {c: i for i, c in enumerate(cells)}
    portals = []
    for c in cells:
        for d in ((1, 0), (0, 1)):
            o = (c[0] + d[0], c[1] + d[1])
            if o in index:
                portals.append((index[c], index[o], _face(c, o)))
    n = len(cells)
    bsp = Bsp()
    bsp.entities = '{\n"classname" "worldspawn"\n}\n'
    bsp.models = empty("models", 1)
    bsp.models["visleafs"] = n
    bsp.leaves = empty("leaves", n + 1)
    bsp.leaves["contents"] = -1
    bsp.leaves["contents"][0] = -2
    bsp.leaves["visofs"] = -1
    # a chain of nodes, each with one leaf on its front (vis reads only the leaves, but a
    # level must hold a tree to be sound)
    bsp.planes = empty("planes", 1)
    bsp.planes[0] = ((1, 0, 0), 0, 0)
    bsp.nodes = empty("nodes", max(n - 1, 1))
    for i in range(len(bsp.nodes)):
        last = i == len(bsp.nodes) - 1
        bsp.nodes["children"][i] = (-(i + 2), -(i + 3) if last else i + 1)
    path = tmp_path / f"{name}.bsp"
    write_bsp(path, bsp)
    write_prt(path.with_suffix(".prt"), PortalFile(n, portals))
    return path


def pvs_of(path: Path) -> np.ndarray:
    bsp = read_bsp(path)
    n = int(bsp.models[0]["visleafs"])
    assert int(bsp.leaves["visofs"][0]) == -1
    return np.array([decompress_row(bsp.visibility, int(bsp.leaves["visofs"][i + 1]), n)
                     for i in range(n)])


L_CELLS = [(0, 0), (1, 0), (2, 0), (3, 0), (3, 1), (3, 2), (3, 3)]


def test_l_shaped_chain_ends_do_not_see_each_other(tmp_path):
    path = cell_level(tmp_path, L_CELLS)
    result = vis_bsp(path, threads=1)
    pvs = pvs_of(path)
    assert pvs.shape == (7, 7)
    assert not pvs[0, 6] and not pvs[6, 0]
    # exactly what straight lines reach: the first cell sees down the corridor and just
    # round the corner, not further
    assert pvs[0].tolist() == [True, True, True, True, True, False, False]
    assert pvs[6].tolist() == [False, False, True, True, True, True, True]
    assert (pvs == pvs.T).all()
    assert pvs.diagonal().all()
    assert result.average_full is not None and result.average_full < result.average_fast
    assert result.leafs == 7 and result.portals == 6


def test_straight_chain_all_see_each_other(tmp_path):
    path = cell_level(tmp_path, [(i, 0) for i in range(8)])
    vis_bsp(path, threads=1)
    assert pvs_of(path).all()


def test_fast_is_a_superset_of_full(tmp_path):
    cells = L_CELLS + [(4, 3), (5, 3), (5, 2), (5, 1), (5, 0), (4, 0)]  # a loop
    path = cell_level(tmp_path, cells)
    fast = vis_bsp(path, fast=True, threads=1)
    pvs_fast = pvs_of(path)
    full = vis_bsp(path, threads=1)
    pvs_full = pvs_of(path)
    assert (pvs_fast | pvs_full == pvs_fast).all()
    assert fast.average_full is None
    assert full.average_full <= full.average_fast
    # neighbours always see each other
    for i, j in ((0, 1), (6, 7), (12, 3)):
        assert pvs_full[i, j] and pvs_full[j, i]


def _sight_lines(cells: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Pairs of cells whose centres are joined by a segment that stays inside the level's
    cells, more than half a unit from any side with no cell beyond it."""
    inside = set(cells)
    pairs = []
    for i, a in enumerate(cells):
        for j, b in enumerate(cells):
            if i >= j:
                continue
            pa = (np.array(a) + 0.5) * S
            pb = (np.array(b) + 0.5) * S
            clear = True
            for t in np.linspace(0.0, 1.0, 801):
                x, y = pa + (pb - pa) * t
                near = {(int((x + dx) // S), int((y + dy) // S))
                        for dx in (-0.5, 0.5) for dy in (-0.5, 0.5)}
                if not near <= inside:
                    clear = False
                    break
            if clear:
                pairs.append((i, j))
    return pairs


def test_target_checks_and_narrowed_rows_keep_every_line_of_sight(tmp_path, monkeypatch):
    """Both only cut chains that can add nothing: the PVS with them is inside the PVS
    without them, and still holds every straight line between cell centres."""
    # a hall with pillars, a corridor round a bend and a side room: chains of many portals
    cells = ([(x, y) for x in range(7) for y in range(5) if (x, y) not in
              ((2, 1), (4, 1), (2, 3), (4, 3))]
             + [(7, 2), (8, 2), (9, 2), (9, 3), (9, 4), (9, 5), (8, 5), (7, 5), (7, 6)])
    path = cell_level(tmp_path, cells)
    monkeypatch.setattr(vis, "TARGET_RATIO", 0.0)
    monkeypatch.setattr(vis, "narrow", lambda g, portals, mightsee, *rest: mightsee[portals])
    vis_bsp(path, threads=1)
    plain = pvs_of(path)
    monkeypatch.undo()
    monkeypatch.setattr(vis, "TARGET_RATIO", 1e9)   # narrow every frame of every chain
    vis_bsp(path, threads=1)
    pruned = pvs_of(path)
    assert (pruned <= plain).all()
    lines = _sight_lines(cells)
    assert len(lines) > 100
    for i, j in lines:
        assert pruned[i, j] and pruned[j, i], (cells[i], cells[j])
    # the hall's far corner cannot see round the bend of the corridor
    far, end = cells.index((0, 0)), cells.index((7, 6))
    assert not pruned[far, end] and not plain[far, end]


def test_compression_round_trip_and_sharing():
    n = 700
    rng = np.random.default_rng(5)
    bits = rng.random((n, n)) < 0.05
    bits[10] = False
    bits[11] = bits[12]
    packed = np.packbits(bits, axis=1, bitorder="little")
    rows = np.zeros((n, (n + 63) // 64 * 8), np.uint8)
    rows[:, :packed.shape[1]] = packed
    lump, offsets = compress_pvs(rows.view(np.uint64), n)
    assert offsets[11] == offsets[12]
    for i in range(n):
        assert (decompress_row(lump, int(offsets[i]), n) == bits[i]).all()
    # a zero row is runs of at most 255 zero bytes: 88 bytes -> "0 88"
    assert lump[offsets[10]:offsets[10] + 2] == bytes([0, 88])
    assert len(lump) < rows.size


def test_zero_run_longer_than_255():
    n = 8 * 600
    rows = np.zeros((1, (n + 63) // 64), np.uint64)
    rows[0, -1] = np.uint64(1) << np.uint64(63)
    lump, _ = compress_pvs(rows, n)
    assert lump == bytes([0, 255, 0, 255, 0, 89, 0x80])
    row = decompress_row(lump, 0, n)
    assert row.sum() == 1 and row[n - 1]
    assert decompress_row(lump, -1, 5).all()  # no vis data: everything visible


def test_missing_or_mismatched_portal_file(tmp_path):
    path = cell_level(tmp_path, L_CELLS)
    path.with_suffix(".prt").unlink()
    with pytest.raises(BrushworkError, match="no such file"):
        vis_bsp(path)
    write_prt(path.with_suffix(".prt"), PortalFile(5, []))
    with pytest.raises(BrushworkError, match="5 leaves but the level has 7"):
        vis_bsp(path)


def test_pool_gives_the_same_answer(tmp_path, monkeypatch):
    cells = [(x, y) for x in range(6) for y in range(3) if not (x in (2, 3) and y == 1)]
    path = cell_level(tmp_path, cells)
    vis_bsp(path, threads=1)
    one = pvs_of(path)
    monkeypatch.setattr(vis, "POOL_MIN_PORTALS", 0)
    result = vis_bsp(path, threads=2)
    assert ("threads", "2") in result.summary.rows
    assert (pvs_of(path) == one).all()


def test_stopped_run_resumes(tmp_path, monkeypatch):
    from brushwork.errors import Cancelled

    cells = [(x, y) for x in range(5) for y in range(3)]
    path = cell_level(tmp_path, cells)
    vis_bsp(path, threads=1, resume=False)
    expected = pvs_of(path)
    with pytest.raises(Cancelled):
        vis_bsp(path, threads=1, reporter=StopAfter(10))
    state = vis.state_path(path)
    assert state.exists()
    result = vis_bsp(path, threads=1)
    assert result.resumed_portals >= 10
    assert not state.exists()
    assert (pvs_of(path) == expected).all()
    # --no-resume ignores (and removes) a state file
    with pytest.raises(Cancelled):
        vis_bsp(path, threads=1, reporter=StopAfter(5))
    assert vis_bsp(path, threads=1, resume=False).resumed_portals == 0


def test_command_line(tmp_path, capsys):
    from brushwork.cli import main

    path = cell_level(tmp_path, L_CELLS)
    assert main(["vis", str(path), "--threads", "1"]) == 0
    out = capsys.readouterr().out
    assert "visible leaves, full" in out and "compressed size" in out
    assert main(["vis", str(path), "--fast"]) == 0
    path.with_suffix(".prt").unlink()
    assert main(["vis", str(path)]) == 2
    assert "no such file" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------
# levels compiled by the bsp stage
DATA = Path(__file__).resolve().parent / "data"


def _compiled(tmp_path: Path, name: str) -> Path:
    from brushwork.bsp.compile import compile_map

    src = tmp_path / f"{name}.map"
    src.write_text((DATA / f"{name}.map").read_text())
    result = compile_map(src)
    assert not result.leaked and result.prt_path is not None
    return result.bsp_path


def _leaf_pvs(bsp: Bsp) -> np.ndarray:
    n = int(bsp.models[0]["visleafs"])
    return np.array([decompress_row(bsp.visibility, int(bsp.leaves["visofs"][i + 1]), n)
                     for i in range(n)])


@pytest.mark.parametrize("fast", [False, True])
def test_rooms_at_the_ends_of_a_straight_corridor_see_each_other(tmp_path, fast):
    from brushwork.geometry.bsputil import point_leaf

    path = _compiled(tmp_path, "vis_straight")
    vis_bsp(path, fast=fast, threads=1)
    bsp = read_bsp(path)
    a, b = point_leaf(bsp, (128, 128, 64)), point_leaf(bsp, (896, 128, 64))
    pvs = _leaf_pvs(bsp)
    assert pvs[a - 1, b - 1] and pvs[b - 1, a - 1]


def test_rooms_at_the_ends_of_an_l_shaped_corridor_do_not(tmp_path):
    from brushwork.geometry.bsputil import point_leaf

    path = _compiled(tmp_path, "vis_lshape")
    result = vis_bsp(path, threads=1)
    bsp = read_bsp(path)
    a, b = point_leaf(bsp, (128, 128, 64)), point_leaf(bsp, (896, 896, 64))
    corner = point_leaf(bsp, (864, 128, 64))
    pvs = _leaf_pvs(bsp)
    assert not pvs[a - 1, b - 1] and not pvs[b - 1, a - 1]
    # each room sees the bend of the corridor
    assert pvs[a - 1, corner - 1] and pvs[b - 1, corner - 1]
    assert result.average_full < result.average_fast


# ---------------------------------------------------------------------------------------
# real levels: conservative (lines of sight are always in the PVS) and readable elsewhere
def _segments_check(bsp: Bsp, pvs: np.ndarray, tries: int, seed: int) -> tuple[int, int, list]:
    """Random segments between points in empty leaves; those that touch no solid leaf must
    join leaves that see each other. Returns (tried, kept, misses)."""
    from brushwork.geometry.bsputil import point_leaf, segment_leaves

    rng = np.random.default_rng(seed)
    n = int(bsp.models[0]["visleafs"])
    lo = bsp.models[0]["mins"].astype(np.float64)
    hi = bsp.models[0]["maxs"].astype(np.float64)
    contents = bsp.leaves["contents"]

    def empty_point(p):
        leaf = point_leaf(bsp, p)
        return leaf if 1 <= leaf <= n and contents[leaf] == -1 else None

    tried = kept = 0
    misses = []
    while tried < tries:
        a = lo + rng.random(3) * (hi - lo)
        la = empty_point(a)
        if la is None:
            continue
        if tried % 2:   # far ends anywhere, or near ones in some direction
            b = lo + rng.random(3) * (hi - lo)
        else:
            d = rng.normal(size=3)
            b = a + d / np.linalg.norm(d) * rng.random() * 1500
        lb = empty_point(b)
        if lb is None:
            continue
        tried += 1
        crossed = segment_leaves(bsp, a, b)
        if any(leaf == 0 or contents[leaf] == -2 for leaf in crossed):
            continue
        kept += 1
        if not (pvs[la - 1, lb - 1] and pvs[lb - 1, la - 1]):
            misses.append((la, lb, a.tolist(), b.tolist()))
    return tried, kept, misses


@pytest.mark.parametrize("name,tries", [("d3_house", 1500), ("d4_office", 1500),
                                        ("d6_e1m1", 2500)])
def test_lines_of_sight_are_in_the_pvs(name, tries, compiled_corpus, tmp_path):
    import shutil

    result = compiled_corpus(name)
    path = tmp_path / f"{name}.bsp"
    shutil.copy(result.bsp_path, path)
    shutil.copy(result.prt_path, path.with_suffix(".prt"))
    vis_result = vis_bsp(path)
    bsp = read_bsp(path)
    pvs = _leaf_pvs(bsp)
    tried, kept, misses = _segments_check(bsp, pvs, tries, seed=3)
    print(f"{name}: {tried} segments tried, {kept} kept (touching no solid leaf), "
          f"{len(misses)} not in the PVS; full vis sees {vis_result.average_full:.1f} of "
          f"{vis_result.leafs} leaves, fast {vis_result.average_fast:.1f}")
    assert kept >= tries // 10
    assert misses == []
    assert vis_result.average_full < vis_result.average_fast
    if name == "d6_e1m1":
        assert vis_result.average_full <= 0.15 * vis_result.leafs


def _independent_rows(vis: bytes, offset: int, rowbytes: int) -> bytes:
    """Quake's decompression, written out plainly: a zero byte is followed by a count."""
    out = bytearray()
    i = offset
    while len(out) < rowbytes:
        b = vis[i]
        i += 1
        if b:
            out.append(b)
        else:
            out += bytes(vis[i])
            i += 1
    return bytes(out)


def test_independent_reader_decodes_one_row_per_leaf(compiled_corpus, tmp_path):
    import shutil

    vgio_bsp = pytest.importorskip("vgio.quake.bsp")
    result = compiled_corpus("d4_office")
    path = tmp_path / "d4_office.bsp"
    shutil.copy(result.bsp_path, path)
    shutil.copy(result.prt_path, path.with_suffix(".prt"))
    vis_bsp(path, fast=True)
    ours = read_bsp(path)
    n = int(ours.models[0]["visleafs"])
    with vgio_bsp.Bsp.open(str(path)) as b:
        assert len(b.leafs) == len(ours.leaves)
        vis = bytes(b.visibilities)
        assert vis == ours.visibility
        offsets = [leaf.visibilitiy_offset for leaf in b.leafs]
    assert offsets[0] == -1
    rowbytes = (n + 7) // 8
    for i in range(1, n + 1):
        assert 0 <= offsets[i] < len(vis)
        row = _independent_rows(vis, offsets[i], rowbytes)
        assert len(row) == rowbytes
        assert row[(i - 1) >> 3] & (1 << ((i - 1) & 7))   # it sees itself
        assert row[-1] >> ((n - 1) % 8 + 1) == 0          # no bits past the last leaf


def test_clusters_expand_to_their_leaves(tmp_path):
    """PRT2: vis runs on clusters; each leaf sees every leaf of every cluster its own sees."""
    cells = L_CELLS
    path = cell_level(tmp_path, cells)
    prt1 = read_prt(path.with_suffix(".prt"))
    # two leaves per cell: the portal file names cells (clusters), the BSP has 14 leaves
    leaf_clusters = [i // 2 for i in range(2 * len(cells))]
    prt2 = PortalFile(2 * len(cells), prt1.portals, num_clusters=len(cells),
                      leaf_clusters=leaf_clusters)
    bsp = read_bsp(path)
    bsp.models["visleafs"] = 2 * len(cells)
    bsp.leaves = empty("leaves", 2 * len(cells) + 1)
    bsp.leaves["contents"] = -1
    write_bsp(path, bsp)
    write_prt(path.with_suffix(".prt"), prt2)
    result = vis_bsp(path, threads=1)
    pvs = pvs_of(path)
    assert pvs.shape == (14, 14)
    assert ("clusters", "7") in result.summary.rows
    cluster_pvs = np.array([[True, True, True, True, True, False, False]])
    expected_first = np.repeat(cluster_pvs, 2, axis=1)[0]
    assert pvs[0].tolist() == expected_first.tolist()
    assert pvs[1].tolist() == expected_first.tolist()
    assert not pvs[0, 13] and pvs[13, 13]


def test_pool_from_a_worker_thread(tmp_path, monkeypatch):
    """As the window runs it: the pool is spawned, not forked, from a second thread."""
    import threading

    cells = [(x, y) for x in range(5) for y in range(2)]
    path = cell_level(tmp_path, cells)
    vis_bsp(path, threads=1)
    expected = pvs_of(path)
    monkeypatch.setattr(vis, "POOL_MIN_PORTALS", 0)
    out: dict = {}

    def work():
        out["method"] = vis._start_method()
        try:
            out["result"] = vis_bsp(path, threads=2)
        except Exception as exc:  # noqa: BLE001 - reported by the test below
            out["error"] = exc

    t = threading.Thread(target=work)
    t.start()
    t.join(120)
    assert "error" not in out, out.get("error")
    assert out["method"] == "spawn"
    assert ("threads", "2") in out["result"].summary.rows
    assert (pvs_of(path) == expected).all()


def _box_brush(lo, hi, texture: str) -> str:
    """A .map brush: the axis-aligned box lo..hi with one texture."""
    tangents = {(0, 1): ((0, 1, 0), (0, 0, 1)), (0, -1): ((0, 0, 1), (0, 1, 0)),
                (1, 1): ((0, 0, 1), (1, 0, 0)), (1, -1): ((1, 0, 0), (0, 0, 1)),
                (2, 1): ((1, 0, 0), (0, 1, 0)), (2, -1): ((0, 1, 0), (1, 0, 0))}
    lines = ["{"]
    for (_axis, sign), (u, v) in tangents.items():
        p2 = list(lo if sign < 0 else hi)
        p1 = [p2[k] + 64 * u[k] for k in range(3)]
        p3 = [p2[k] + 64 * v[k] for k in range(3)]
        pts = " ".join("( " + " ".join(f"{c:g}" for c in p) + " )" for p in (p1, p2, p3))
        lines.append(f"{pts} {texture} 0 0 0 1 1")
    lines.append("}")
    return "\n".join(lines)


def test_ambient_sound_beside_water_and_not_out_of_sight(tmp_path):
    """A pool in one room of the L-shaped level: leaves that see it sound of water, the room
    round the corner does not; -noambient and worldspawn _noambient silence every leaf."""
    from brushwork.bsp.compile import compile_map
    from brushwork.geometry.bsputil import point_leaf
    from brushwork.vis.ambient import SKY, WATER

    text = (DATA / "vis_lshape.map").read_text()
    pool = "{\n\"classname\" \"func_group\"\n" + \
        _box_brush((32, 32, 0), (224, 224, 24), "*water1") + "\n}\n"
    src = tmp_path / "pool.map"
    src.write_text(text + "\n" + pool)
    bsp_path = compile_map(src).bsp_path
    vis_bsp(bsp_path, threads=1)
    bsp = read_bsp(bsp_path)
    amb = bsp.leaves["ambient"]
    beside, far = point_leaf(bsp, (128, 128, 64)), point_leaf(bsp, (896, 896, 64))
    under = point_leaf(bsp, (128, 128, 10))
    assert bsp.leaves["contents"][under] == -3          # the pool is water
    assert amb[beside, WATER] == 255 and amb[under, WATER] == 255
    assert amb[far, WATER] == 0
    assert (amb[:, SKY] == 0).all()                     # no sky in this level
    vis_bsp(bsp_path, threads=1, ambient_off=frozenset({"water", "sky", "slime", "lava"}))
    assert (read_bsp(bsp_path).leaves["ambient"] == 0).all()
    src.write_text(text.replace('"classname" "worldspawn"',
                                '"classname" "worldspawn"\n"_noambient" "1"', 1) + pool)
    bsp_path = compile_map(src).bsp_path
    vis_bsp(bsp_path, threads=1)
    assert (read_bsp(bsp_path).leaves["ambient"] == 0).all()
