"""Soaks (``dgaps faults --storm K --sample-every S``): the slopes, the leak verdict, and a short soak on real processes."""

import json
from dataclasses import replace

import pytest

from coordinator.cli.main import main
from coordinator.faults.soak import LEAK_PER_HOUR, MIN_MINUTES, WARM_UP, Sample, leaks, read_samples, slopes
from coordinator.processes.launcher import processes_mentioning


def _series(pid: int, role: str, minutes: int, fds_per_min: float = 0.0, rss_per_min: float = 0.0) -> list[Sample]:
    return [Sample(60.0 * k, pid, role, 100 + rss_per_min * k, 50.0, 20 + int(fds_per_min * k), 8)
            for k in range(minutes)]


def test_a_descriptor_left_behind_every_minute_is_a_leak_and_a_flat_process_is_not():
    samples = _series(1, "module 0 x", 30, fds_per_min=1) + _series(2, "module 1 x", 30)
    rows = {r["pid"]: r for r in slopes(samples)}
    assert rows[1]["fds_per_h"] == pytest.approx(60.0)
    assert rows[2]["fds_per_h"] == 0.0 and rows[2]["rss_mb_per_h"] == 0.0
    assert leaks(list(rows.values())) == ["module 0 x (pid 1): fds +60.0/h"]


def test_memory_growing_past_the_limit_is_a_leak_and_the_warm_up_is_left_out():
    grow = LEAK_PER_HOUR["rss_mb"] / 60 * 2  # twice the limit, per minute
    start = [Sample(0.0, 3, "coordinator x", 10.0, 5.0, 3, 1)]  # the first sample: before the process loaded its code
    series = start + _series(3, "coordinator x", 20, rss_per_min=grow)[1:]
    [row] = slopes(series)
    assert row["rss_mb_per_h"] == pytest.approx(2 * LEAK_PER_HOUR["rss_mb"])
    assert row["fds_per_h"] == 0.0  # the jump from 3 descriptors at start is in the warm-up
    assert leaks([row]) == [f"coordinator x (pid 3): rss_mb {2 * LEAK_PER_HOUR['rss_mb']:+.1f}/h"]


def test_a_count_up_for_one_sample_is_not_a_leak_and_a_staircase_is():
    spike = [replace(s, threads=s.threads + 2) if k == 16 else s
             for k, s in enumerate(_series(5, "module 3 x", 18))]  # least squares: +2.3 an hour
    [row] = slopes(spike)
    assert row["judged"] and row["threads_per_h"] == 0.0 and leaks([row]) == []
    # 0.5 MB every 3 minutes: 10 MB an hour
    stairs = [replace(s, rss_mb=s.rss_mb + 0.5 * (k // 3)) for k, s in enumerate(_series(6, "module 4 x", 30))]
    [row] = slopes(stairs)
    assert row["rss_mb_per_h"] == pytest.approx(10.0, rel=0.1)


def test_a_module_opening_its_links_as_peers_return_is_no_leak_and_past_a_fully_linked_one_it_is():
    linked = [replace(s, fds=41) for s in _series(7, "module 0 x", 30)]  # fully linked, flat
    rejoining = [replace(s, fds=26 + k // 3)
                 for k, s in enumerate(_series(8, "module 1 x", 16))]  # restarted with its peers away: 26 -> 30
    leaking = [replace(s, fds=41 + k // 5)
               for k, s in enumerate(_series(9, "module 2 x", 30))]  # 41 -> 46, one more every 5 minutes
    rows = {r["pid"]: r for r in slopes(linked + rejoining + leaking)}
    assert rows[8]["fds_per_h"] > LEAK_PER_HOUR["fds"] and rows[9]["fds_per_h"] > LEAK_PER_HOUR["fds"]
    assert leaks(list(rows.values())) == [f"module 2 x (pid 9): fds {rows[9]['fds_per_h']:+.1f}/h"]
    assert leaks([rows[8]]) == [f"module 1 x (pid 8): fds {rows[8]['fds_per_h']:+.1f}/h"]  # none fully linked


def test_a_short_lived_process_is_listed_but_not_judged():
    [row] = slopes(_series(4, "module 2 x", WARM_UP + int(MIN_MINUTES), fds_per_min=10))
    assert not row["judged"] and row["fds_per_h"] is None and leaks([row]) == []
    [row] = slopes(_series(4, "module 2 x", WARM_UP + int(MIN_MINUTES) + 1, fds_per_min=10))
    assert row["judged"] and row["fds_per_h"] == pytest.approx(600.0)


@pytest.mark.slow
def test_a_short_soak_samples_every_process_of_the_run(tmp_path, capsys):
    out = tmp_path / "soak"
    rc = main(["faults", "locomotion-15", "--modules", "6", "--episodes", "120", "--set", "episode.steps=15",
               "--set", "learning.alpha_start=0.5", "--set", "learning.alpha_end=0.5", "--storm", "8",
               "--condition", "agree-end", "--out", str(out), "--sample-every", "0.25", "--json"])
    [row] = json.loads(capsys.readouterr().out)
    assert row["finished"] and row["episodes_once"] and row["learned_only_taking_part"], row
    roles = {s.role.split()[0] for s in read_samples(out / "samples.jsonl")}
    assert roles == {"coordinator", "fork", "module"}
    assert all(r["fds"][0] > 0 and r["threads"][0] > 0 and r["uss_mb"][0] > 0 for r in row["slopes"])
    # The run's length follows the machine's speed; a quarter-second cadence samples a module several times either way.
    assert max(r["samples"] for r in row["slopes"] if r["role"].startswith("module")) >= 4
    assert not any(r["judged"] for r in row["slopes"])  # a minute or two: too short to judge a slope per hour
    assert rc == 0 and row["leaks"] == []
    assert processes_mentioning(str(out)) == []


def test_sample_every_needs_a_storm(tmp_path, capsys):
    assert main(["faults", "locomotion-15", "--sample-every", "60", "--out", str(tmp_path)]) == 2
    assert "--sample-every samples a storm" in capsys.readouterr().err
    assert main(["faults", "locomotion-15", "--storm", "3", "--sample-every", "0", "--out", str(tmp_path)]) == 2
    assert "--sample-every must be positive" in capsys.readouterr().err
