"""The zenoh floor of ``dgaps bench zenoh``: plain zenoh-python, every pattern timed, every process stopped.

``coordinator/rigs/zenoh_floor.py`` runs as a script with real zenoh sessions on
loopback (a free port, a random run id in the keys): the hub spawns its
peers, times start-up, the two step patterns and exchange rounds on a face
graph, and prints one JSON line. No timing is asserted, only that every
pattern ran and left no process behind.
"""

import ast
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from coordinator.cli.main import main
from coordinator.processes.launcher import processes_mentioning
from protocol.transport_zenoh import free_loopback_endpoint

pytestmark = pytest.mark.timeout(180)

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("coordinator", "module_node", "protocol", "scenarios", "tests", "examples")
"""The project's Python folders (not a venv inside the checkout)."""
FLOOR = Path(importlib.util.find_spec("coordinator.rigs.zenoh_floor").origin)


@pytest.mark.slow
def test_the_floor_times_every_pattern_and_stops_its_peers():
    endpoint = free_loopback_endpoint()
    done = subprocess.run([sys.executable, str(FLOOR), "hub", "--listen", endpoint, "--graph", "1;0,2;1",
                           "--steps", "20", "--reasks", "1.5", "--rounds", "5", "--exchanges", "2",
                           "--share-bytes", "3000", "--deadline", "120"],
                          stdout=subprocess.PIPE, text=True, timeout=150)
    assert done.returncode == 0
    got = json.loads(done.stdout.strip().splitlines()[-1])
    assert got["modules"] == 3
    for key in ("startup_s", "step_ms", "sequential_ms", "round_ms"):
        assert got[key] > 0, key
    assert got["sequential_reasks"] == 1.5  # 30 re-asks over 20 steps, spread evenly
    assert processes_mentioning(endpoint) == []  # the peers connected to it are gone


@pytest.mark.slow
def test_with_peer_work_each_peer_main_thread_spends_at_least_that_per_message_it_takes_in():
    endpoint = free_loopback_endpoint()
    work_us, steps = 400.0, 20
    done = subprocess.run([sys.executable, str(FLOOR), "hub", "--listen", endpoint, "--graph", "1;0,2;1",
                           "--steps", str(steps), "--rounds", "5", "--exchanges", "1", "--share-bytes", "300",
                           "--peer-work-us", str(work_us), "--deadline", "120"],
                          stdout=subprocess.PIPE, text=True, timeout=150)
    assert done.returncode == 0
    got = json.loads(done.stdout.strip().splitlines()[-1])
    # A step: each of the 3 peers takes in one broadcast; a round: each takes in its neighbours' 4 shares in all.
    assert got["step_threads_ms"]["peer main"] >= 3 * work_us / 1e3
    assert got["round_threads_ms"]["peer main"] >= 4 * work_us / 1e3
    assert processes_mentioning(endpoint) == []


@pytest.mark.slow
def test_negative_peer_work_is_refused_by_name():
    done = subprocess.run([sys.executable, str(FLOOR), "hub", "--listen", "tcp/127.0.0.1:1", "--graph", "1;0",
                           "--peer-work-us", "-5"], stderr=subprocess.PIPE, text=True, timeout=60)
    assert done.returncode == 2
    assert "work per message must be non-negative" in done.stderr


def _imported(path) -> list[str]:
    """The modules a file imports (``from . import x``: '')."""
    return [n for node in ast.walk(ast.parse(path.read_text()))
            for n in ([a.name for a in node.names] if isinstance(node, ast.Import)
                      else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])]


@pytest.mark.slow
def test_only_the_transport_the_router_and_the_floor_import_zenoh_and_the_floor_imports_no_dgaps_code():
    importing = {str(path.relative_to(ROOT)) for d in PACKAGES for path in (ROOT / d).rglob("*.py")
                 if any(n.split(".")[0] == "zenoh" for n in _imported(path))}
    # tests/conftest.py wraps zenoh.open so that a fast-tier test opening a session fails; it opens none itself.
    assert importing == {"protocol/transport_zenoh.py", "protocol/router.py", "coordinator/rigs/zenoh_floor.py",
                         "tests/conftest.py"}
    tops = {n.split(".")[0] for n in _imported(FLOOR)}
    assert tops <= set(sys.stdlib_module_names) | {"zenoh"}


@pytest.mark.parametrize("argv,needle", [
    (["bench", "zenoh", "--modules", "1"], "--modules must be at least 2"),
    (["bench", "zenoh", "--rounds", "0"], "--rounds must be at least 1"),
    (["bench", "zenoh", "--episodes", "0"], "--episodes must be at least 1"),
    (["bench", "cpu", "--modules", "1"], "--modules must be at least 2"),
    (["bench", "cpu", "--floor-rounds", "0"], "--floor-rounds must be at least 1"),
])
def test_bench_zenoh_and_bench_cpu_bad_input_is_one_line_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and needle in err


@pytest.mark.slow
def test_bench_cpu_sets_each_pattern_beside_its_floor_and_the_cores_work(capsys, tmp_path):
    assert main(["bench", "cpu", "--modules", "4", "--episodes", "30", "--floor-steps", "200", "--floor-rounds", "100",
                 "--record", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line for line in out if line.startswith(("synchronous step", "sequential step", "exchange round"))]
    assert len(rows) == 3, out
    for row in rows:
        ours, floor, cores, bound, ratio, over_bound = map(float, row.split()[-6:])
        assert ours > 0 and floor > 0 and cores > 0, row
        assert bound == pytest.approx((floor + cores) / floor, rel=0.05, abs=0.02) and bound > 1, row
        assert ratio == pytest.approx(ours / floor, rel=0.05, abs=0.02), row
        assert over_bound == pytest.approx(ours / (floor + cores), rel=0.05, abs=0.02), row
    assert processes_mentioning("dgaps-bench-cpu-") == []
    # The record holds the figures the table printed, with the command line that made them.
    (path,) = tmp_path.glob("cpu-*.json")
    record = json.loads(path.read_text())
    assert record["bench"] == "cpu" and record["command"][:3] == ["dgaps", "bench", "cpu"]
    patterns = record["figures"]["patterns"]
    assert len(patterns) == 3 and record["figures"]["modules"] == 4
    for row, p in zip(rows, patterns.values()):
        ours, floor, cores = map(float, row.split()[-6:-3])
        assert (round(p["dgaps_ms"], 2), round(p["floor_ms"], 2), round(p["cores_ms"], 2)) == (ours, floor, cores)
        assert row.startswith(p["label"])
