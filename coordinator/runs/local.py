"""Runs of the in-process engine spread over worker processes, with one progress display.

Core object: ``run_local_runs`` (the given run indices into a run
directory). Each worker runs whole learning runs and reports progress on a
queue, so one progress display in the parent shows all of them; a run's
files are written by the worker that ran it.
"""

import multiprocessing as mp
import time
from pathlib import Path

from scenarios.loader import Scenario

POLL_S = 0.1
"""How often the parent looks for finished runs and progress."""

_progress_queue = None


def _init_worker(queue) -> None:
    global _progress_queue
    _progress_queue = queue


def _one_run(scenario: Scenario, condition: str, seed: int, run: int, out: Path) -> int:
    from coordinator import results
    from coordinator.engine.local import run_local

    result = run_local(scenario, condition, seed=seed, run=run,
                       progress=lambda dx: _progress_queue.put(dx) if _progress_queue is not None else None)
    results.write_run(out, run, result)
    return run


def _pooled(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path, workers: int, bar) -> None:
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    pool = ctx.Pool(workers, initializer=_init_worker, initargs=(queue,))
    try:
        pending = [pool.apply_async(_one_run, (scenario, condition, seed, r, out)) for r in runs]
        while pending:
            while not queue.empty():
                bar.episodes(queue.get())
            for job in [j for j in pending if j.ready()]:
                job.get()  # a failed run stops the others
                pending.remove(job)
            time.sleep(POLL_S)
        while not queue.empty():
            bar.episodes(queue.get())
        pool.close()
    finally:
        # On success the workers are idle; on error or interrupt they are
        # stopped mid-run (their finished runs are already on disk).
        pool.terminate()
        pool.join()


def run_local_runs(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path,
                   workers: int | None = None, label: str | None = None) -> None:
    """Run the given run indices of the local engine into out, with one progress display."""
    from coordinator import results
    from coordinator.engine.local import run_local
    from coordinator.progress import Progress

    workers = max(1, min(workers or mp.cpu_count(), len(runs)))
    bar = Progress(scenario.episode.episodes * len(runs), label or condition)
    try:
        if workers > 1:
            _pooled(scenario, condition, seed, runs, out, workers, bar)
            return
        for r in runs:
            results.write_run(out, r, run_local(scenario, condition, seed=seed, run=r, progress=bar.episodes))
    finally:
        bar.close()
