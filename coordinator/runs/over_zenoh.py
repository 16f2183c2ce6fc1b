"""Runs over zenoh, one after the other, each N module processes and a coordinator; their resume and their report.

Core objects: ``run_zenoh_runs`` (the runs, with one progress display;
``coordinator.processes.launcher``), ``resumable`` (which runs of a run
directory are still to do and which of them continue from a checkpoint,
for ``--resume``), ``report_lines`` (what a run's faults and rejected
messages were, a line each) and ``summary_extra`` (the zenoh part of a
run directory's summary.json). The launcher is imported when a run starts.
"""

from pathlib import Path

from coordinator.errors import UserError
from scenarios.loader import Scenario, load

ESTIMATE_AFTER = 10
"""A zenoh run prints its estimated time once this many episodes are done."""
REPORTED_EVENTS = ("injected", "restarted", "continued", "rejoined", "healed", "resumed", "did not rejoin",
                   "not done", "skipped")
"""The fault events (besides a module lost) a run's report gives a line each."""


def run_zenoh_runs(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path,
                   options: "LaunchOptions", label: str | None = None,
                   resume: set[int] = frozenset()) -> list["LaunchResult"]:
    """Run the given run indices over zenoh, one after the other, with one progress display (resume: those to
    continue); the estimated time is printed after the first ESTIMATE_AFTER episodes."""
    from coordinator import results
    from coordinator.processes.launcher import launch_run
    from coordinator.progress import JournalProgress, Progress

    bar = Progress(scenario.episode.episodes * len(runs), label or condition,
                   estimate_after=min(ESTIMATE_AFTER, scenario.episode.episodes))
    try:
        return [launch_run(scenario, condition, seed=seed, run=r, out=out, options=options,
                           progress=JournalProgress(results.run_dir(out, r), bar), resume=r in resume)
                for r in runs]
    finally:
        bar.close()


def _same_settings(d: Path, scenario: Scenario) -> None:
    """UserError naming the first setting in which the run in d differs from scenario."""
    saved = load(d / "scenario.toml").to_dict()
    if saved != scenario.to_dict():
        diff = next(f"{sec}.{key}" for sec, vals in scenario.to_dict().items()
                    for key, v in vals.items() if saved[sec][key] != v)
        raise UserError(f"--resume: {diff} differs from {d / 'scenario.toml'}; give the run's own settings")


def resumable(out: Path, scenario: Scenario, condition: str, seed: int,
              runs: list[int]) -> tuple[list[int], set[int], dict[int, str]]:
    """(runs still to do, those of them to continue from a checkpoint, a line for each that falls back to an
    older generation); UserError if out holds another run, or a run with checkpoints none of which is whole."""
    from coordinator import results
    from coordinator.core.journal import state_files
    from coordinator.core.resume_point import resume_point

    todo, cont, notes = [], set(), {}
    for r in runs:
        d = results.run_dir(out, r)
        if (d / "metrics.csv").exists():
            continue
        todo.append(r)
        if not state_files(d):
            continue  # stopped before its first checkpoint: it starts again
        try:
            point = resume_point(d, r, scenario.robot.modules)
        except ValueError as exc:
            raise UserError(f"--resume: {exc}") from None
        _same_settings(d, scenario)
        for key, want in (("condition", condition), ("seed", seed)):
            if point.state[key] != want:
                raise UserError(f"--resume: {d} was run with {key} {point.state[key]!r}, not {want!r}")
        if point.notice() is not None:
            notes[r] = point.notice()
        cont.add(r)
    return todo, cont, notes


def _lost_text(event: dict) -> str:
    seen = f", seen after {event['seen_ms']:g} ms" if "seen_ms" in event else ""
    return f"module {event['module']} lost in episode {event['episode']} step {event['step']} ({event['how']}{seen})"


def report_lines(run: int, res: "LaunchResult") -> list[str]:
    """A zenoh run's faults and rejected messages, a line each, for the terminal."""
    lines = []
    for ev in res.faults.get("events", []):
        if ev["event"] == "lost":
            lines.append(_lost_text(ev))
        elif ev["event"] in REPORTED_EVENTS:
            what = " ".join(f"{k} {ev[k]}" for k in ("kind", "module", "episode", "step") if ev.get(k) not in (None, -1))
            lines.append(f"{ev['event']}: {what}")
    for who, reasons in res.timing.get("rejected", {}).items():
        if reasons:
            parts = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items()))
            lines.append(f"rejected by {who}: {sum(reasons.values())} ({parts})")
    return [f"run {run}: {line}" for line in lines]


def summary_extra(runs: list[int], launched: list["LaunchResult"], resumed: set[int]) -> dict:
    """The zenoh runs' part of summary.json: each run's id, wall time, timing and faults."""
    return {"zenoh": [{"run": r, "run_id": res.run_id, "wall_s": round(res.wall_s, 3), "timing": res.timing,
                       "resumed": r in resumed} for r, res in zip(runs, launched)],
            "faults": {str(r): res.faults for r, res in zip(runs, launched)},
            "rejected": {str(r): res.timing.get("rejected", {}) for r, res in zip(runs, launched)}}
