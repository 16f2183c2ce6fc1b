"""Learning runs on a Dask distributed cluster: every (cell, run) one task.

Core objects (behind the ``--cluster ADDRESS|local`` flag of ``dgaps
experiment`` and ``dgaps sweep``): ``RunTask`` (one learning run and
the directory its files go to), ``learn`` (the task body, run on a worker),
``open_cluster`` (a client for a scheduler address, or a ``LocalCluster`` of
worker processes for ``local``) and ``run_on_cluster`` (submit the tasks,
write each run's files as its result arrives, show progress).

Why the client writes the files: a worker sends back the run's result (its
metrics and final parameters, a few MB at the thesis's budget), so the workers
need no disk shared with the client, and the run directory is written by the
same ``coordinator.results.write_run`` as without a cluster. A run is
computed from its seed alone, so the same seeds give the same files whichever
worker ran it. A worker lost mid-task (killed, its machine gone) is noticed by
the scheduler, which gives the task to another worker (Dask's
``distributed.scheduler.allowed-failures``, 3 by default); the run then
starts again from episode 0 and gives the same result. Finished runs are on
disk as soon as they arrive, so an interrupted grid loses only the runs in
flight, and the next invocation (``--resume``) submits only the runs still missing.

Progress: each task logs its episode count and the chunk's dx to the
scheduler (topic ``dgaps-progress``) after every chunk of episodes; the
client subscribes and shows the sum over tasks as one ``Progress`` (a bar
on a terminal, a periodic line off one). A task that starts again after a
lost worker reports from 0 again; only episodes past those already shown
count, so no run is counted twice.
"""

import threading
import time
from dataclasses import dataclass
from pathlib import Path

from coordinator.errors import UserError
from scenarios.loader import Scenario

TOPIC = "dgaps-progress"
"""The scheduler event topic of the tasks' episode counts."""
POLL_S = 0.5
"""How often the client looks for finished tasks and redraws progress."""
CONNECT_TIMEOUT_S = 10.0
"""How long the client tries to reach a scheduler address before giving up."""


@dataclass(frozen=True, slots=True)
class RunTask:
    """One learning run of a grid."""

    scenario: Scenario
    """The scenario as the run learns in it (budget and overrides applied)."""
    condition: str
    """The learning condition."""
    seed: int
    """Root seed of the run's streams."""
    run: int
    """The run index (its streams' spawn key)."""
    out: Path
    """The run directory (on the client) that run-<run>/ goes into."""

    @property
    def tag(self) -> str:
        return f"{self.out}/run-{self.run}"


def learn(task: RunTask):
    """The task body: the run on the engine (a RunResult), its episode count logged as it goes."""
    from distributed import get_worker

    from coordinator.engine.local import run_local

    worker = get_worker()
    done = 0

    def report(dx) -> None:
        nonlocal done
        done += len(dx)
        worker.log_event(TOPIC, {"tag": task.tag, "episodes": done, "dx": [float(v) for v in dx]})

    return run_local(task.scenario, task.condition, seed=task.seed, run=task.run, progress=report)


def open_cluster(address: str, workers: int | None = None):
    """(client, cluster): a Client of the scheduler at address, or of a new LocalCluster for 'local'.

    cluster is None for an address (the scheduler belongs to someone else);
    the caller closes the client, then the cluster.
    """
    from distributed import Client, LocalCluster

    if address == "local":
        # One single-threaded worker process per core: the engine's kernels hold the GIL.
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
        return Client(cluster), cluster
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S), None
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"--cluster {address}: no Dask scheduler reached ({type(exc).__name__}: {exc})") from None


def run_on_cluster(tasks: list[RunTask], address: str, workers: int | None = None, label: str = "grid") -> None:
    """Run the tasks on the cluster at address ('local': a LocalCluster); each run's files are written on arrival."""
    if not tasks:
        return
    from coordinator import results
    from coordinator.progress import Progress

    client, cluster = open_cluster(address, workers)
    seen: dict[str, int] = {}  # episodes of each task shown so far
    events: list[dict] = []  # filled on the client's event-loop thread, drained here
    lock = threading.Lock()

    def on_progress(event) -> None:
        with lock:
            events.append(event[1])

    def show() -> None:
        with lock:
            batch = events[:]
            events.clear()
        for msg in batch:
            new = msg["episodes"] - seen.get(msg["tag"], 0)  # a restarted task repeats episodes already shown
            if new > 0:
                seen[msg["tag"]] = msg["episodes"]
                bar.episodes(msg["dx"][-new:])

    bar = Progress(sum(t.scenario.episode.episodes for t in tasks), label)
    by_future = {}
    try:
        client.subscribe_topic(TOPIC, on_progress)
        by_future = {client.submit(learn, t, pure=False): t for t in tasks}
        pending = set(by_future)
        while pending:
            time.sleep(POLL_S)
            done = {f for f in pending if f.done()}
            pending -= done
            for future in done:
                task = by_future[future]
                result = future.result()  # a failed run raises here
                results.write_run(task.out, task.run, result)
                show()
                rest = task.scenario.episode.episodes - seen.get(task.tag, 0)  # events still in flight
                if rest > 0:
                    seen[task.tag] = task.scenario.episode.episodes
                    bar.episodes(result.dx[-rest:])
            show()
    finally:
        bar.close()
        try:
            client.unsubscribe_topic(TOPIC)
            for future in by_future:  # on error or interrupt: the runs in flight stop
                future.cancel()
        finally:
            client.close(timeout=10)
            if cluster is not None:
                cluster.close(timeout=10)
