"""``dgaps run``: learning runs of a scenario, written to a run directory.

Core objects: ``add_arguments`` (the flags), ``scenario_from_args`` (the
scenario file with --modules and --set applied), ``run_local_runs`` (R runs of
the in-process engine over the cores, with a progress bar),
``run_zenoh_runs`` (R runs over zenoh, one after the other, each N module
processes plus a coordinator; ``coordinator.runtime.launcher``; faults from the
scenario's ``[faults]`` and ``coordinator.cli.fault_flags``; ``--resume``
continues runs whose coordinator died), ``report_lines`` (what a zenoh run's
faults and rejected messages were, printed after the run) and ``main``.
"""

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

from coordinator.cli import fault_flags
from coordinator.runtime import fault_plan
from coordinator import results
from coordinator.analysis import tensorboard
from coordinator.cli.progress import progress_bar
from coordinator.engine.local import run_local
from coordinator.runtime.journal import load_state
from coordinator.runtime.launcher import CoordinatorKilled, LaunchError, LaunchOptions, LaunchResult, launch_run
from scenarios.loader import CONDITIONS, Faults, Scenario, load, replace, resized, with_overrides


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (or the name of a shipped one, e.g. locomotion-15)")
    p.add_argument("--engine", choices=("local", "zenoh"), default="local",
                   help="local: the fast in-process engine; zenoh: one OS process per module (default: local)")
    p.add_argument("--condition", choices=CONDITIONS, help="learning condition (default: the scenario's)")
    p.add_argument("--modules", type=int, metavar="N", help="resize the robot to N modules, keeping the width")
    p.add_argument("--episodes", type=int, metavar="N", help="episodes per run (default: the scenario's)")
    p.add_argument("--runs", type=int, default=1, metavar="R", help="independent runs, spread over the cores (default: 1)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed of every random stream (default: 0)")
    p.add_argument("--out", type=Path, default=Path("runs/latest"), metavar="DIR", help="output directory (default: runs/latest)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help="override one scenario value, TOML syntax; repeatable")
    p.add_argument("--tensorboard", type=Path, metavar="DIR",
                   help="also write TensorBoard event files, DIR/<condition>/run-<r> (needs the tensorboard extra)")
    p.add_argument("--workers", type=int, metavar="W", help="worker processes for --runs (default: the number of cores)")
    z = p.add_argument_group("--engine zenoh")
    z.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file for every process (default: peer mode on loopback)")
    z.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint every process connects to, e.g. tcp/10.0.0.1:7447 (a router); repeatable")
    z.add_argument("--checkpoint-every", type=int, default=None, metavar="K",
                   help="modules and coordinator save their state every K episodes, so that --resume loses "
                        "nothing (default: 1; 0: only at the end, no resume)")
    z.add_argument("--record-actions", action="store_true", help="write run-<r>/actions.npy (episodes x T x N)")
    z.add_argument("--resume", action="store_true",
                   help="continue the runs in --out whose coordinator died, from their last checkpoint "
                        "(finished runs are kept, missing ones started)")
    z.add_argument("--reply-timeout", type=float, default=None, metavar="SECONDS",
                   help="a module that takes longer to answer is lost: how soon a hang is seen (default: 5)")
    z.add_argument("--round-timeout", type=float, default=None, metavar="SECONDS",
                   help="an exchange round waits this long for a missing report (default: 1)")
    fault_flags.add_arguments(p.add_argument_group("faults (--engine zenoh; docs/faults.md)"))


def scenario_from_args(args) -> Scenario:
    from coordinator.cli.main import UserError

    scenario = with_overrides(load(args.scenario), args.overrides)
    if args.modules is not None:
        if args.modules < 1:
            raise UserError(f"--modules must be at least 1, got {args.modules}")
        scenario = resized(scenario, args.modules)
    if args.episodes is not None:
        if args.episodes < 1:
            raise UserError(f"--episodes must be at least 1, got {args.episodes}")
        scenario = replace(scenario, "episode", episodes=args.episodes)
    if args.runs < 1:
        raise UserError(f"--runs must be at least 1, got {args.runs}")
    zenoh_flags = [flag for flag, given in (("--zenoh-config", args.zenoh_config is not None), ("--connect", args.connect),
                                            ("--checkpoint-every", args.checkpoint_every is not None),
                                            ("--record-actions", args.record_actions), ("--resume", args.resume),
                                            ("--reply-timeout", args.reply_timeout is not None),
                                            ("--round-timeout", args.round_timeout is not None)) if given]
    zenoh_flags += fault_flags.given(args)
    if args.engine != "zenoh" and zenoh_flags:
        raise UserError(f"{zenoh_flags[0]} needs --engine zenoh")
    if args.checkpoint_every is not None and args.checkpoint_every < 0:
        raise UserError(f"--checkpoint-every must be non-negative, got {args.checkpoint_every}")
    for flag, value in (("--reply-timeout", args.reply_timeout), ("--round-timeout", args.round_timeout)):
        if value is not None and not value > 0:
            raise UserError(f"{flag} must be positive, got {value:g}")
    scenario = fault_flags.apply(scenario, args)
    if scenario.faults != Faults():
        if args.engine != "zenoh":
            raise UserError("[faults] needs --engine zenoh (the local engine injects no faults); "
                            "remove the section or add --engine zenoh")
        sc = scenario
        try:
            fault_plan.plan(sc.faults, args.seed, 0, sc.robot.modules, sc.episode.episodes, sc.episode.steps)
        except ValueError as exc:
            raise UserError(str(exc)) from None
    if args.zenoh_config is not None and not Path(args.zenoh_config).is_file():
        raise UserError(f"--zenoh-config {args.zenoh_config}: no such file")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    return scenario


# ---------------------------------------------------------------------------
# Parallel runs: each worker runs whole learning runs and reports progress on a
# queue, so one bar in the parent shows all of them.

_progress_queue = None


def _init_worker(queue) -> None:
    global _progress_queue
    _progress_queue = queue


def _one_run(scenario: Scenario, condition: str, seed: int, run: int, out: Path) -> int:
    result = run_local(scenario, condition, seed=seed, run=run,
                       progress=lambda k: _progress_queue.put(k) if _progress_queue is not None else None)
    results.write_run(out, run, result)
    return run


def run_local_runs(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path,
                   workers: int | None = None, label: str | None = None, every: float | None = None) -> None:
    """Run the given run indices of the local engine into out, with one progress bar
    (off a terminal, a line every `every` seconds, or none)."""
    total = scenario.episode.episodes * len(runs)
    workers = max(1, min(workers or mp.cpu_count(), len(runs)))
    bar = progress_bar(total, label or condition, every=every)
    try:
        if workers == 1:
            for r in runs:
                result = run_local(scenario, condition, seed=seed, run=r, progress=bar.update)
                results.write_run(out, r, result)
            return
        ctx = mp.get_context("spawn")
        queue = ctx.Queue()
        pool = ctx.Pool(workers, initializer=_init_worker, initargs=(queue,))
        try:
            pending = [pool.apply_async(_one_run, (scenario, condition, seed, r, out)) for r in runs]
            while pending:
                while not queue.empty():
                    bar.update(queue.get())
                for job in [j for j in pending if j.ready()]:
                    job.get()  # a failed run stops the others
                    pending.remove(job)
                time.sleep(0.1)
            while not queue.empty():
                bar.update(queue.get())
            pool.close()
        finally:
            # On success the workers are idle; on error or interrupt they are
            # stopped mid-run (their finished runs are already on disk).
            pool.terminate()
            pool.join()
    finally:
        bar.close()


def run_zenoh_runs(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path,
                   options: LaunchOptions, label: str | None = None,
                   resume: set[int] = frozenset()) -> list[LaunchResult]:
    """Run the given run indices over zenoh, one after the other, with one progress bar (resume: those to continue)."""
    bar = progress_bar(scenario.episode.episodes * len(runs), label or condition)
    try:
        return [launch_run(scenario, condition, seed=seed, run=r, out=out, options=options, progress=bar.update,
                           resume=r in resume)
                for r in runs]
    finally:
        bar.close()


def resumable(out: Path, scenario: Scenario, condition: str, seed: int, runs: list[int]) -> tuple[list[int], set[int]]:
    """(runs still to do, those of them to continue from a checkpoint); UserError if out holds another run."""
    from coordinator.cli.main import UserError

    todo, cont = [], set()
    for r in runs:
        d = results.run_dir(out, r)
        if (d / "metrics.csv").exists():
            continue
        todo.append(r)
        state = load_state(d)
        if state is None:
            continue
        saved = load(d / "scenario.toml")
        if saved.to_dict() != scenario.to_dict():
            diff = next(f"{sec}.{key}" for sec, vals in scenario.to_dict().items()
                        for key, v in vals.items() if saved.to_dict()[sec][key] != v)
            raise UserError(f"--resume: {diff} differs from {d / 'scenario.toml'}; give the run's own settings")
        for key, want in (("condition", condition), ("seed", seed)):
            if state[key] != want:
                raise UserError(f"--resume: {d} was run with {key} {state[key]!r}, not {want!r}")
        cont.add(r)
    return todo, cont


def _lost_text(event: dict) -> str:
    seen = f", seen after {event['seen_ms']:g} ms" if "seen_ms" in event else ""
    return f"module {event['module']} lost in episode {event['episode']} step {event['step']} ({event['how']}{seen})"


def report_lines(run: int, res: LaunchResult) -> list[str]:
    """A zenoh run's faults and rejected messages, a line each, for the terminal."""
    lines = []
    for ev in res.faults.get("events", []):
        if ev["event"] == "lost":
            lines.append(_lost_text(ev))
        elif ev["event"] in ("injected", "restarted", "continued", "rejoined", "healed", "resumed", "did not rejoin",
                             "not done", "skipped"):
            what = " ".join(f"{k} {ev[k]}" for k in ("kind", "module", "episode", "step") if ev.get(k) not in (None, -1))
            lines.append(f"{ev['event']}: {what}")
    for who, reasons in res.timing.get("rejected", {}).items():
        if reasons:
            parts = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items()))
            lines.append(f"rejected by {who}: {sum(reasons.values())} ({parts})")
    return [f"run {run}: {line}" for line in lines]


def summarize(out: Path, scenario: Scenario, condition: str, seed: int, runs: list[int],
              wall: float, engine: str, extra: dict | None = None) -> dict:
    final = {}
    for r in runs:
        dx = results.read_metrics(results.run_dir(out, r) / "metrics.csv")["dx"]
        final[str(r)] = float(results.smoothed(dx)[-1])
    summary = {
        "scenario": scenario.scenario.name,
        "scenario_file": scenario.source,
        "settings": scenario.to_dict(),
        "condition": condition,
        "engine": engine,
        "seed": seed,
        "runs": len(runs),
        "episodes": scenario.episode.episodes,
        "versions": results.versions(),
        "wall_time_s": round(wall, 3),
        "final_smoothed_dx": final,
        "final_smoothed_dx_mean": float(np.mean(list(final.values()))),
        **(extra or {}),
    }
    results.write_summary(out, summary)
    return summary


CURVE_FILE = "learning-curve.png"
"""The run directory's plot: smoothed dx per episode, mean and s.e. over runs."""


def main(args) -> int:
    scenario = scenario_from_args(args)
    if args.tensorboard:
        tensorboard.require_writer()
    condition = args.condition or scenario.scenario.condition
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    runs = list(range(args.runs))
    start = time.perf_counter()
    extra = None
    if args.engine == "zenoh":
        from coordinator.cli.main import UserError

        defaults = LaunchOptions()
        options = LaunchOptions(
            zenoh_config=args.zenoh_config, connect=tuple(args.connect), record_actions=args.record_actions,
            checkpoint_every=1 if args.checkpoint_every is None else args.checkpoint_every,
            reply_timeout=args.reply_timeout or defaults.reply_timeout,
            round_timeout=args.round_timeout or defaults.round_timeout)
        todo, cont = resumable(out, scenario, condition, args.seed, runs) if args.resume else (runs, set())
        if args.resume and args.record_actions and cont:
            raise UserError("--record-actions cannot be combined with --resume (the actions before the crash are gone)")
        try:
            launched = run_zenoh_runs(scenario, condition, args.seed, todo, out, options, resume=cont)
        except CoordinatorKilled as exc:
            print(f"dgaps run: error: {exc} (add --resume to the same command)", file=sys.stderr)
            return 1
        except LaunchError as exc:
            print(f"dgaps run: error: {exc}", file=sys.stderr)
            return 1
        for r, res in zip(todo, launched):
            for line in report_lines(r, res):
                print(line)
        extra = {"zenoh": [{"run": r, "run_id": res.run_id, "wall_s": round(res.wall_s, 3), "timing": res.timing,
                            "resumed": r in cont} for r, res in zip(todo, launched)],
                 "faults": {str(r): res.faults for r, res in zip(todo, launched)},
                 "rejected": {str(r): res.timing.get("rejected", {}) for r, res in zip(todo, launched)}}
    else:
        run_local_runs(scenario, condition, args.seed, runs, out, args.workers)
    wall = time.perf_counter() - start
    results.assemble(out, runs)
    summary = summarize(out, scenario, condition, args.seed, runs, wall, args.engine, extra)
    if args.tensorboard:
        tensorboard.log_run_dir(out, args.tensorboard, condition, runs)
    from coordinator.analysis.report import curve_figure, load_condition  # matplotlib only once the runs are done

    curve_figure([load_condition(out, condition, runs)],
                 f"{scenario.scenario.name}, {condition}, {args.engine} engine, seed {args.seed}",
                 out / CURVE_FILE)
    finals = ", ".join(f"{v:.2f}" for v in summary["final_smoothed_dx"].values())
    print(f"{scenario.scenario.name} {condition}: {len(runs)} run(s) x {scenario.episode.episodes} episodes "
          f"in {wall:.1f} s; final smoothed dx per run: {finals}; written to {out} (learning curve: {CURVE_FILE})")
    return 0
