"""Sampled lines of sight against one or more PVS of the same level.

    python bench/check_sight.py LEVEL.bsp [OTHER.bsp ...] [--segments 20000] [--pairs 3000]

A PVS is conservative when every line of sight is in it: if a segment between a point of
leaf a and a point of leaf b runs through empty space only, a must see b and b must see a.
Each .bsp given must be the same level (same tree, same leaves; e.g. ours and the C++ tool's
vis of one .bsp/.prt); the first file's tree is traced.

Two samplers:
- `--segments`: random segments between points in empty leaves (far ends anywhere in the
  level, or near ones in a random direction), as tests/test_vis.py does on small levels;
- `--pairs`: leaf pairs that one PVS marks visible and another does not (in either order
  of the files), each tried with `--tries` random segments between random points of the
  two leaves. A clear segment there means the PVS without the pair misses a line of sight.

A segment is clear when no part of it within 0.01 units touches a solid or sky leaf (the bsp
stage writes no portals into sky). Water, slime and lava count as open.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from bench_compare import pvs_rows  # noqa: E402

from brushwork.formats.bspfile import read_bsp  # noqa: E402
from brushwork.geometry.bsputil import leaf_at, tree_arrays  # noqa: E402

EPS = 0.01
SOLID = -2
SKY = -6


@njit(cache=True)
def segment_clear(tree, head, ax, ay, az, bx, by, bz, eps):
    """True when the segment touches no solid leaf (leaf 0 or CONTENTS_SOLID)."""
    node_plane, node_children, pnormal, pdist, contents = tree
    stack_node = np.empty(512, np.int64)
    stack_seg = np.empty((512, 6))
    top = 0
    stack_node[0] = head
    stack_seg[0, 0] = ax
    stack_seg[0, 1] = ay
    stack_seg[0, 2] = az
    stack_seg[0, 3] = bx
    stack_seg[0, 4] = by
    stack_seg[0, 5] = bz
    top = 1
    while top > 0:
        top -= 1
        node = stack_node[top]
        x0, y0, z0 = stack_seg[top, 0], stack_seg[top, 1], stack_seg[top, 2]
        x1, y1, z1 = stack_seg[top, 3], stack_seg[top, 4], stack_seg[top, 5]
        if node < 0:
            leaf = -node - 1
            if leaf == 0 or contents[leaf] == SOLID or contents[leaf] == SKY:
                return False
            continue
        if top + 2 >= 512:
            return False   # too deep to tell: not counted as clear
        p = node_plane[node]
        nx, ny, nz, d = pnormal[p, 0], pnormal[p, 1], pnormal[p, 2], pdist[p]
        da = x0 * nx + y0 * ny + z0 * nz - d
        db = x1 * nx + y1 * ny + z1 * nz - d
        front = node_children[node, 0]
        back = node_children[node, 1]
        if da >= eps and db >= eps:
            stack_node[top] = front
            top += 1
            continue
        if da < -eps and db < -eps:
            stack_node[top] = back
            top += 1
            continue
        if abs(da - db) < 1e-12:
            for child in (front, back):
                stack_node[top] = child
                stack_seg[top, 0] = x0
                stack_seg[top, 1] = y0
                stack_seg[top, 2] = z0
                stack_seg[top, 3] = x1
                stack_seg[top, 4] = y1
                stack_seg[top, 5] = z1
                top += 1
            continue
        t_minus = (da + eps) / (da - db)
        t_plus = (da - eps) / (da - db)
        for side in range(2):
            if da > db:
                lo, hi = (0.0, t_minus) if side == 0 else (t_plus, 1.0)
            else:
                lo, hi = (t_minus, 1.0) if side == 0 else (0.0, t_plus)
            lo = max(lo, 0.0)
            hi = min(hi, 1.0)
            if lo > hi:
                continue
            stack_node[top] = front if side == 0 else back
            stack_seg[top, 0] = x0 + (x1 - x0) * lo
            stack_seg[top, 1] = y0 + (y1 - y0) * lo
            stack_seg[top, 2] = z0 + (z1 - z0) * lo
            stack_seg[top, 3] = x0 + (x1 - x0) * hi
            stack_seg[top, 4] = y0 + (y1 - y0) * hi
            stack_seg[top, 5] = z0 + (z1 - z0) * hi
            top += 1
    return True


@njit(cache=True)
def _point_in(tree, head, leaf, lo, hi, tries):
    """A random point of `leaf` inside its box (lo, hi), or NaNs after `tries` misses."""
    out = np.full(3, np.nan)
    for _ in range(tries):
        x = lo[0] + np.random.random() * (hi[0] - lo[0])
        y = lo[1] + np.random.random() * (hi[1] - lo[1])
        z = lo[2] + np.random.random() * (hi[2] - lo[2])
        if leaf_at(tree, head, x, y, z) == leaf:
            out[0] = x
            out[1] = y
            out[2] = z
            return out
    return out


@njit(cache=True)
def _seed(s):
    np.random.seed(s)


@njit(cache=True)
def pair_lines(tree, head, pairs, mins, maxs, tries, found):
    """For each (a, b) leaf pair: is there a clear segment between random points of the two
    leaves? `found[i]` = 1 when one of `tries` segments was clear."""
    for i in range(pairs.shape[0]):
        a, b = pairs[i, 0], pairs[i, 1]
        for _ in range(tries):
            pa = _point_in(tree, head, a, mins[a], maxs[a], 64)
            pb = _point_in(tree, head, b, mins[b], maxs[b], 64)
            if np.isnan(pa[0]) or np.isnan(pb[0]):
                break
            if segment_clear(tree, head, pa[0], pa[1], pa[2], pb[0], pb[1], pb[2], EPS):
                found[i] = 1
                break


def _visible(rows: np.ndarray, a: int, b: int) -> bool:
    """Does vis leaf a see vis leaf b (0-based)?"""
    return bool((rows[a, b >> 3] >> (b & 7)) & 1)


def random_segments(bsp, tree, head, rows_list, count: int, rng) -> tuple[int, list[int]]:
    lo = bsp.models[0]["mins"].astype(np.float64)
    hi = bsp.models[0]["maxs"].astype(np.float64)
    n = int(bsp.models[0]["visleafs"])
    contents = bsp.leaves["contents"]

    def empty_leaf(p):
        leaf = int(leaf_at(tree, head, float(p[0]), float(p[1]), float(p[2])))
        return leaf if 1 <= leaf <= n and contents[leaf] not in (SOLID, SKY) else None

    kept = 0
    tried = 0
    misses = [0] * len(rows_list)
    while tried < count:
        a = lo + rng.random(3) * (hi - lo)
        la = empty_leaf(a)
        if la is None:
            continue
        if tried % 2:
            b = lo + rng.random(3) * (hi - lo)
        else:
            d = rng.normal(size=3)
            b = a + d / np.linalg.norm(d) * rng.random() * 1500
        lb = empty_leaf(b)
        if lb is None:
            continue
        tried += 1
        if not segment_clear(tree, head, *a, *b, EPS):
            continue
        kept += 1
        for k, rows in enumerate(rows_list):
            if not (_visible(rows, la - 1, lb - 1) and _visible(rows, lb - 1, la - 1)):
                misses[k] += 1
    return kept, misses


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("bsp", type=Path, nargs="+", help="vised .bsp files of one level")
    ap.add_argument("--segments", type=int, default=20000)
    ap.add_argument("--pairs", type=int, default=3000,
                    help="pairs sampled from each 'one PVS sees, another not' set")
    ap.add_argument("--tries", type=int, default=200, help="segments tried per pair")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()

    bsp = read_bsp(args.bsp[0])
    tree = tree_arrays(bsp)
    head = int(bsp.models[0]["headnode"][0])
    rows_list = [pvs_rows(p) for p in args.bsp]
    if any(r.shape != rows_list[0].shape for r in rows_list):
        print("error: the files are not the same level", file=sys.stderr)
        return 2
    n = rows_list[0].shape[0]
    rng = np.random.default_rng(args.seed)
    _seed(args.seed)

    t0 = time.perf_counter()
    kept, misses = random_segments(bsp, tree, head, rows_list, args.segments, rng)
    print(f"random segments: {args.segments} between empty points, {kept} clear "
          f"({time.perf_counter() - t0:.1f} s)")
    for path, m in zip(args.bsp, misses):
        print(f"  {path}: {m} clear segments join leaves its PVS keeps apart")

    mins = np.ascontiguousarray(bsp.leaves["mins"], np.float64)
    maxs = np.ascontiguousarray(bsp.leaves["maxs"], np.float64)
    for i, ri in enumerate(rows_list):
        for j, rj in enumerate(rows_list):
            if i == j or args.pairs <= 0:
                continue
            only = np.unpackbits(ri & ~rj, axis=1, bitorder="little")[:, :n]
            a, b = np.nonzero(only)
            total = len(a)
            if total == 0:
                print(f"pairs {args.bsp[i]} sees and {args.bsp[j]} not: none")
                continue
            pick = rng.choice(total, size=min(args.pairs, total), replace=False)
            pairs = np.stack([a[pick] + 1, b[pick] + 1], axis=1).astype(np.int64)
            found = np.zeros(len(pairs), np.uint8)
            t0 = time.perf_counter()
            pair_lines(tree, head, pairs, mins, maxs, args.tries, found)
            print(f"pairs {args.bsp[i]} sees and {args.bsp[j]} not: {total:,}; of "
                  f"{len(pairs)} sampled, {int(found.sum())} have a clear segment in "
                  f"{args.tries} tries ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
