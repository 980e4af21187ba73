"""Two tiers for the kernels: compiled by numba, or run as the Python they are written in.

Every kernel is a plain Python function that numba compiles at its first call (and keeps in
its disk cache). Compiling all of them takes some 40 s of CPU, while a small level's stages
run through their Python form in a second or two with the same bytes out. So, as a JIT's
interpreter tier does, a stage whose kernels are not in the cache yet runs them as Python
when the cost model says that is cheaper than compiling them, and compiles them otherwise;
a stage whose kernels are all cached always runs them compiled.

The cost model, per stage, in seconds of wall time on this machine:

- compiling: the compile CPU seconds of the stage's kernels that the cache lacks (the table
  `data/kernel_signatures.tsv` holds each kernel's cost) shared out over the cores, plus
  numba's start-up in each process;
- as Python: the stage's size times a rate measured on real levels (`bench/bench_cold.py
  --tiers` prints model and measurement side by side): bsp by the brush sides of the
  .map, vis by its portals (the work grows with their square and more: a rate times
  portals^2.5), light by its luxels (from the faces' texture extents, as light sizes its
  lightmaps) times what a luxel costs with this level's samples, lights, suns, surface
  lights and bounces (`light_passes`).

Past the largest size the rates were measured on (`LIMITS`) a stage is always compiled:
there the Python form's cost grows faster than any rate fitted below it, and guessing wrong
costs minutes, where guessing wrong the other way costs the compile (seconds, once).

A small level compiled again and again would pay its Python time at every run. So, as a
JIT counts how hot its interpreted code runs, a ledger beside numba's cache adds up the
seconds each stage has spent as Python; once they reach what compiling its kernels costs,
the stage compiles them (renting until the rent paid equals the price, then buying, never
costs more than twice the better choice made knowing the future).

Running as Python swaps every kernel in brushwork's modules for its Python function while
the stage runs (kernels find each other as module globals, so one kernel's calls reach the
others' Python forms too) and sets NUMBA_DISABLE_JIT for processes started meanwhile (the
hull worker and a vis pool fork and inherit the swap; a spawned process imports its kernels
as plain functions). `BRUSHWORK_KERNELS=python|compiled` (or `--kernels`) forces a tier.
"""

from __future__ import annotations

import json
import os
import re
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ENV = "BRUSHWORK_KERNELS"
TIERS = ("auto", "python", "compiled")

# Python-tier rates, CPU seconds per unit of size (measured with
# `python bench/bench_cold.py --tiers`, the upper end of what the levels in tests/data and
# d1-d4 of ../shared/corpus gave), and the largest sizes they were measured on.
RATE = {"bsp": 0.02,        # per brush side of the .map
        "vis": 4.5e-5,      # times portals ** 2.5
        "light": 1.5e-4}    # per luxel sample and pass
VIS_POWER = 2.5
LIMITS = {"bsp": 1000, "vis": 200, "light": 60_000}
UNIT = {"bsp": "brush sides", "vis": "portals", "light": "luxels"}
# numba's own start-up in a process that compiles (its compiler's registries, the first
# pipeline run), paid once by each process of the up-front compile
COMPILE_START = 0.6
LUXEL = 16.0


@dataclass(frozen=True)
class Choice:
    """Which tier one stage runs its kernels in, and why."""

    stage: str
    tier: str                 # "python" or "compiled"
    size: int                 # in UNIT[stage]; 0 when not weighed (forced, all cached)
    python_s: float           # the model's estimate of the stage as Python
    compile_s: float          # the model's estimate of compiling its missing kernels
    reason: str               # "cached", "small", "large", "beyond", "paid", "forced"

    @property
    def python(self) -> bool:
        return self.tier == "python"


def forced(option: str | None = None) -> str:
    """The tier asked for: the option, else $BRUSHWORK_KERNELS, else "auto"."""
    want = (option or os.environ.get(ENV) or "auto").strip().lower()
    if want not in TIERS:
        from brushwork.errors import BrushworkError

        raise BrushworkError(f"{ENV}={want!r}: expected one of {', '.join(TIERS)}")
    return want


# sizes -----------------------------------------------------------------------------------

_SIDE = re.compile(rb"^[ \t]*\(", re.M)


def map_size(path: str | os.PathLike) -> int:
    """Brush sides of a .map: the lines that start with a plane's first point."""
    try:
        return len(_SIDE.findall(Path(path).read_bytes()))
    except OSError:
        return 0


def prt_size(path: str | os.PathLike) -> int:
    """Portals of a .prt, from its header (PRT1, PRT1-AM: third line; PRT2: fourth)."""
    try:
        with open(path, "rb") as fh:
            head = [fh.readline().strip() for _ in range(4)]
        return int(head[3] if head[0] == b"PRT2" else head[2])
    except (OSError, ValueError, IndexError):
        return 0


def luxel_count(bsp) -> int:
    """The luxels light will compute: each lit face's lightmap, sized from the extents of
    its corners in texture space as light sizes it (one luxel per 16 texels, plus one)."""
    faces = bsp.faces
    if len(faces) == 0 or len(bsp.texinfo) == 0:
        return 0
    corners, count = bsp.face_polygons(np.arange(len(faces)))
    vecs = bsp.texinfo["vecs"][faces["texinfo"].astype(np.int64)].astype(np.float64)
    vecs = np.repeat(vecs, count, axis=0)
    st = np.einsum("nij,nj->ni", vecs[:, :, :3], corners) + vecs[:, :, 3]
    starts = np.concatenate(([0], np.cumsum(count)[:-1]))
    lo = np.minimum.reduceat(st, starts, axis=0)
    hi = np.maximum.reduceat(st, starts, axis=0)
    size = np.floor(hi / LUXEL) - np.floor(lo / LUXEL) + 1
    lit = (bsp.texinfo["flags"][faces["texinfo"].astype(np.int64)] & 1) == 0  # not sky/liquid
    return int((size[:, 0] * size[:, 1])[lit & (count > 0)].sum())


# the model -------------------------------------------------------------------------------

def compile_seconds(cpu: float, kernels: int, cores: int | None = None) -> float:
    """Wall seconds to compile kernels of `cpu` CPU seconds in all, `kernels` of them, in
    the up-front compile's processes (one a core)."""
    if kernels == 0:
        return 0.0
    procs = max(1, min(cores or os.cpu_count() or 1, kernels))
    return cpu / procs + COMPILE_START


def python_seconds(stage: str, size: int, passes: float = 1.0) -> float:
    """The model's estimate of one stage run as Python, from its size."""
    if stage == "vis":
        return RATE["vis"] * size ** VIS_POWER
    return RATE[stage] * size * passes


def decide(stage: str, size: int, missing_cpu: float, missing_kernels: int, *,
           passes: float = 1.0, want: str = "auto", cores: int | None = None,
           paid: float = 0.0) -> Choice:
    """The tier for one stage of this size, given what compiling its missing kernels costs
    and the seconds the stage has spent as Python so far (`paid`)."""
    py = python_seconds(stage, size, passes)
    comp = compile_seconds(missing_cpu, missing_kernels, cores)
    if want != "auto":
        return Choice(stage, want, size, py, comp, "forced")
    if missing_kernels == 0:
        return Choice(stage, "compiled", size, py, comp, "cached")
    if size * passes > LIMITS[stage]:
        return Choice(stage, "compiled", size, py, comp, "beyond")
    if py >= comp:
        return Choice(stage, "compiled", size, py, comp, "large")
    if paid + py >= comp:
        return Choice(stage, "compiled", size, py, comp, "paid")
    return Choice(stage, "python", size, py, comp, "small")


# the ledger of seconds spent as Python ----------------------------------------------------

def ledger_path() -> Path:
    """Beside numba's cache of brushwork's kernels (it goes when that cache goes)."""
    root = os.environ.get("NUMBA_CACHE_DIR")
    if root:
        return Path(root) / "brushwork-tiers.json"
    return Path(__file__).parent / "__pycache__" / "brushwork-tiers.json"


def paid(stage: str) -> float:
    """Seconds the stage has run as Python since its kernels were last compiled."""
    try:
        return float(json.loads(ledger_path().read_text()).get(stage, 0.0))
    except (OSError, ValueError, AttributeError, TypeError):
        return 0.0


def _book(stage: str, seconds: float | None) -> None:
    """Add to the stage's Python seconds (None: its kernels are compiled, start again)."""
    path = ledger_path()
    try:
        book = json.loads(path.read_text())
        if not isinstance(book, dict):
            book = {}
    except (OSError, ValueError):
        book = {}
    if seconds is None:
        if stage not in book:
            return
        book.pop(stage)
    else:
        book[stage] = float(book.get(stage, 0.0)) + seconds
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}")
        tmp.write_text(json.dumps(book, sort_keys=True))
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache: every run is weighed afresh


def _missing(stage: str) -> tuple[float, int]:
    from brushwork.kernelcache import missing

    rows = missing([stage])
    return sum(e.cost for e in rows), len(rows)


# Light's Python cost per luxel sample, in seconds (from `bench/bench_cold.py --tiers`
# and light run as Python on the example, light_pillar and d1-d5): the per-luxel work that
# does not depend on the lights, each point light (most are culled by range or the PVS
# before a ray is traced), each ray that no range culls (a sun's, a dirt vector's, one to a
# bounce emitter: one emitter a lit face). A pass of RATE["light"] is the unit.
LUXEL_S = 6e-5
POINT_S = 2e-6
RAY_S = 1.5e-5
DIRT_RAYS = 16
SURFACE_PIECE = 128.0


def _face_areas(bsp, faces: np.ndarray) -> np.ndarray:
    if not len(faces):
        return np.zeros(0)
    corners, count = bsp.face_polygons(faces)
    starts = np.concatenate(([0], np.cumsum(count)[:-1])).astype(np.int64)
    first = np.repeat(corners[starts], count, axis=0)
    nxt = np.roll(corners, -1, axis=0)
    cross = np.cross(corners - first, nxt - first)
    ends = np.cumsum(count) - 1
    cross[ends] = 0.0   # the last corner's triangle would reach into the next face
    return 0.5 * np.linalg.norm(np.add.reduceat(cross, starts, axis=0), axis=1)


def light_sources(bsp, bsp_path: str | os.PathLike | None = None,
                  ents: list | None = None) -> tuple[int, int, int]:
    """(point lights, rays a luxel sample traces that no range culls, lit faces) as light
    will find them: its entity lights, suns (a penumbra or a dome is many), ambient
    occlusion, and the surface lights its `_surface` templates and glowing textures put on
    every 128-unit piece of a face with their texture."""
    from brushwork.light.lights import parse_lights
    from brushwork.light.surfaces import texture_names
    from brushwork.progress import Reporter

    lv = parse_lights(ents, Reporter())
    points = len(lv.lights)
    rays = len(lv.suns) + (DIRT_RAYS if lv.dirt_used else 0)
    glowing = {t.texture.lower() for t in lv.templates}
    if bsp_path is not None:
        from brushwork.formats.radfile import lights_for_level

        glowing |= {n.lower() for n, g in lights_for_level(bsp_path).items()
                    if g.intensity > 0}
    faces = bsp.faces
    lit = 0
    if len(faces) and len(bsp.texinfo):
        ti = faces["texinfo"].astype(np.int64)
        lit = int(((bsp.texinfo["flags"][ti] & 1) == 0).sum())
        if glowing:
            names = [n.lower() for n in texture_names(bsp)]
            tex = np.array([n in glowing for n in names] + [False], bool)
            mt = bsp.texinfo["miptex"][ti].astype(np.int64)
            hit = np.flatnonzero(tex[np.where((mt >= 0) & (mt < len(names)), mt,
                                              len(names))])
            area = _face_areas(bsp, hit)
            points += int(np.maximum(1, np.ceil(area / SURFACE_PIECE ** 2)).sum())
    return points, rays, lit


def light_passes(bsp, *, extra: bool = False, extra4: bool = False,
                 bounce: int | None = None, bsp_path: str | os.PathLike | None = None) -> float:
    """Light's per-luxel work in passes of RATE["light"]: the samples a luxel takes (-extra
    4, -extra4 16) times what each sample costs with this level's lights, and each
    bounce's rays to every lit face."""
    from brushwork.formats.bspfile import parse_entities

    samples = 16 if extra4 else 4 if extra else 1
    try:
        ents = parse_entities(bsp.entities)
        if bounce is None:
            bounce = int(float(ents[0].get("_bounce", "0"))) if ents else 0
        points, rays, lit = light_sources(bsp, bsp_path, ents)
    except Exception:  # the stage itself reports a bad key or file; the model only guesses
        return float("inf")   # so it compiles: the safe side when the size is unknown
    per_luxel = samples * (LUXEL_S + POINT_S * points + RAY_S * rays)
    per_luxel += max(0, bounce) * RAY_S * lit
    return per_luxel / RATE["light"]


def choose(stage: str, source: str | os.PathLike, *, want: str = "auto", extra: bool = False,
           extra4: bool = False, bounce: int | None = None,
           cores: int | None = None) -> Choice:
    """The tier for `stage` run on `source` (the .map for bsp, the .bsp for vis and light)."""
    want = forced(want if want != "auto" else None)
    cpu, n = _missing(stage)
    if want != "auto" or n == 0:
        # forced, or every kernel cached: the tier does not hang on the size, so the level
        # is not read twice (its size is given as 0: not weighed)
        return decide(stage, 0, cpu, n, want=want, cores=cores)
    passes = 1.0
    if stage == "bsp":
        size = map_size(source)
    elif stage == "vis":
        size = prt_size(Path(source).with_suffix(".prt"))
    else:
        from brushwork.formats.bspfile import read_bsp

        try:
            bsp = read_bsp(source)
            size = luxel_count(bsp)
            passes = light_passes(bsp, extra=extra, extra4=extra4, bounce=bounce,
                                  bsp_path=source)
        except Exception:  # a bad file is the stage's to report, in its own words
            size = 0
    return decide(stage, size, cpu, n, passes=passes, want=want, cores=cores,
                  paid=paid(stage))


def message(choice: Choice, first: bool = True) -> str:
    """The line that tells the user why a stage runs its kernels as Python (`first`: the
    run's first such stage, which says how they get compiled)."""
    sizes = (f"{choice.size} {UNIT[choice.stage]}: about {choice.python_s:.1f} s as Python, "
             f"{choice.compile_s:.0f} s to compile them")
    if choice.reason == "forced":
        return f"kernels run as Python ({ENV} or --kernels asks for it)"
    if choice.reason == "paid":
        return (f"kernels: {choice.stage} has spent {paid(choice.stage):.0f} s as Python "
                "on small levels, about what compiling its kernels costs: compiling them")
    if not first:
        return f"kernels run as Python here too ({sizes})"
    return (f"kernels not compiled yet: this level is small, so they run as Python ({sizes});"
            " the first larger level compiles them, or `brushwork kernels` now")


# the viewer ------------------------------------------------------------------------------

# what the viewer calls: a leaf lookup a frame, the lightmap extents once a level
VIEW_KERNELS = ("brushwork.geometry.bsputil:leaf_at",
                "brushwork.geometry.bsputil:lightmap_extents")


def _has_cache_entry(kernel: str) -> bool:
    from brushwork.kernelcache import STALE, _dispatcher

    try:
        disp = _dispatcher(kernel)
        return bool(disp._cache._cache_file._load_index())
    except (*STALE, AttributeError, OSError):
        return True  # numba's cache not as expected: leave numba to it


def view_choice(want: str = "auto") -> Choice:
    """The viewer's tier. Its kernels do a few microseconds of work a frame and one pass
    over the faces a level, always less as Python than their compile (about a second of
    a cold start): so they run compiled only once the cache holds them."""
    want = forced(want if want != "auto" else None)
    if want != "auto":
        return Choice("view", want, 0, 0.0, 0.0, "forced")
    cached = all(_has_cache_entry(k) for k in VIEW_KERNELS)
    return Choice("view", "compiled" if cached else "python", 0, 0.0, 0.0,
                  "cached" if cached else "viewer")


# the Python tier -------------------------------------------------------------------------

def _kernel_modules(stage: str) -> set[str]:
    from brushwork.kernelcache import load_table

    return {e.kernel.split(":")[0] for e in load_table() if stage in e.stages}


@contextmanager
def as_python(stage: str) -> Iterator[None]:
    """Run the kernels of brushwork's modules as Python until the block ends."""
    import importlib

    from numba.core import config
    from numba.core.dispatcher import Dispatcher

    for module in sorted(_kernel_modules(stage)):
        importlib.import_module(module)  # imported now, so their kernels are swapped too
    swapped = []
    for name, module in list(sys.modules.items()):
        if module is None or not (name == "brushwork" or name.startswith("brushwork.")):
            continue
        space = vars(module)
        for key, value in list(space.items()):
            if isinstance(value, Dispatcher):
                swapped.append((space, key, value))
                space[key] = value.py_func
    env = os.environ.get("NUMBA_DISABLE_JIT")
    jit_off = config.DISABLE_JIT
    os.environ["NUMBA_DISABLE_JIT"] = "1"   # for processes spawned meanwhile
    config.DISABLE_JIT = True               # for modules first imported meanwhile
    try:
        yield
    finally:
        config.DISABLE_JIT = jit_off
        if env is None:
            os.environ.pop("NUMBA_DISABLE_JIT", None)
        else:
            os.environ["NUMBA_DISABLE_JIT"] = env
        for space, key, value in swapped:
            space[key] = value


@contextmanager
def running(choice: Choice) -> Iterator[None]:
    """The stage's block, in the tier chosen for it; the ledger hears of a stage the cost
    model ran as Python (a forced tier is not its choice, and books nothing)."""
    if not choice.python:
        if choice.reason in ("cached", "large", "beyond", "paid") and choice.stage in RATE:
            _book(choice.stage, None)
        yield
        return
    t0 = time.perf_counter()
    with as_python(choice.stage):
        yield
    if choice.reason == "small":
        _book(choice.stage, time.perf_counter() - t0)
