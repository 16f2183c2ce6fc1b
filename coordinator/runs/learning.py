"""The whole of ``dgaps run`` once its flags are read: claim the directory, run what is missing, write the tables.

Core objects: ``learning_run`` (R runs of a scenario on the in-process
engine or over zenoh into a run directory, then metrics.csv, summary.json,
the learning curve and, if asked, TensorBoard files) and ``Learned`` (what
it did, for the line the command prints). A zenoh run's failure is the
launcher's ``LaunchError`` (``CoordinatorKilled`` when the fault plan killed
the coordinator: continue with resume).
"""

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from coordinator.errors import UserError
from coordinator.runs.claim import RunPlan, claim_out
from coordinator.runs.summary import summarize
from scenarios.loader import Scenario


@dataclass(frozen=True, slots=True)
class Learned:
    """What a learning run command did."""

    summary: dict
    """The run directory's summary.json."""
    runs: list[int]
    """Every run of the directory."""
    kept: int
    """Runs found finished and kept (resume)."""
    wall_s: float
    """Seconds the runs took."""


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def _over_zenoh(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path, options, resume: bool,
                say: Callable[[str], None], warn: Callable[[str], None]) -> tuple[list[int], dict]:
    """(runs done, the summary's zenoh part): the runs still to do over zenoh, resumed where they can be."""
    from coordinator.runs.over_zenoh import report_lines, resumable, run_zenoh_runs, summary_extra

    todo, cont, notes = resumable(out, scenario, condition, seed, runs) if resume else (runs, set(), {})
    for r, note in notes.items():
        warn(f"dgaps run: run {r}: {note}")
    if resume and options.record_actions and cont:
        raise UserError("--record-actions cannot be combined with --resume (the actions before the crash are gone)")
    launched = run_zenoh_runs(scenario, condition, seed, todo, out, options, resume=cont)
    for r, res in zip(todo, launched):
        for line in report_lines(r, res):
            say(line)
    return todo, summary_extra(todo, launched, cont)


def learning_run(scenario: Scenario, condition: str, *, seed: int, runs: int, out: Path, engine: str = "local",
                 resume: bool = False, force: bool = False, workers: int | None = None, options=None,
                 tensorboard: Path | None = None, watch=None, say: Callable[[str], None] = print,
                 warn: Callable[[str], None] = _warn) -> Learned:
    """Runs 0..runs-1 into out (engine 'local' or 'zenoh' with the launcher's options), then its tables and plot.

    watch (a ``coordinator.viz.recording.Target``): the local runs done are logged to Rerun after they are
    done (over zenoh the launcher's options say where the run is watched live).

    An out that holds a run is refused unless resume (finished runs kept) or force (cleared first)."""
    from coordinator import results
    from coordinator.analysis import tensorboard as tb

    claim_out(out, RunPlan({"condition": condition, "seed": seed, "engine": engine, "settings": scenario.to_dict()}),
              resume=resume, force=force)
    wanted = list(range(runs))
    start = time.perf_counter()
    extra = None
    if engine == "zenoh":
        todo, extra = _over_zenoh(scenario, condition, seed, wanted, out, options, resume, say, warn)
    else:
        from coordinator.runs.local import run_local_runs

        finished = results.finished_runs(out) if resume else set()
        todo = [r for r in wanted if r not in finished]
        if todo:
            run_local_runs(scenario, condition, seed, todo, out, workers)
        if watch is not None:
            from coordinator.viz.recording import ViewerUnreachable
            from coordinator.viz.sessions import record_local_runs

            try:
                record_local_runs(scenario, condition, seed, todo, out, watch)
            except ViewerUnreachable as exc:
                warn(f"dgaps run: warning: {exc}")
    wall = time.perf_counter() - start
    results.assemble(out, wanted)
    summary = summarize(out, scenario, condition, seed, wanted, wall, engine, extra)
    if tensorboard:
        tb.log_run_dir(out, tensorboard, condition, wanted)
    from coordinator.analysis.report import curve_figure, load_condition  # matplotlib only once the runs are done

    curve_figure([load_condition(out, condition, wanted)],
                 f"{scenario.scenario.name}, {condition}, {engine} engine, seed {seed}", out / results.CURVE_FILE)
    return Learned(summary=summary, runs=wanted, kept=len(wanted) - len(todo), wall_s=wall)
