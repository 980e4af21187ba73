"""Compare brushwork's lightmaps with the reference compiler's, luxel by luxel.

    python bench/compare_light.py OURS.bsp REF.bsp [--faces N]
    python bench/compare_light.py --corpus [--levels d3_house ...] [--workdir DIR]
                                  [--runs direct bounce own] [--no-phong]
                                  [-- EXTRA LIGHT OPTIONS]

With two files: the table for that pair (the same compiled faces lit by two tools), and the
N faces that differ most. With --corpus: each level's `NAME.unlit.bsp` of the reference
files (ericw-tools' qbsp and vis output) is lit by brushwork and compared with the
reference's own lighting of it:

- direct: `brushwork light --bounce 0` against `NAME.bsp` (reference `light -lit`);
- bounce: `brushwork light --bounce 1` against `NAME.bounce.bsp` (`light -lit -bounce`);
- own: brushwork with the level's own worldspawn keys against `NAME.bsp` (levels whose
  worldspawn asks for `_bounce` or `_dirt`, which the reference honours without options).

The reference's qbsp wrote which faces light smooths (`_phong`) into `NAME.texinfo.json`
beside its output, which the corpus does not keep; it is rebuilt from `NAME.map`: the
texinfos of the faces that lie on a side of a brush whose entity asks for smoothing
(`--no-phong` leaves it out, so that smoothing is off on the world's faces).

Scores are over style-0 luxels of the faces both lit (values 0-255 of the 8-bit lump).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

import numpy as np

from brushwork.bsp.brushes import entity_phong, load_brushes
from brushwork.formats.bspfile import Bsp, read_bsp
from brushwork.formats.mapfile import read_map
from brushwork.formats.texinfoflags import NO_PHONG, Phong, write_flags
from brushwork.light.compare import HEADERS, compare_lightmaps
from brushwork.progress import Reporter

REF = ROOT.parent / "shared" / "corpus" / "reference_bsp" / "ericw"
LEVELS = ["d3_house", "d4_office", "d5_start", "d6_e1m1", "d7_lq_e0m1"]


def table(rows: list[list[str]]) -> str:
    head = ["level", "light", *HEADERS, "faces only ours/ref"]
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    line = "| " + " | ".join(h.ljust(w) for h, w in zip(head, widths)) + " |"
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    body = ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in rows]
    return "\n".join([line, sep, *body])


def pair(ours: Path, ref: Path, nfaces: int) -> None:
    cmp = compare_lightmaps(read_bsp(ours), read_bsp(ref), worst=nfaces)
    print(table([[ours.stem, "-", *cmp.row(), f"{cmp.faces_only_ours}/{cmp.faces_only_ref}"]]))
    print(f"\n{cmp.luxels} luxels over {cmp.faces_both} faces; faces that differ most:")
    print("face  luxels  mean ours  mean ref  mean |diff|")
    for d in cmp.worst:
        print(f"{d.face:5d} {d.luxels:7d} {d.mean_ours:10.1f} {d.mean_ref:9.1f} "
              f"{d.mean_abs:11.1f}")


def reference_flags(map_path: Path, bsp: Bsp) -> list[Phong]:
    """Each texinfo's smoothing, from the brushes of the .map its faces lie on (a texinfo
    takes what most of its faces' brushes ask)."""
    flags = [NO_PHONG] * len(bsp.texinfo)
    if not map_path.is_file():
        return flags
    mapfile = read_map(map_path)
    quiet = Reporter()
    brushes = load_brushes(mapfile, None, quiet)
    world = mapfile.entities[0].keys
    normals, points, phong = [], [], []
    for model in brushes.models:
        for b in model:
            p = entity_phong(mapfile.entities[b.entity].keys, world, str(map_path), quiet)
            if not p:
                continue
            for side in b.sides:
                normals.append(brushes.planes.normal(side.planenum))
                points.append(side.winding)
                phong.append(p)
    if not phong:
        return flags
    normals = np.array(normals)
    origins = np.array([w[0] for w in points])
    votes: dict[int, dict[Phong, int]] = {}
    for f in range(len(bsp.faces)):
        face = bsp.faces[f]
        pts = bsp.face_vertices(f)
        c = pts.mean(axis=0)
        pl = bsp.planes[face["planenum"]]
        n = pl["normal"].astype(float) * (-1 if face["side"] else 1)
        got = NO_PHONG
        near = np.flatnonzero((normals @ n > 0.999)
                              & (np.abs(((c - origins) * normals).sum(axis=1)) < 0.1))
        for k in near:
            w = points[k]
            e = np.roll(w, -1, axis=0) - w
            cross = np.cross(e, c - w) @ normals[k] / np.maximum(np.linalg.norm(e, axis=1),
                                                                  1e-9)
            if (cross >= -0.1).all() or (cross <= 0.1).all():
                got = phong[k]
                break
        tally = votes.setdefault(int(face["texinfo"]), {})
        tally[got] = tally.get(got, 0) + 1
    for ti, tally in votes.items():
        flags[ti] = max(tally.items(), key=lambda kv: kv[1])[0]
    return flags


def light(unlit: Path, out: Path, options: list[str], flags: list[Phong]) -> float:
    shutil.copy(unlit, out)
    out.chmod(0o644)
    write_flags(out, flags)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "brushwork", "light", str(out), "--quiet",
                           *options], capture_output=True, text=True, check=False,
                          env={**__import__("os").environ, "PYTHONPATH": str(ROOT / "src")})
    if proc.returncode != 0:
        raise SystemExit(f"brushwork light {out} failed:\n{proc.stderr[-2000:]}")
    return time.perf_counter() - t0


def corpus(levels: list[str], runs: list[str], work: Path, extra: list[str],
           phong: bool) -> None:
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for level in levels:
        unlit = REF / f"{level}.unlit.bsp"
        if not unlit.is_file():
            print(f"{level}: no reference files, skipped")
            continue
        bsp = read_bsp(unlit)
        world = bsp.entity_list()[0]
        flags = reference_flags(REF.parents[1] / f"{level}.map", bsp) if phong else \
            [NO_PHONG] * len(bsp.texinfo)
        if any(flags):
            print(f"{level}: {sum(1 for p in flags if p)} texinfos smoothed", flush=True)
        for run in runs:
            if run == "own" and not ({"_bounce", "_dirt"} & set(world)):
                continue
            opts = {"direct": ["--bounce", "0"], "bounce": ["--bounce", "1"], "own": []}[run]
            ref = REF / (f"{level}.bounce.bsp" if run == "bounce" else f"{level}.bsp")
            out = work / f"{level}.{run}.bsp"
            secs = light(unlit, out, opts + extra, flags)
            cmp = compare_lightmaps(read_bsp(out), read_bsp(ref))
            rows.append([level, run, *cmp.row(),
                         f"{cmp.faces_only_ours}/{cmp.faces_only_ref}"])
            print(f"{level} {run}: {secs:.1f} s", flush=True)
    print(table(rows))


def main() -> None:
    argv = sys.argv[1:]
    extra: list[str] = []
    if "--" in argv:
        extra = argv[argv.index("--") + 1:]
        argv = argv[:argv.index("--")]
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path, metavar="OURS.bsp REF.bsp")
    ap.add_argument("--faces", type=int, default=15)
    ap.add_argument("--corpus", action="store_true")
    ap.add_argument("--levels", nargs="+", default=LEVELS)
    ap.add_argument("--runs", nargs="+", default=["direct", "bounce", "own"],
                    choices=["direct", "bounce", "own"])
    ap.add_argument("--no-phong", action="store_true",
                    help="no NAME.texinfo.json beside the reference's files")
    ap.add_argument("--workdir", type=Path,
                    default=Path(tempfile.gettempdir()) / "brushwork-compare")
    args = ap.parse_args(argv)
    if args.corpus:
        corpus(args.levels, args.runs, args.workdir, extra, not args.no_phong)
    elif len(args.files) == 2:
        pair(args.files[0], args.files[1], args.faces)
    else:
        ap.error("give OURS.bsp REF.bsp, or --corpus")


if __name__ == "__main__":
    main()
