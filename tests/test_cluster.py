"""Grids on a real Dask cluster: same files as the process pool, resume, a worker killed mid-grid, bad addresses."""

import os
import signal
import threading
import time
from pathlib import Path

import pytest
from distributed import Client, LocalCluster

from coordinator.cli.main import main

pytestmark = pytest.mark.slow

GRID = """
[experiment]
name = "grid"
scenarios = ["locomotion-15"]
runs = 2
episodes = {episodes}
trials = 2

[[conditions]]
label = "dgaps"
condition = "dgaps"

[[conditions]]
label = "central"
condition = "central"
learning = {{ alpha_start = 0.05 }}
"""

RUN_FILES = ("metrics.csv", "theta.npy")


def _spec(tmp_path: Path, episodes: int) -> Path:
    spec = tmp_path / f"grid-{episodes}.toml"
    spec.write_text(GRID.format(episodes=episodes))
    return spec


def _run_files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.glob("*/*/run-*/*")) if p.name in RUN_FILES}


@pytest.fixture(scope="module")
def cluster():
    """A scheduler and two single-threaded worker processes on loopback (each worker under a nanny)."""
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c:
        yield c


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[int, dict[str, bytes]]:
    """The grids' run files from the default process pool, by episode budget."""
    base = tmp_path_factory.mktemp("pool")
    out = {}
    for episodes in (200, 3000):
        spec = _spec(base, episodes)
        assert main(["experiment", str(spec), "--out", str(base / str(episodes)), "--workers", "1"]) == 0
        out[episodes] = _run_files(base / str(episodes))
        assert len(out[episodes]) == 8
    return out


def test_cluster_grid_writes_the_same_files_and_resumes(tmp_path, cluster, reference, capfd):
    out = tmp_path / "dask"
    spec = _spec(tmp_path, 200)
    assert main(["experiment", str(spec), "--out", str(out), "--cluster", cluster.scheduler_address]) == 0
    assert _run_files(out) == reference[200]
    err = capfd.readouterr().err
    assert "2 cells: 800/800 ep (100 %)" in err  # the progress line, off a terminal
    # Resumed: nothing is submitted, no run file is rewritten.
    before = {p: p.stat().st_mtime_ns for p in out.glob("*/*/run-*/metrics.csv")}
    assert main(["experiment", str(spec), "--out", str(out), "--cluster", cluster.scheduler_address, "--resume"]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/*/run-*/metrics.csv")} == before
    assert "2 cells:" not in capfd.readouterr().err


def test_cluster_local_starts_its_own_workers(tmp_path, reference):
    out = tmp_path / "local"
    assert main(["experiment", str(_spec(tmp_path, 200)), "--out", str(out), "--cluster", "local",
                 "--workers", "2"]) == 0
    assert _run_files(out) == reference[200]


def test_a_worker_killed_mid_grid_loses_nothing(tmp_path, cluster, reference):
    out = tmp_path / "killed"
    spec = _spec(tmp_path, 3000)
    codes = []
    grid = threading.Thread(target=lambda: codes.append(
        main(["experiment", str(spec), "--out", str(out), "--cluster", cluster.scheduler_address])))
    with Client(cluster.scheduler_address) as watcher:
        pids = watcher.run(os.getpid)
        grid.start()
        deadline = time.monotonic() + 120
        busy = {}
        while not busy and time.monotonic() < deadline:
            busy = {w: keys for w, keys in watcher.processing().items() if keys}
            time.sleep(0.05)
        assert busy, "no task reached a worker"
        time.sleep(0.3)  # well into the task's first chunks of episodes
        victim = next(iter(busy))
        finished_before = set(_run_files(out))
        os.kill(pids[victim], signal.SIGKILL)
        grid.join(timeout=240)
        assert not grid.is_alive()
        # The nanny started a new worker process in place of the killed one.
        assert pids[victim] not in watcher.run(os.getpid).values()
    assert codes == [0]
    assert len(finished_before) < 8  # some run was in flight when its worker died
    assert _run_files(out) == reference[3000]


@pytest.mark.parametrize("address, names", [("nope", "missing port"), ("tcp://127.0.0.1:1", "Timed out")])
def test_a_scheduler_that_is_not_there_is_one_error(tmp_path, capsys, address, names, monkeypatch):
    monkeypatch.setattr("coordinator.runs.cluster.CONNECT_TIMEOUT_S", 1.0)
    assert main(["experiment", str(_spec(tmp_path, 200)), "--out", str(tmp_path / "o"), "--cluster", address]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and address in err[0] and names in err[0]
