"""Memory and threads of a run's module processes, read from /proc (coordinator.processes.process_stats)."""

import os
import subprocess
import sys

import pytest

from coordinator.processes import process_stats as ps


def test_this_process_reads_back_its_own_status():
    s = ps.read_stats(os.getpid())
    assert s.pid == os.getpid()
    assert 0 < s.pss_kb <= s.rss_kb
    assert s.threads >= 1


@pytest.mark.slow
def test_a_gone_process_reads_as_none():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(30)
    assert ps.read_stats(p.pid) is None


@pytest.mark.slow
def test_the_module_processes_of_a_run_are_found_by_its_id_and_kept_at_their_largest(run_id):
    # A stand-in module: its command line names module_node and the run id, as a real one's does.
    code = "import sys, time; sys.stdout.write('up\\n'); sys.stdout.flush(); time.sleep(60)"
    mine = subprocess.Popen([sys.executable, "-c", code, ps.MODULE_MARK, "--run-id", run_id], stdout=subprocess.PIPE)
    other = subprocess.Popen([sys.executable, "-c", code, "--run-id", run_id], stdout=subprocess.PIPE)
    try:
        assert mine.stdout.readline() == b"up\n" and other.stdout.readline() == b"up\n"
        found = ps.module_stats(run_id)
        assert [s.pid for s in found] == [mine.pid]
        sampler = ps.ModuleSampler(run_id)
        assert sampler.summary() is None
        sampler(1)
        sampler._largest[mine.pid] = ps.ProcessStats(mine.pid, 10**7, 10**7, 99)  # an earlier, larger sample
        sampler(2)
        summary = sampler.summary()
        assert (summary.processes, summary.threads, summary.rss_mb) == (1, 99, pytest.approx(10**7 / 1024))
    finally:
        for p in (mine, other):
            p.kill()
            p.wait(30)


def test_summary_and_capacity():
    stats = [ps.ProcessStats(1, 40 * 1024, 20 * 1024, 5), ps.ProcessStats(2, 60 * 1024, 30 * 1024, 7),
             ps.ProcessStats(3, 50 * 1024, 25 * 1024, 6)]
    s = ps.summarise(stats)
    assert (s.processes, s.rss_mb, s.rss_max_mb, s.pss_mb, s.threads, s.threads_max) == (3, 50, 60, 25, 6, 7)
    assert ps.capacity(s, total_mb=1000) == 40
    assert ps.summarise([]) is None
    assert ps.memory_total_mb() > 0
