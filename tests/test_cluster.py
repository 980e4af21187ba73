"""vis and light on a Dask cluster of two local worker processes: the same bytes as the
local run, a worker killed mid-vis, a stopped cluster run resumed, bad addresses."""

from __future__ import annotations

import operator
import os
import shutil
import signal
import time

import numpy as np
import pytest
from stopping import StopAfter

from brushwork.cluster import Cluster, parse_address
from brushwork.errors import BrushworkError, Cancelled
from brushwork.light.compile import light_bsp
from brushwork.progress import Reporter
from brushwork.vis import compile as vis

distributed = pytest.importorskip("distributed", reason="the cluster extra is not installed")

LEVEL = "d3_house"


@pytest.fixture(scope="module")
def cluster():
    with Cluster("local:2") as c:
        yield c


@pytest.fixture(scope="module")
def level(compiled_corpus, tmp_path_factory):
    """The compiled level and its local vis and light, for every test to compare with."""
    result = compiled_corpus(LEVEL)
    folder = tmp_path_factory.mktemp("cluster")
    bsp = folder / "level.bsp"
    shutil.copy(result.bsp_path, bsp)
    shutil.copy(result.bsp_path.with_suffix(".prt"), bsp.with_suffix(".prt"))
    unvised = bsp.read_bytes()
    vis.vis_bsp(bsp, threads=2, resume=False)
    vised = bsp.read_bytes()
    light_bsp(bsp)
    return {"folder": folder, "unvised": unvised, "vised": vised, "lit_bsp": bsp.read_bytes(),
            "lit": bsp.with_suffix(".lit").read_bytes(), "prt": bsp.with_suffix(".prt")}


def _fresh(level, tmp_path, data_key="unvised"):
    path = tmp_path / "level.bsp"
    path.write_bytes(level[data_key])
    shutil.copy(level["prt"], path.with_suffix(".prt"))
    return path


def _wait_for_two(cluster):
    cluster.client.wait_for_workers(2, timeout=60)


def test_vis_on_the_cluster_gives_the_local_bytes(cluster, level, tmp_path):
    _wait_for_two(cluster)
    path = _fresh(level, tmp_path)
    result = vis.vis_bsp(path, cluster=cluster, resume=False)
    assert path.read_bytes() == level["vised"]
    rows = dict(result.summary.rows)
    assert rows["cluster workers"] == "2"
    assert int(rows["cluster tasks"]) > 0


def test_light_on_the_cluster_gives_the_local_bytes(cluster, level, tmp_path):
    _wait_for_two(cluster)
    path = _fresh(level, tmp_path, "vised")
    result = light_bsp(path, cluster=cluster)
    assert path.read_bytes() == level["lit_bsp"]
    assert path.with_suffix(".lit").read_bytes() == level["lit"]
    assert dict(result.summary.rows)["cluster workers"] == "2"


class _KillOneWorker(Reporter):
    """Kills a worker process once half the full vis is done (when the workers hold the
    finished waves' rows too)."""

    def __init__(self, pids: list[int]) -> None:
        super().__init__()
        self.pids = pids
        self.killed = False
        self.total = 0
        self.done = 0

    def begin(self, step: str, total: int | None = None) -> None:
        super().begin(step, total)
        self.total, self.done = total or 0, 0

    def advance(self, n: int = 1) -> None:
        self.done += n
        if self._step == "full vis" and not self.killed and 2 * self.done >= self.total:
            os.kill(self.pids[0], signal.SIGKILL)
            self.killed = True
        super().advance(n)


def test_a_worker_killed_mid_vis_changes_nothing(cluster, level, tmp_path):
    _wait_for_two(cluster)
    pids = list(cluster.client.run(os.getpid).values())
    reporter = _KillOneWorker(pids)
    path = _fresh(level, tmp_path)
    vis.vis_bsp(path, cluster=cluster, resume=False, reporter=reporter)
    assert reporter.killed
    assert path.read_bytes() == level["vised"]
    # the killed worker is gone from the cluster (its nanny starts a new one)
    assert pids[0] not in cluster.client.run(os.getpid).values()


def test_shared_data_that_died_with_its_worker_is_sent_again(cluster):
    """Scattered data has no recipe: when its only holder dies, Dask cancels every task
    that needs it. The run must send it again and finish, not stop."""
    _wait_for_two(cluster)
    handle = cluster.share(np.arange(1000) * 3, broadcast=False)  # on one worker only
    holder = cluster.client.who_has([handle])[handle.key][0]
    os.kill(cluster.client.run(os.getpid, workers=[holder])[holder], signal.SIGKILL)
    deadline = time.monotonic() + 60
    while handle.status == "finished" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert handle.status == "cancelled"  # the cluster has lost it
    results = cluster.map(operator.getitem, [(i,) for i in range(40)], (handle,))
    assert sorted(results) == [3 * i for i in range(40)]
    assert handle.status == "finished"


def test_a_stopped_cluster_run_resumes_where_it_stopped(cluster, level, tmp_path):
    _wait_for_two(cluster)
    path = _fresh(level, tmp_path)
    with pytest.raises(Cancelled):
        vis.vis_bsp(path, cluster=cluster, resume=False, reporter=StopAfter(60))
    assert vis.state_path(path).exists()
    result = vis.vis_bsp(path, cluster=cluster)
    assert result.resumed_portals >= 60
    assert not vis.state_path(path).exists()
    assert path.read_bytes() == level["vised"]


def test_addresses():
    assert parse_address("local:3") == ("local", 3)
    assert parse_address("tcp://render1:8786") == ("remote", "tcp://render1:8786")
    for bad in ("local:0", "local:x", "render1:8786", "tcp://"):
        with pytest.raises(BrushworkError, match="--cluster"):
            parse_address(bad)


def test_bad_address_on_the_command_line(level, tmp_path, capsys):
    from brushwork.cli import main

    path = _fresh(level, tmp_path)
    assert main(["vis", str(path), "--cluster", "render1:8786"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0] and "tcp://HOST:PORT" in err[0]
    assert path.read_bytes() == level["unvised"]


class _Handle:
    def __init__(self, value) -> None:
        self.key, self.value = "handle", value


class _FlakyClient:
    """A client whose first scatters fail as they do when a worker dies mid-send."""

    def __init__(self, failures: int) -> None:
        self.failures = failures
        self.calls = 0

    def scatter(self, value, broadcast, hash):
        from distributed.comm.core import CommClosedError

        self.calls += 1
        if self.calls <= self.failures:
            raise CommClosedError("in <TCP (closed) ConnectionPool.update_data local=...>")
        return _Handle(value)

    def scheduler_info(self, n_workers=-1):
        return {"workers": {"tcp://127.0.0.1:1": {}}}


def _with_client(client) -> Cluster:
    c = Cluster.__new__(Cluster)
    c.address, c._local, c.client, c._sent = "local:2", None, client, {}
    return c


def test_a_share_broken_by_a_dying_worker_is_sent_again(monkeypatch):
    monkeypatch.setattr("brushwork.cluster.time.sleep", lambda s: None)
    client = _FlakyClient(failures=2)
    assert _with_client(client).share(b"portals").value == b"portals"
    assert client.calls == 3


def test_a_share_that_keeps_failing_is_one_error(monkeypatch):
    monkeypatch.setattr("brushwork.cluster.time.sleep", lambda s: None)
    client = _FlakyClient(failures=99)
    with pytest.raises(BrushworkError, match="could not send the level's data"):
        _with_client(client).share(b"portals")
    assert client.calls == 5
