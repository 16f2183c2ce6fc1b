"""A soak: a long storm with the run's processes sampled every minute, and the slopes per hour of what they hold.

Core objects: ``sample`` (every live process with a folder on its command
line: role, resident and private memory, open descriptors, threads),
``Sampler`` (a thread that samples every ``period`` seconds and appends a
JSON line per process to a file), ``slopes`` (per process that lived long
enough: the Theil-Sen slope per hour of each figure), ``LEAK_PER_HOUR``
and ``leaks`` (the slopes over the limits) and ``slope_table``.

A process is its pid: a module killed and restarted is a new process whose
figures start again, so each pid's figures are fitted on their own. The
first ``WARM_UP`` samples of a pid are left out (a process loads its code
and opens its sessions in its first minute), and a pid with fewer than
``MIN_SAMPLES`` samples after them, or fitted over less than
``MIN_MINUTES``, is listed but not judged (a descriptor opened once in a
minute is 60 an hour). The slope is Theil-Sen's, the median of the slopes
between every two samples, so a figure that steps up and back for a few
samples (a descriptor or thread held while a link re-forms) or steps once
is not a growth, and one that keeps growing is. A descriptor or thread count
that grows is a leak only above the most that a process of its kind held
at the start of its fit: a module restarted while its peers were away
opens their links as they come back. Private memory (USS: the pages no other process
maps) is judged rather than PSS, which rises when the processes sharing a
page die, though nothing was kept. The limits are
per process: a descriptor or thread left behind once a minute (one a
fault) is 60 an hour, and memory kept per episode, 1 KB at one episode a
second, is 3.5 MB an hour.
"""

import json
import os
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from coordinator.processes.process_stats import read_stats

WARM_UP = 2
"""Samples of each process left out of its fit."""
MIN_SAMPLES = 5
"""Samples after the warm-up a process needs to be judged."""
MIN_MINUTES = 10.0
"""Minutes after the warm-up a process needs to be judged."""
LEAK_PER_HOUR = {"rss_mb": 10.0, "uss_mb": 10.0, "fds": 5.0, "threads": 2.0}
"""A process whose figure grows faster than this per hour leaks."""
FIGURES = tuple(LEAK_PER_HOUR)
COUNTS = ("fds", "threads")
"""Figures a process holds a few of per link, bounded by its links."""


@dataclass(frozen=True, slots=True)
class Sample:
    """One process at one moment."""

    t: float
    """Seconds since the sampler started."""
    pid: int
    role: str
    """'coordinator', 'fork server' or 'module I', then the folder of the run it names."""
    rss_mb: float
    uss_mb: float
    """Private memory (Private_Clean + Private_Dirty of /proc/PID/smaps_rollup)."""
    fds: int
    """Open file descriptors (entries of /proc/PID/fd)."""
    threads: int


def _role(words: list[str]) -> str | None:
    """What a run's process is, from its command line words; None for any other process (a wrapper naming it)."""
    where = Path(next((words[k + 1] for k, w in enumerate(words[:-1]) if w in ("--run-dir", "--out")), "."))
    run = where.parent.name if where.name.startswith("run-") else where.name
    if "coordinator.core.zenoh_coordinator" in words:
        return f"coordinator {run}"
    if "coordinator.processes.fork_server" in words:
        return f"fork server {run}"
    if "module_node" in words and "--module" in words:
        return f"module {words[words.index('--module') + 1]} {run}"
    return None


def _kind(role: str) -> str:
    # _role's words without the module's index and the run: 'module 3 run-0' and 'module 4 run-0' are one kind
    words = role.split()
    return "module" if words[0] == "module" else " ".join(words[:-1])


def sample(folder: str, t: float) -> list[Sample]:
    """Every live coordinator, fork server and module process whose command line names folder, now."""
    from coordinator.processes.launcher import processes_mentioning

    out = []
    for pid in processes_mentioning(folder):
        stats = read_stats(pid)
        try:
            rollup = Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()
            uss_kb = sum(int(line.split()[1]) for line in rollup if line.startswith(("Private_Clean:", "Private_Dirty:")))
            fds = len(os.listdir(f"/proc/{pid}/fd"))
            words = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").replace("\0", " ").split()
        except OSError:
            continue  # gone meanwhile
        role = _role(words)
        if stats is not None and role is not None:
            out.append(Sample(round(t, 1), pid, role, round(stats.rss_kb / 1024, 2),
                              round(uss_kb / 1024, 2), fds, stats.threads))
    return out


class Sampler:
    """Samples every process naming folder every period seconds, into path (a JSON line each), until stopped.

    say(text): a progress line per round of samples."""

    def __init__(self, folder: Path, path: Path, period: float, say=lambda text: None):
        if not period > 0:
            raise ValueError(f"the sampling period must be positive, got {period:g}")
        self.folder, self.path, self.period, self.say = str(folder), path, period, say
        self.samples: list[Sample] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak sampler", daemon=True)

    def __enter__(self) -> "Sampler":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text("")
        self._t0 = time.monotonic()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            t = time.monotonic() - self._t0
            now = sample(self.folder, t)
            self.samples += now
            with self.path.open("a") as f:
                f.writelines(json.dumps(asdict(s)) + "\n" for s in now)
            self.say(f"soak: {t / 60:.0f} min, {len(now)} processes, "
                     f"RSS {sum(s.rss_mb for s in now):.0f} MB, {sum(s.fds for s in now)} descriptors, "
                     f"{sum(s.threads for s in now)} threads")


def read_samples(path: Path) -> list[Sample]:
    """The samples a Sampler wrote to path."""
    return [Sample(**json.loads(line)) for line in path.read_text().splitlines() if line]


def _slope_per_hour(ts: list[float], ys: list[float]) -> float:
    # Theil-Sen, not least squares: a count up for one sample is no growth (the module's docstring)
    from scipy.stats import theilslopes

    return float(theilslopes(ys, ts).slope) * 3600


def slopes(samples: list[Sample]) -> list[dict]:
    """Per pid, in order of first sight: role, samples, minutes fitted, first and last of each figure, slope per hour.

    'judged' is False for a pid with fewer than MIN_SAMPLES samples after WARM_UP, or fitted over less than
    MIN_MINUTES (its slopes are None)."""
    by_pid: dict[int, list[Sample]] = {}
    for s in samples:
        by_pid.setdefault(s.pid, []).append(s)
    rows = []
    for pid, series in by_pid.items():
        fit = series[WARM_UP:]
        minutes = (fit[-1].t - fit[0].t) / 60 if fit else 0.0
        judged = len(fit) >= MIN_SAMPLES and minutes >= MIN_MINUTES
        row = {"pid": pid, "role": series[0].role, "samples": len(series), "judged": judged,
               "minutes": round(minutes, 1)}
        for name in FIGURES:
            values = [getattr(s, name) for s in fit] or [getattr(series[-1], name)]
            row[name] = (values[0], values[-1])
            row[f"{name}_per_h"] = _slope_per_hour([s.t for s in fit], values) if judged else None
        rows.append(row)
    return rows


def leaks(rows: list[dict]) -> list[str]:
    """'role: figure +slope/h' for every judged process whose figure grows faster than LEAK_PER_HOUR.

    A count (COUNTS) is a leak only once it is above the most that any process of its kind held when its fit
    began: a module started while its peers are away opens their links as they come back, up to what a fully
    linked one holds, and that is not a leak however steep its slope over a few minutes."""
    ceiling: dict[tuple[str, str], float] = {}
    for r in rows:
        for name in COUNTS:
            key = (_kind(r["role"]), name)
            ceiling[key] = max(ceiling.get(key, r[name][0]), r[name][0])
    return [f"{r['role']} (pid {r['pid']}): {name} {r[f'{name}_per_h']:+.1f}/h" for r in rows if r["judged"]
            for name, limit in LEAK_PER_HOUR.items() if r[f"{name}_per_h"] > limit
            and (name not in COUNTS or r[name][1] > ceiling[_kind(r["role"]), name])]


def slope_table(rows: list[dict]) -> str:
    """A line per process: its figures first and last, and their slopes per hour."""
    head = ("process", "pid", "samples", "min", "RSS MB", "/h", "USS MB", "/h", "fds", "/h", "threads", "/h")
    body = []
    for r in rows:
        line = [r["role"], str(r["pid"]), str(r["samples"]), f"{r['minutes']:.0f}"]
        for name in FIGURES:
            first, last = r[name]
            line.append(f"{first:g} -> {last:g}")
            slope = r[f"{name}_per_h"]
            line.append("-" if slope is None else f"{slope:+.2f}")
        body.append(line)
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(x.ljust(w) for x, w in zip(line, widths)) for line in (head, *body)]
    limits = ", ".join(f"{k} {v:g}" for k, v in LEAK_PER_HOUR.items())
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:],
                      f"(a leak: a slope above {limits} per hour, in a process with {MIN_SAMPLES} samples or more "
                      f"over {MIN_MINUTES:g} minutes or more after its first {WARM_UP})"])
