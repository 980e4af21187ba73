"""The first run compiles its kernels up front: the table of kernels matches what a run calls."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from brushwork import kernelcache
from brushwork.pipeline import STAGES, CompileOptions, compile_level

ROOT = Path(__file__).resolve().parents[1]


def test_every_row_names_a_kernel_and_its_types():
    rows = kernelcache.load_table()
    assert {s for r in rows for s in r.stages} == set(STAGES)
    ns = kernelcache._types_namespace()
    for row in rows:
        disp = kernelcache._dispatcher(row.kernel)
        sig = kernelcache._signature(row.signature, ns)
        assert len(sig) == disp.py_func.__code__.co_argcount, row.kernel


def test_the_table_lists_the_types_a_compile_uses(tmp_path):
    """Every listed kernel is listed with the argument types a real run calls it with (else
    the up-front compile would do work the run cannot use). After changing a kernel's
    arguments: `python -m brushwork.kernelcache record`."""
    for name in ("example.map", "example.wad", "example.rad"):
        shutil.copy(ROOT / "examples" / name, tmp_path)
    compile_level(tmp_path / "example.map", CompileOptions(kernels="compiled"))
    listed: dict[str, set[str]] = {}
    for row in kernelcache.load_table():
        listed.setdefault(row.kernel, set()).add(row.signature)
    unlisted = [(kernel, repr(tuple(sig))) for kernel, sigs in listed.items()
                for sig in kernelcache._dispatcher(kernel).signatures
                if repr(tuple(sig)) not in sigs]
    hint = "kernel arguments changed: run `python -m brushwork.kernelcache record`"
    assert unlisted == [], hint
    assert kernelcache.missing(STAGES) == [], hint


def _cold_env(tmp_path: Path) -> dict:
    """An empty kernel cache, and the compiled tier (a level this small would otherwise run
    its kernels as Python: tests/test_tiers.py)."""
    return dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"),
                PYTHONPATH=str(ROOT / "src"), BRUSHWORK_KERNELS="compiled")


@pytest.mark.slow
def test_a_cold_run_says_it_compiles(tmp_path):
    """With an empty kernel cache the bsp stage says why it waits, and only the first time."""
    shutil.copy(ROOT / "tests" / "data" / "check_room.map", tmp_path)
    env = _cold_env(tmp_path)
    res = subprocess.run([sys.executable, "-m", "brushwork", "bsp", "check_room.map"],
                         cwd=tmp_path, env=env, capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
    assert "compiling kernels (first run only)" in res.stdout + res.stderr
    again = subprocess.run([sys.executable, "-m", "brushwork", "bsp", "check_room.map"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=False)
    assert "compiling kernels" not in again.stdout + again.stderr


@pytest.mark.slow
def test_a_cold_compile_gives_the_bytes_of_a_warm_one(tmp_path):
    """`compile` starts bsp while other processes compile the vis and light kernels: it says
    so once, and the level it writes is the one a run with every kernel cached writes."""
    shutil.copy(ROOT / "tests" / "data" / "check_room.map", tmp_path)
    env = _cold_env(tmp_path)
    outputs = []
    for _ in range(2):
        res = subprocess.run([sys.executable, "-m", "brushwork", "compile", "check_room.map"],
                             cwd=tmp_path, env=env, capture_output=True, text=True,
                             check=False)
        assert res.returncode == 0, res.stderr
        outputs.append((res.stdout + res.stderr,
                        (tmp_path / "check_room.bsp").read_bytes(),
                        (tmp_path / "check_room.lit").read_bytes()))
    (cold, *cold_files), (warm, *warm_files) = outputs
    assert cold.count("compiling kernels (first run only)") >= 1
    assert "compiling kernels" not in warm
    assert cold_files == warm_files


@pytest.mark.slow
def test_brushwork_kernels_compiles_what_a_small_level_ran_as_python(tmp_path):
    """A cold small compile runs as Python and leaves the cache empty; `brushwork kernels`
    then compiles every kernel, and the same compile runs them compiled, with the same
    bytes."""
    shutil.copy(ROOT / "tests" / "data" / "check_room.map", tmp_path)
    env = _cold_env(tmp_path)
    env.pop("BRUSHWORK_KERNELS")

    def run(*args: str) -> str:
        res = subprocess.run([sys.executable, "-m", "brushwork", *args], cwd=tmp_path,
                             env=env, capture_output=True, text=True, check=False)
        assert res.returncode == 0, res.stderr
        return res.stdout + res.stderr

    first = run("compile", "check_room.map")
    assert "run as Python" in first
    files = [(tmp_path / f"check_room{s}").read_bytes() for s in (".bsp", ".prt", ".lit")]
    assert f"compiled {len(kernelcache.load_table())} kernels" in run("kernels")
    again = run("compile", "check_room.map")
    assert "Python" not in again and "compiling kernels" not in again
    assert files == [(tmp_path / f"check_room{s}").read_bytes() for s in (".bsp", ".prt", ".lit")]
