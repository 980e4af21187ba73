"""The kernels' two tiers: run as Python on a small level while they are not compiled yet,
compiled otherwise, with the same bytes out either way."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from brushwork import kernelcache, tiers
from brushwork.formats.bspfile import read_bsp
from brushwork.pipeline import CompileOptions, compile_level

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
CORPUS = ROOT.parent / "shared" / "corpus"
SMALL = ["check_room", "light_pillar", "sliver_rocks", "vis_straight", "vis_lshape",
         "view_rooms"]


def _level(name: str, folder: Path) -> Path:
    """The level's .map (and the files it names) copied into `folder`."""
    folder.mkdir(parents=True, exist_ok=True)
    if name == "example":
        for f in ("example.map", "example.wad", "example.rad"):
            shutil.copy(ROOT / "examples" / f, folder)
        return folder / "example.map"
    src = DATA / f"{name}.map"
    if not src.exists():
        src = CORPUS / f"{name}.map"
        if not src.exists():
            pytest.skip(f"{src} is absent (../shared/corpus)")
    shutil.copy(src, folder)
    return folder / src.name


def _outputs(bsp: Path) -> dict[str, bytes]:
    return {s: bsp.with_suffix(s).read_bytes() for s in (".bsp", ".prt", ".lit")
            if bsp.with_suffix(s).exists()}


def _table_cost(stage: str) -> tuple[float, int]:
    """What compiling a stage's kernels costs with an empty cache, by the table."""
    rows = [e for e in kernelcache.load_table() if stage in e.stages]
    return sum(e.cost for e in rows), len(rows)


LIGHT_KEYS = {"worldspawn": {"_dirt": "1", "_dirtgain": "0.8"}, "bounce": 1, "extra": True}


@pytest.mark.parametrize("name,light", [
    *((n, {}) for n in ["example", *SMALL, "d1_q1_sunlight", "d2_testshadows"]),
    ("check_room", LIGHT_KEYS), ("view_rooms", LIGHT_KEYS)])
def test_python_and_compiled_kernels_write_the_same_bytes(tmp_path, name, light):
    """numba and Python differ on overflow, float32 sums, casts and division by zero, and
    numpy's pow and sums are not libm's loops; the kernels are written so that none of it
    shows: every output file is the same (with dirt's pow, bounces and -extra's samples
    too)."""
    out = {}
    for tier in ("compiled", "python"):
        src = _level(name, tmp_path / tier)
        wadpath = [CORPUS / "wads"] if (CORPUS / "wads").is_dir() else []
        opts = CompileOptions(kernels=tier, **light)
        opts.bsp.wadpath = wadpath
        result = compile_level(src, opts)
        out[tier] = _outputs(result.bsp_path)
    assert set(out["python"]) >= {".bsp", ".prt"}
    for suffix, data in out["compiled"].items():
        assert out["python"][suffix] == data, f"{name}{suffix} differs between the tiers"
    assert set(out["python"]) == set(out["compiled"])


def test_a_cold_small_compile_runs_python_and_compiles_nothing(tmp_path):
    """With an empty cache a small level runs its kernels as Python, says so in one line,
    and no process of the run (the hull worker, a vis pool) compiles any kernel."""
    src = _level("check_room", tmp_path / "level")
    cache = tmp_path / "cache"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT / "src"))
    env.pop(tiers.ENV, None)
    res = subprocess.run([sys.executable, "-m", "brushwork", "compile", src.name],
                         cwd=src.parent, env=env, capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
    out = res.stdout + res.stderr
    assert out.count("kernels not compiled yet: this level is small, so they run as Python") \
        == 1
    assert "brushwork kernels" in out
    assert "compiling kernels" not in out
    assert list(cache.rglob("*.nbi")) == [], "a kernel was compiled"
    assert (src.with_suffix(".lit")).exists()


def test_the_cost_model_runs_a_tiny_level_as_python(tmp_path):
    src = _level("example", tmp_path)
    result = compile_level(src, CompileOptions(kernels="python"))
    bsp = read_bsp(result.bsp_path)
    sizes = {"bsp": tiers.map_size(src), "vis": tiers.prt_size(src.with_suffix(".prt")),
             "light": tiers.luxel_count(bsp)}
    assert sizes["bsp"] == 318 and sizes["vis"] == 18
    assert 15_000 < sizes["light"] < 20_000   # light counts 17165
    for stage, size in sizes.items():
        choice = tiers.decide(stage, size, *_table_cost(stage))
        assert choice.tier == "python", choice
        assert choice.python_s < choice.compile_s
        # all of it cached: always compiled
        assert tiers.decide(stage, size, 0.0, 0).reason == "cached"


@pytest.mark.parametrize("name", ["d6_e1m1", "d8_lq_e1m1"])
def test_the_cost_model_compiles_for_a_big_level(name):
    src = CORPUS / f"{name}.map"
    if not src.exists():
        pytest.skip(f"{src} is absent (../shared/corpus)")
    choice = tiers.decide("bsp", tiers.map_size(src), *_table_cost("bsp"))
    assert choice.tier == "compiled" and choice.reason == "beyond", choice
    assert choice.python_s > 3 * choice.compile_s


def test_the_cost_model_compiles_a_vis_that_is_too_costly_as_python():
    """d3_house has 168 portals: its vis takes some 17 s of CPU as Python, 3 s to compile."""
    choice = tiers.decide("vis", 168, *_table_cost("vis"))
    assert choice.tier == "compiled" and choice.reason == "large", choice
    assert tiers.decide("light", 4000, *_table_cost("light"), passes=16).tier == "compiled"
    assert tiers.decide("light", 4000, *_table_cost("light"), passes=1).tier == "python"


def test_light_is_weighed_by_its_lights_not_only_its_luxels(tmp_path):
    """A small level with hundreds of lights, a sun dome or bounce costs minutes as Python
    (d5_start's 30k luxels and 202 lights: two minutes): light weighs the lights, suns,
    glowing faces and bounces it will trace, so such a level compiles its kernels."""
    from brushwork.formats.bspfile import parse_entities, unparse_entities, write_bsp

    src = _level("light_pillar", tmp_path)
    result = compile_level(src, CompileOptions(kernels="python"))
    path = result.bsp_path
    cpu, n = _table_cost("light")
    plain = tiers.decide("light", tiers.luxel_count(read_bsp(path)), cpu, n,
                         passes=tiers.light_passes(read_bsp(path), bsp_path=path))
    assert plain.tier == "python", plain

    def with_entities(change) -> tiers.Choice:
        bsp = read_bsp(path)
        ents = [dict(e) for e in parse_entities(bsp.entities)]
        change(ents)
        bsp.entities = unparse_entities(ents)
        write_bsp(path, bsp)
        bsp = read_bsp(path)
        return tiers.decide("light", tiers.luxel_count(bsp), cpu, n,
                            passes=tiers.light_passes(bsp, bsp_path=path))

    def many_lights(ents):   # 3000 lights in and around the room
        ents += [{"classname": "light", "origin": f"{x} 256 {z}", "light": "200"}
                 for x in range(-300, 300, 2) for z in range(16, 256, 24)]

    crowded = with_entities(many_lights)
    assert crowded.tier == "compiled" and crowded.python_s > 50 * plain.python_s, crowded

    def dome(ents):
        del ents[1:]
        ents[0].update({"_sunlight": "200", "_sunlight2": "1"})

    sky = with_entities(dome)   # a dome of suns: rays that no range culls
    assert sky.python_s > 10 * plain.python_s, sky
    bsp = read_bsp(path)
    assert tiers.light_sources(bsp, path, parse_entities(bsp.entities))[1] >= 64
    bounced = tiers.light_passes(bsp, bounce=1, bsp_path=path)
    assert bounced > tiers.light_passes(bsp, bounce=0, bsp_path=path)


def test_light_of_d5_compiles_its_kernels():
    """d5_start: 30k luxels, as small as the example by its luxels, but 202 lights and
    two sun domes: two minutes as Python, so its light compiles."""
    path = CORPUS / "reference_bsp" / "ericw" / "d5_start.unlit.bsp"
    if not path.exists():
        pytest.skip(f"{path} is absent (../shared/corpus)")
    bsp = read_bsp(path)
    size = tiers.luxel_count(bsp)
    assert size < tiers.LIMITS["light"]
    choice = tiers.decide("light", size, *_table_cost("light"),
                          passes=tiers.light_passes(bsp, bsp_path=path))
    assert choice.tier == "compiled" and choice.python_s > 30, choice


def test_a_tier_can_be_forced(tmp_path, monkeypatch):
    monkeypatch.setenv(tiers.ENV, "compiled")
    assert tiers.decide("bsp", 10, 30.0, 14, want=tiers.forced()).tier == "compiled"
    assert tiers.forced("python") == "python"
    monkeypatch.setenv(tiers.ENV, "fast")
    src = _level("check_room", tmp_path)
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    res = subprocess.run([sys.executable, "-m", "brushwork", "bsp", src.name], cwd=tmp_path,
                         env=env, capture_output=True, text=True, check=False)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines()[-1].endswith(
        "error: BRUSHWORK_KERNELS='fast': expected one of auto, python, compiled")
    assert "Traceback" not in res.stderr


def test_the_python_tier_ends_with_its_stage():
    """The kernels are numba's again after the stage, and later processes compile them."""
    from numba.core.dispatcher import Dispatcher

    from brushwork.bsp import tree

    choice = tiers.decide("bsp", 10, 30.0, 14)
    with tiers.running(choice):
        assert not isinstance(tree.grow_tree, Dispatcher)
        assert os.environ["NUMBA_DISABLE_JIT"] == "1"
    assert isinstance(tree.grow_tree, Dispatcher)
    assert "NUMBA_DISABLE_JIT" not in os.environ


def test_kernels_command_says_what_is_compiled(capsys):
    from brushwork.cli import main

    assert main(["kernels", "--check"]) == 0
    rows = kernelcache.load_table()
    left = len(kernelcache.missing(["bsp", "vis", "light"]))
    out = capsys.readouterr()
    assert f"{len(rows) - left} of {len(rows)} kernels compiled" in out.out + out.err


def test_a_small_level_compiled_again_and_again_compiles_its_kernels_in_the_end(
        tmp_path, monkeypatch):
    """The seconds a stage spends as Python add up beside the cache; once they reach the
    compile's cost the stage compiles (and a compiled run starts the count again)."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    cpu, n = _table_cost("light")
    first = tiers.decide("light", 4000, cpu, n, paid=tiers.paid("light"))
    assert first.tier == "python" and tiers.paid("light") == 0.0
    runs = 0
    while (c := tiers.decide("light", 4000, cpu, n, paid=tiers.paid("light"))).python:
        before = tiers.paid("light")
        with tiers.running(c):
            pass
        assert tiers.paid("light") > before
        tiers._book("light", c.python_s)  # as though the run took what the model says
        runs += 1
        assert runs < 100
    assert c.reason == "paid" and "compiling them" in tiers.message(c)
    assert tiers.paid("light") + first.python_s >= first.compile_s
    # the runs' own seconds (the ledger's writes) are booked too, so it may come a run early
    assert first.compile_s / first.python_s - 2 < runs <= first.compile_s / first.python_s
    with tiers.running(c):
        pass
    assert tiers.paid("light") == 0.0
    forced = tiers.decide("light", 4000, cpu, n, want="python")
    with tiers.running(forced):
        pass
    assert tiers.paid("light") == 0.0   # a forced tier is not the model's choice


def test_the_viewer_runs_its_kernels_as_python_until_they_are_cached(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=str(ROOT / "src"))
    env.pop(tiers.ENV, None)
    res = subprocess.run([sys.executable, "-c", "from brushwork import tiers; "
                          "print(tiers.view_choice().tier)"], env=env, capture_output=True,
                         text=True, check=True)
    assert res.stdout.split() == ["python"]


def test_the_viewer_draws_the_same_picture_in_both_tiers(tmp_path, monkeypatch):
    pytest.importorskip("moderngl", reason="moderngl is not installed (pip install -e '.[view]')")
    from brushwork.cli import main
    from brushwork.viewer.headless import NoGLContext, create_context

    try:
        create_context().release()
    except NoGLContext as exc:
        pytest.skip(f"no OpenGL context: {exc}")
    src = _level("example", tmp_path)
    bsp = compile_level(src, CompileOptions(kernels="python")).bsp_path
    shots = []
    for tier in ("compiled", "python"):
        monkeypatch.setenv(tiers.ENV, tier)
        out = tmp_path / f"{tier}.png"
        assert main(["view", str(bsp), "--screenshot", str(out), "--size", "160x120"]) == 0
        shots.append(out.read_bytes())
    assert shots[0] == shots[1]
