"""Worker processes end with their parent, however it ends (kill -9 included)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from procs import descendants, parents

from brushwork.formats.mapbuild import box, hollow, level
from brushwork.vis.compile import state_path

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                reason="needs /proc to list child processes")


def pillars_map(path: Path, n: int = 14) -> Path:
    """A hall of n x n pillars: clip hulls and full vis that take seconds, not moments."""
    world = hollow(-1024, -1024, 0, 1024, 1024, 512, "wall")
    for i in range(n):
        for j in range(n):
            x, y = -960 + i * 140, -960 + j * 140
            world.append(box(x, y, 0, x + 40 + (i * 7) % 30, y + 40 + (j * 5) % 30,
                             64 + 8 * ((i + j) % 20), "rock"))
    path.write_text(level(world, [{"classname": "info_player_start", "origin": "8 8 300"}]))
    return path


def kill_with_workers_running(argv: list[str], cwd: Path, settle: float = 0.5,
                              env: dict | None = None) -> set[int]:
    """Start brushwork, SIGKILL it once it has worker processes; return the workers."""
    proc = subprocess.Popen([sys.executable, "-m", "brushwork", *argv], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600
        workers: set[int] = set()
        while not workers:
            assert proc.poll() is None, "the run ended before any worker started"
            assert time.monotonic() < deadline
            time.sleep(0.05)
            workers = descendants(proc.pid)
        time.sleep(settle)  # let them get into their work
        workers |= descendants(proc.pid)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return workers


def survivors(workers: set[int], wait: float = 10.0) -> set[int]:
    deadline = time.monotonic() + wait
    while True:
        alive = workers & set(parents())
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.1)


def test_kill_during_hulls_leaves_no_worker(tmp_path):
    path = pillars_map(tmp_path / "pillars.map")
    workers = kill_with_workers_running(["bsp", path.name], tmp_path)
    assert survivors(workers) == set()


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    """The pillar hall's .bsp and .prt, compiled once for the vis cases."""
    folder = tmp_path_factory.mktemp("pillars")
    path = pillars_map(folder / "pillars.map")
    subprocess.run([sys.executable, "-m", "brushwork", "bsp", path.name], cwd=folder,
                   check=True, capture_output=True)
    return folder


def _copy(compiled: Path, tmp_path: Path) -> None:
    for name in ("pillars.bsp", "pillars.prt"):
        (tmp_path / name).write_bytes((compiled / name).read_bytes())


def test_kill_during_vis_leaves_no_worker(tmp_path, compiled):
    _copy(compiled, tmp_path)
    workers = kill_with_workers_running(["vis", "pillars.bsp", "--threads", "2"], tmp_path,
                                        settle=1.0)
    assert len(workers) >= 2
    assert survivors(workers) == set()


def _private_tmp(tmp_path: Path) -> tuple[Path, dict]:
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    return tmp, dict(os.environ, TMPDIR=str(tmp))


def test_the_next_vis_removes_what_a_killed_vis_left(tmp_path, compiled):
    """SIGKILL runs no clean-up, so the killed run's shared rows stay; the next run takes
    them away (they are hundreds of MB on a big level)."""
    _copy(compiled, tmp_path)
    tmp, env = _private_tmp(tmp_path)
    kill_with_workers_running(["vis", "pillars.bsp", "--threads", "2"], tmp_path, env=env)
    left = [p.name for p in tmp.iterdir()]
    assert len(left) == 1 and left[0].startswith("brushwork-vis-")
    done = subprocess.run([sys.executable, "-m", "brushwork", "vis", "pillars.bsp",
                           "--threads", "2", "--no-resume"], cwd=tmp_path, env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert list(tmp.iterdir()) == []


def test_sigterm_ends_vis_as_ctrl_c_does(tmp_path, compiled):
    """An editor's stop button sends SIGTERM: vis keeps what it has done for --resume,
    removes its shared rows, ends its workers and says so in one line, with status 143."""
    _copy(compiled, tmp_path)
    tmp, env = _private_tmp(tmp_path)
    proc = subprocess.Popen([sys.executable, "-m", "brushwork", "vis", "pillars.bsp",
                             "--threads", "2"], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 600
        workers: set[int] = set()
        while len(workers) < 2:
            assert proc.poll() is None, "the run ended before its workers started"
            assert time.monotonic() < deadline
            time.sleep(0.05)
            workers = descendants(proc.pid)
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert err.splitlines()[-1] == "terminated"
    assert "Traceback" not in err
    assert survivors(workers) == set()
    assert list(tmp.iterdir()) == []
    assert state_path(tmp_path / "pillars.bsp").exists()


def test_kill_during_vis_on_a_local_cluster_leaves_no_worker(tmp_path, compiled):
    pytest.importorskip("distributed")
    _copy(compiled, tmp_path)
    workers = kill_with_workers_running(["vis", "pillars.bsp", "--cluster", "local:2"],
                                        tmp_path, settle=5.0)
    assert len(workers) >= 2
    assert survivors(workers, wait=20.0) == set()
