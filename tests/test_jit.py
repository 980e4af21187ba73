"""numba's kernel cache follows an edit to the modules a kernel calls into (brushwork.jit)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from brushwork import jit

ROOT = Path(__file__).resolve().parents[1]

# one bsp kernel that calls a helper of another module: lightmap_widths -> bsputil.luxel_span,
# whose luxel size is bsputil's LUXEL; run the way a stage runs it (lean cache loads)
PROBE = """
import json
import numpy as np
from brushwork.kernelload import lean_cache_loads
lean_cache_loads()
from brushwork.bsp import kernels
square = np.array([[0.0, 0.0, 0.0], [64.0, 0.0, 0.0], [64.0, 64.0, 0.0], [0.0, 64.0, 0.0]])
vecs = np.zeros((1, 2, 4))
vecs[0, 0, 0] = vecs[0, 1, 1] = 1.0
one = np.array([0], np.int64)
widths = kernels.lightmap_widths(square, one, one + 3, vecs, 0.0)
stats = kernels.lightmap_widths.stats
print(json.dumps({"widths": widths.tolist(), "hits": sum(stats.cache_hits.values()),
                  "misses": sum(stats.cache_misses.values())}))
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    """A copy of the package: its kernel compiled into an empty cache, loaded again from it
    in a fresh process, then run once more after an edit to the helper's module alone."""
    tmp = tmp_path_factory.mktemp("stamp")
    shutil.copytree(ROOT / "src" / "brushwork", tmp / "src" / "brushwork",
                    ignore=shutil.ignore_patterns("__pycache__"))
    env = dict(os.environ, PYTHONPATH=str(tmp / "src"), NUMBA_CACHE_DIR=str(tmp / "cache"))
    env.pop("NUMBA_DISABLE_JIT", None)

    def run() -> dict:
        res = subprocess.run([sys.executable, "-c", PROBE], env=env, cwd=tmp,
                             capture_output=True, text=True, check=False)
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout.splitlines()[-1])

    out = {"cold": run(), "warm": run()}
    helper = tmp / "src" / "brushwork" / "geometry" / "bsputil.py"
    text = helper.read_text()
    assert "LUXEL = 16.0" in text
    helper.write_text(text.replace("LUXEL = 16.0", "LUXEL = 8.0"))
    out["edited"] = run()
    return out


def test_an_untouched_tree_loads_its_kernels_from_the_cache(runs):
    assert runs["cold"] == {"widths": [[5, 5]], "hits": 0, "misses": 1}
    assert runs["warm"] == {"widths": [[5, 5]], "hits": 1, "misses": 0}


def test_an_edit_to_a_helpers_module_alone_reaches_its_callers(runs):
    """64 texels are 4 luxels of 16 (5 samples), 8 of 8 (9): the caller, untouched, is
    compiled again with the helper's new luxel size, not loaded stale from the cache."""
    assert runs["edited"] == {"widths": [[9, 9]], "hits": 0, "misses": 1}


def test_every_cached_kernel_takes_the_stamp():
    """A module with a cached kernel that took numba's own njit would be keyed by its own
    file only again."""
    package = ROOT / "src" / "brushwork"
    cached = [p for p in package.rglob("*.py") if "@njit(cache=True" in p.read_text()]
    assert len(cached) >= 9
    assert [p for p in cached if not jit._is_kernel_module(str(p))] == []


def test_a_stamp_covers_the_modules_a_kernel_calls_into():
    def helpers(module: str) -> set[str]:
        return {jit._relative(p) for p in jit.helper_files(os.path.join(jit.PACKAGE, module))}

    assert helpers("light/kernels.py") >= {"geometry/raytrace.py", "geometry/bsputil.py",
                                           "formats/contents.py"}
    assert helpers("bsp/hulls.py") >= {"bsp/portals.py", "bsp/tree.py",
                                       "geometry/winding.py"}
    assert helpers("vis/kernels.py") == set()
    assert "progress.py" not in helpers("bsp/tree.py")   # a class for Python code, no kernel's
