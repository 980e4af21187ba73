"""A stage's process lets LLVM's code pages go once its kernels are loaded, and the kernels
still give the same answers afterwards."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/self/smaps").exists(),
                                reason="needs /proc/self/smaps to see resident pages")

# Runs in a fresh process: loads the bsp stage's kernels, prints the resident kB of LLVM's
# library, then a kernel's answer (a unit square's area through clip_winding and is_tiny).
PROBE = """
import numpy as np
from brushwork.resident import load_kernels

def llvm_kb():
    kb, mine = 0, False
    for line in open("/proc/self/smaps"):
        head = line.split()[0]
        if not head.endswith(":"):
            mine = "libllvmlite" in line
        elif mine and head == "Rss:":
            kb += int(line.split()[1])
    return kb

from brushwork.geometry.winding import base_winding, clip_winding, is_tiny
before = llvm_kb()
load_kernels("bsp")
after = llvm_kb()
w = base_winding(np.array([0.0, 0.0, 1.0]), 0.0)
for n, d in (((1.0, 0, 0), 1.0), ((-1.0, 0, 0), 0.0), ((0, 1.0, 0), 1.0), ((0, -1.0, 0), 0.0)):
    w = clip_winding(w, np.array(n), d, 0.0)
print(before, after, len(w), bool(is_tiny(w)), sorted(map(tuple, (w.round(6) + 0.0).tolist())))
"""


def test_code_pages_go_and_kernels_still_work():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         check=True).stdout.split(maxsplit=4)
    before, after = int(out[0]), int(out[1])
    # numba's import alone maps tens of MB of LLVM; after the loads only a few pages remain
    assert before > 10_000
    assert after < 8_000
    assert out[2:4] == ["4", "False"]
    assert out[4].strip() == str(sorted([(0.0, 0.0, 0.0), (0.0, 1.0, 0.0), (1.0, 1.0, 0.0),
                                         (1.0, 0.0, 0.0)]))
