"""Compare brushwork's stages with the C++ tools (or any second command) on one level.

    python bench/bench_compare.py LEVEL.map [--ref-bin DIR] [--runs 3] [--stages bsp vis light]
    python bench/bench_compare.py LEVEL.map --ours "brushwork" --ref "/opt/ericw/bin/"

Each stage is run as a whole command in a fresh process, as a user runs it (start-up,
imports, kernel loading and file parsing count), alternating ours and the reference, in a
scratch copy of the level. Printed per stage: the median wall time, the median CPU time
(user + sys of the command and its children: the fair figure on a busy machine), the peak
resident memory, and the ratio ours / reference. `light` is timed twice: direct light only
(`-bounce 0` for both: a worldspawn `_bounce` would otherwise make the reference bounce) and
with one bounce (`-bounce 1`).

Without --ref-bin only our figures are printed. The reference's tools are looked up in DIR
as `qbsp`, `vis` and `light` (ericw-tools' names). vis and light of both sides run on our
own .bsp/.prt so that both do the same work, and light runs on the vised .bsp (our vis,
run once untimed), as a level is lit after vis. `--ref-input` makes the reference's vis
and light run on its own qbsp and vis output. After `vis`, both PVS are decoded and
compared leaf by leaf: the mean visible leaves per leaf of each, and the (leaf, leaf) pairs
only one side marks visible (on the same .prt, a pair only the reference sees is one our
vis wrongly culls).
`--no-warmup` skips the untimed first run, which repeats the whole first stage (on a large
level that is a full vis) to fill numba's cache; use it when the cache is already warm.

Peak memory ("MB") is the largest single process's peak RSS (getrusage of the children:
Linux gives the largest descendant's, not a sum). Our bsp stage is two processes (the hull
worker beside the main one) where the reference is one process with threads, so
`--tree-memory` adds "tree MB": the peak over time of the PSS summed over the command's
whole process tree (shared pages split between the processes), sampled every 20 ms.
"""

from __future__ import annotations

import argparse
import os
import resource
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CORPUS = ROOT.parent / "shared" / "corpus"


@dataclass
class Run:
    wall: float
    cpu: float
    rss_mb: float
    code: int
    tree_mb: float = 0.0


# The parent a command runs under: it prints the largest descendant's peak RSS (PEAK, kB)
# and, with an argument "tree", the peak of the PSS summed over the process tree (TREE, kB).
WRAPPER = r"""
import os, resource, subprocess, sys, threading, time
tree = sys.argv[1] == "tree"
p = subprocess.Popen(sys.argv[2:])
peak = 0
def below(pid):
    found, todo = [], [pid]
    while todo:
        q = todo.pop()
        found.append(q)
        try:
            for t in os.listdir(f"/proc/{q}/task"):
                with open(f"/proc/{q}/task/{t}/children") as f:
                    todo += [int(c) for c in f.read().split()]
        except OSError:
            pass
    return found
def pss(pid):
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0
def watch():
    global peak
    while p.poll() is None:
        peak = max(peak, sum(pss(q) for q in below(p.pid)))
        time.sleep(0.02)
if tree:
    th = threading.Thread(target=watch, daemon=True)
    th.start()
r = p.wait()
if tree:
    th.join()
    sys.stderr.write("TREE %d\n" % peak)
sys.stderr.write("PEAK %d\n" % resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
sys.exit(r)
"""


def peak_wrapper(cmd: list[str], tree: bool = False) -> list[str]:
    """`cmd` run under a small Python parent that prints its peak memory (see WRAPPER)."""
    return [sys.executable, "-c", WRAPPER, "tree" if tree else "-", *cmd]


def measure(cmd: list[str], cwd: Path, env: dict, tree: bool = False) -> Run:
    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run(peak_wrapper(cmd, tree), cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True, check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    peak = tree_peak = 0.0
    for line in proc.stderr.splitlines():
        if line.startswith("PEAK "):
            peak = int(line.split()[1]) / 1024.0
        elif line.startswith("TREE "):
            tree_peak = int(line.split()[1]) / 1024.0
    if proc.returncode != 0:
        tail = [ln for ln in proc.stderr.splitlines()
                if not ln.startswith(("PEAK ", "TREE "))][-1:]
        print(f"  {shlex.join(cmd)}: exit {proc.returncode}: {tail}", file=sys.stderr)
    return Run(wall, cpu, peak, proc.returncode, tree_peak)


def pvs_rows(bsp_path: Path) -> np.ndarray:
    """Every vis leaf's PVS row, packed (bit j of a row: vis leaf j, BSP leaf j + 1); a leaf
    without a row sees everything, as engines take it."""
    from brushwork.formats.bspfile import read_bsp
    from brushwork.geometry.bsputil import decode_row, row_bytes

    bsp = read_bsp(bsp_path)
    visleafs = int(bsp.models[0]["visleafs"])
    rows = np.zeros((visleafs, row_bytes(visleafs)), np.uint8)
    data = np.frombuffer(bsp.visibility, np.uint8)
    offsets = bsp.leaves["visofs"]
    for j in range(visleafs):
        if decode_row(data, int(offsets[j + 1]), rows[j]) < 0:
            rows[j] = 0xFF
    tail = visleafs % 8
    if tail:
        rows[:, -1] &= (1 << tail) - 1
    return rows


def bits(packed: np.ndarray) -> int:
    return int(sum(np.unpackbits(packed[i:i + 512]).sum() for i in range(0, len(packed), 512)))


def compare_pvs(ours: Path, ref: Path) -> str:
    a, b = pvs_rows(ours), pvs_rows(ref)
    if a.shape != b.shape:
        return f"PVS: not comparable ({a.shape[0]} vis leaves ours, {b.shape[0]} the reference's)"
    n = a.shape[0]
    same = int(np.all(a == b, axis=1).sum())
    return (f"PVS of {n} vis leaves: mean visible ours {bits(a) / n:.1f}, reference "
            f"{bits(b) / n:.1f}; rows identical {same}; pairs only the reference sees "
            f"{bits(b & ~a)}, only ours {bits(a & ~b)}")


def copy_outputs(src: Path, dst: Path, name: str) -> None:
    """The reference's side gets our stage's output as its input (both do the same work)."""
    for ext in (".bsp", ".prt"):
        if (src / f"{name}{ext}").exists():
            shutil.copy(src / f"{name}{ext}", dst / f"{name}{ext}")


def snapshot(dirs: tuple[Path, ...], name: str) -> dict[Path, bytes]:
    return {p: p.read_bytes() for d in dirs for ext in (".bsp", ".prt")
            if (p := d / f"{name}{ext}").exists()}


def stage_commands(ours: list[str], ref_bin: Path | None, level: str, wadpath: list[Path],
                   threads: int) -> dict[str, tuple[list[str], list[str] | None]]:
    """stage -> (our command, the reference's command or None)."""
    wad_ours = [a for w in wadpath for a in ("--wadpath", str(w))]
    wad_ref = [a for w in wadpath for a in ("-wadpath", str(w))]
    ref = (lambda tool: str(ref_bin / tool)) if ref_bin else None
    t = str(threads)
    table = {
        "bsp": (ours + ["bsp", f"{level}.map", *wad_ours],
                [ref("qbsp"), *wad_ref, f"{level}.map"] if ref else None),
        "vis": (ours + ["vis", "--threads", t, f"{level}.bsp"],
                [ref("vis"), "-threads", t, f"{level}.bsp"] if ref else None),
        "light": (ours + ["light", "--bounce", "0", "--threads", t, f"{level}.bsp"],
                  [ref("light"), "-bounce", "0", "-threads", t, f"{level}.bsp"]
                  if ref else None),
        "light bounce 1": (ours + ["light", "--bounce", "1", "--threads", t, f"{level}.bsp"],
                           [ref("light"), "-bounce", "1", "-threads", t, f"{level}.bsp"]
                           if ref else None),
    }
    return table


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("level", type=Path, help="a .map (a corpus name like d6_e1m1 works too)")
    ap.add_argument("--ref-bin", type=Path, help="folder with the reference qbsp, vis, light")
    ap.add_argument("--ours", default=f"{shlex.quote(sys.executable)} -m brushwork",
                    help="our command (default: this Python's -m brushwork)")
    ap.add_argument("--runs", type=int, default=3, help="alternating runs per stage (median)")
    ap.add_argument("--stages", nargs="+", default=["bsp", "vis", "light", "light bounce 1"],
                    help="stages to time: bsp, vis, light, 'light bounce 1'")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--wadpath", type=Path, action="append", default=[])
    ap.add_argument("--ref-input", action="store_true",
                    help="vis and light of the reference run on its own qbsp output")
    ap.add_argument("--no-warmup", action="store_true",
                    help="no untimed first run (numba's cache is already warm)")
    ap.add_argument("--tree-memory", action="store_true",
                    help="also the peak PSS summed over each command's process tree")
    args = ap.parse_args()

    level = args.level
    if not level.exists() and (CORPUS / f"{level}.map").exists():
        level = CORPUS / f"{level}.map"
    if not level.exists():
        print(f"{level}: error: no such file", file=sys.stderr)
        return 2
    wadpath = args.wadpath or ([CORPUS / "wads"] if (CORPUS / "wads").is_dir() else [])
    env = dict(os.environ)
    src = ROOT / "src"
    env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    ours = shlex.split(args.ours)
    ref_bin = args.ref_bin.resolve() if args.ref_bin else None
    name = level.stem

    with tempfile.TemporaryDirectory(prefix="bench_compare_") as tmp:
        ours_dir = Path(tmp) / "ours"
        ref_dir = Path(tmp) / "ref"
        for d in (ours_dir, ref_dir):
            d.mkdir()
            shutil.copy(level, d / level.name)
        cmds = stage_commands(ours, ref_bin, name, wadpath, args.threads)
        # the stages after bsp need a .bsp: make both sides' inputs once, untimed. vis
        # starts from qbsp's output; light from vis's, as a user runs them (a level without
        # a PVS lights every face from every leaf: slower, and not what anyone ships)
        inputs: dict[str, dict[Path, bytes]] = {}

        def run_untimed(stage: str) -> dict[Path, bytes]:
            """One untimed run of `stage` on both sides (ours copied to the reference's side
            unless --ref-input): its outputs, the next stage's inputs."""
            measure(cmds[stage][0], ours_dir, env)
            if ref_bin and args.ref_input:
                measure(cmds[stage][1], ref_dir, env)
            else:
                copy_outputs(ours_dir, ref_dir, name)
            return snapshot((ours_dir, ref_dir), name)

        if any(s != "bsp" for s in args.stages):
            inputs["vis"] = run_untimed("bsp")
            if any(s.startswith("light") for s in args.stages):
                inputs["light"] = run_untimed("vis")

        def restore(stage: str, side: Path) -> None:
            """Every run of a stage vises or lights the same input (the other side's output
            stays, for the PVS comparison)."""
            for p, data in inputs.get("light" if stage.startswith("light") else stage,
                                      {}).items():
                if p.parent == side:
                    p.write_bytes(data)

        # warm-up run of ours (numba's kernel cache) before any timing
        if not args.no_warmup:
            restore(args.stages[0], ours_dir)
            measure(cmds[args.stages[0]][0], ours_dir, env)

        rows = []
        pvs_line = ""
        for stage in args.stages:
            ours_cmd, ref_cmd = cmds[stage]
            runs: dict[str, list[Run]] = {"ours": [], "ref": []}
            for _ in range(args.runs):
                for side, cmd, d in (("ours", ours_cmd, ours_dir), ("ref", ref_cmd, ref_dir)):
                    if cmd is None:
                        continue
                    restore(stage, d)
                    runs[side].append(measure(cmd, d, env, args.tree_memory))
            rows.append((stage, runs))
            if stage == "vis" and ref_bin and all(r.code == 0 for r in runs["ours"] + runs["ref"]):
                pvs_line = compare_pvs(ours_dir / f"{name}.bsp", ref_dir / f"{name}.bsp")

    def med(rs: list[Run], attr: str) -> float:
        return statistics.median(getattr(r, attr) for r in rs)

    print(f"level {name}, {args.runs} run(s) each, median; CPU = user + sys of the command "
          f"and its children; threads {args.threads}")
    tree = args.tree_memory
    head = f"{'stage':<16}{'ours wall':>10}{'ours CPU':>10}{'ours MB':>9}"
    head += f"{'tree MB':>9}" if tree else ""
    if ref_bin:
        head += f"{'ref wall':>10}{'ref CPU':>10}{'ref MB':>9}"
        head += f"{'tree MB':>9}" if tree else ""
        head += f"{'wall x':>8}{'CPU x':>8}"
    print(head)
    for stage, runs in rows:
        o = runs["ours"]
        line = f"{stage:<16}{med(o, 'wall'):>9.2f}s{med(o, 'cpu'):>9.2f}s{med(o, 'rss_mb'):>9.0f}"
        line += f"{med(o, 'tree_mb'):>9.0f}" if tree else ""
        if ref_bin and runs["ref"]:
            r = runs["ref"]
            line += f"{med(r, 'wall'):>9.2f}s{med(r, 'cpu'):>9.2f}s{med(r, 'rss_mb'):>9.0f}"
            line += f"{med(r, 'tree_mb'):>9.0f}" if tree else ""
            line += (f"{med(o, 'wall') / max(med(r, 'wall'), 1e-9):>7.2f}x"
                     f"{med(o, 'cpu') / max(med(r, 'cpu'), 1e-9):>7.2f}x")
        failed = [r for r in o + runs["ref"] if r.code != 0]
        if failed:
            line += f"   ({len(failed)} run(s) failed)"
        print(line)
    if pvs_line:
        print(pvs_line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
