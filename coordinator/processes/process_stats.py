"""What a run's processes hold: resident memory and threads, read from /proc (Linux).

Core objects: ``ProcessStats`` (one process: RSS, PSS, threads),
``read_stats`` (one pid), ``read_cpu`` (one pid's CPU seconds), ``module_stats`` (every module process of a run,
found by its run id on the command line), ``Summary`` / ``summarise`` (the
medians and maxima ``dgaps bench zenoh`` prints), ``ModuleSampler`` (a
``launch_run`` progress callback that samples them after every episode),
``CpuSampler`` (one that reads the CPU all of a run's processes have used
after every episode) and ``capacity`` (how many module processes this machine's memory holds).

RSS counts every page a process has in memory, shared libraries included
in full; PSS divides each shared page among the processes that map it, so
N modules need about N x PSS, the figure ``capacity`` uses.
"""

import statistics
from dataclasses import dataclass
from pathlib import Path

MODULE_MARK = "module_node"
"""A module process's command line names its package (``python -m module_node``)."""


@dataclass(frozen=True, slots=True)
class ProcessStats:
    """One process's memory and threads at one moment."""

    pid: int
    """Its process id."""
    rss_kb: int
    """Resident set size (VmRSS), kB."""
    pss_kb: int
    """Proportional set size (shared pages divided among their users), kB."""
    threads: int
    """Threads (the Threads line of /proc/PID/status)."""


def _field(text: str, name: str) -> int:
    for line in text.splitlines():
        if line.startswith(name + ":"):
            return int(line.split()[1])
    raise ValueError(f"no {name} line")


def read_stats(pid: int) -> ProcessStats | None:
    """pid's stats now; None if it is gone (or its /proc entry cannot be read)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        rollup = Path(f"/proc/{pid}/smaps_rollup").read_text()
        return ProcessStats(pid, _field(status, "VmRSS"), _field(rollup, "Pss"), _field(status, "Threads"))
    except (OSError, ValueError):
        return None


def read_cpu(pid: int) -> float | None:
    """CPU seconds pid's live threads have run so far (/proc/PID/task/*/schedstat, ns); None if it is gone.

    Nanoseconds, where /proc/PID/stat counts clock ticks (10 ms): a short
    pattern's CPU is a few ticks per process."""
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return None
    total = 0
    for task in tasks:
        try:
            total += int((task / "schedstat").read_text().split()[0])
        except OSError:
            pass  # a thread that ended meanwhile
    return total / 1e9


def module_stats(run_id: str) -> list[ProcessStats]:
    """The stats of every live module process of the run with this id."""
    from coordinator.processes.launcher import processes_mentioning

    return [s for s in map(read_stats, processes_mentioning(run_id, MODULE_MARK)) if s is not None]


@dataclass(frozen=True, slots=True)
class Summary:
    """Module processes of one run: medians and maxima."""

    processes: int
    """How many were measured."""
    rss_mb: float
    """Median RSS, MB."""
    rss_max_mb: float
    """Largest RSS, MB."""
    pss_mb: float
    """Median PSS, MB."""
    threads: int
    """Median thread count."""
    threads_max: int
    """Largest thread count."""


def summarise(stats: list[ProcessStats]) -> Summary | None:
    """Medians and maxima of stats (None if empty)."""
    if not stats:
        return None
    rss = [s.rss_kb / 1024 for s in stats]
    threads = [s.threads for s in stats]
    return Summary(len(stats), statistics.median(rss), max(rss), statistics.median(s.pss_kb / 1024 for s in stats),
                   int(statistics.median(threads)), max(threads))


def memory_total_mb() -> float:
    """This machine's memory (MemTotal), MB."""
    return _field(Path("/proc/meminfo").read_text(), "MemTotal") / 1024


def capacity(summary: Summary, total_mb: float | None = None) -> int:
    """Module processes of this size that fit in the machine's memory (total_mb; default MemTotal)."""
    return int((memory_total_mb() if total_mb is None else total_mb) // max(summary.pss_mb, 1e-9))


class ModuleSampler:
    """A ``launch_run`` progress callback: the run's module processes sampled after every episode, each at its largest."""

    def __init__(self, run_id: str):
        self.run_id = run_id
        self._largest: dict[int, ProcessStats] = {}

    def __call__(self, episodes: int) -> None:
        for s in module_stats(self.run_id):
            old = self._largest.get(s.pid, s)
            self._largest[s.pid] = ProcessStats(s.pid, max(s.rss_kb, old.rss_kb), max(s.pss_kb, old.pss_kb),
                                                max(s.threads, old.threads))

    def summary(self) -> Summary | None:
        """What was sampled (None before the first episode)."""
        return summarise(list(self._largest.values()))


class CpuSampler:
    """A ``launch_run`` progress callback: as episodes are done, the CPU seconds every process of the run has used.

    ``cpu[k]``: the sum over the run's processes (found by its run id on
    their command lines: coordinator, fork server, modules) once k episodes
    were done; the difference of two entries is what the episodes between
    them cost, start-up and shutdown left out."""

    def __init__(self, run_id: str):
        self.run_id = run_id
        self.cpu: dict[int, float] = {}
        self._done = 0

    def __call__(self, episodes: int) -> None:
        from coordinator.processes.launcher import processes_mentioning

        self._done += episodes
        self.cpu[self._done] = sum(c for c in map(read_cpu, processes_mentioning(self.run_id)) if c is not None)
