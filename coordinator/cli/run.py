"""``dgaps run``: learning runs of a scenario, written to a run directory.

Core objects: ``add_arguments`` (the flags), ``scenario_from_args`` (the
scenario file with --modules and --set applied), ``claim_out`` (an --out
that holds a run is refused unless --resume or --force), ``run_local_runs``
(R runs of the in-process engine over the cores, with progress),
``run_zenoh_runs`` (R runs over zenoh, one after the other, each N module
processes plus a coordinator; ``coordinator.processes.launcher``; faults from the
scenario's ``[faults]`` and ``coordinator.cli.fault_flags``; ``--resume``
continues runs whose coordinator died), ``report_lines`` (what a zenoh run's
faults and rejected messages were, printed after the run) and ``main``.

The engine, the launcher, numpy and matplotlib are imported inside the
functions that use them, so that ``dgaps run --help`` stays fast.
A zenoh run of more than ``ZENOH_UNASKED_EPISODES`` episodes needs an
explicit --episodes (docs/explanation/runtime.md, "How long a zenoh run takes").
"""

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

from coordinator.cli import fault_flags
from coordinator.cli.flags import writable_dir
from coordinator.errors import UserError
from protocol.constants import REPLY_TIMEOUT, ROUND_TIMEOUT
from scenarios.conditions import CONDITIONS
from scenarios.loader import Faults, Scenario, load, replace, resized, shown_source, with_overrides

ZENOH_UNASKED_EPISODES = 2000
"""A zenoh run of more episodes than this must say --episodes (the shipped scenarios' 100 000 take about a day)."""
ZENOH_MODULE_STEP_S = 7e-4
"""Wall seconds per module per time step of a zenoh run, for the estimate before one starts: the README's main
job measured on the 2-core machine (15 modules, central, about 210 s for 400 x 50 steps after start-up, under
load); exchanges such as agree-rc's add more."""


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
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run in --out: finished runs are kept, missing ones started; over zenoh a "
                            "run whose coordinator died continues from its last checkpoint")
    again.add_argument("--force", action="store_true",
                       help="replace the run in --out: its runs, tables, summary, plots and renders are removed first")
    v = p.add_argument_group("the Rerun viewer (the viz extra; docs/how-to/watch.md)")
    v.add_argument("--rerun", nargs="?", const="spawn", metavar="ADDRESS",
                   help="log the run to a Rerun viewer: spawn one, or send to one at ADDRESS "
                        "(rerun+http://HOST:9876/proxy); over zenoh live, episode by episode")
    v.add_argument("--rerun-save", nargs="?", const=True, metavar="FILE.rrd",
                   help="write the recording to FILE.rrd (default: DIR/run-<r>/recording.rrd, what dgaps watch opens)")
    z = p.add_argument_group("--engine zenoh")
    z.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file for every process (default: peer mode on loopback)")
    z.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint every process connects to, e.g. tcp/10.0.0.1:7447 (a router); repeatable")
    z.add_argument("--checkpoint-every", type=int, default=None, metavar="K",
                   help="modules and coordinator save their state every K episodes, so that --resume loses "
                        "nothing (default: 1; 0: only at the end, no resume)")
    z.add_argument("--record-actions", action="store_true", help="write run-<r>/actions.npy (episodes x T x N)")
    z.add_argument("--reply-timeout", type=float, default=None, metavar="SECONDS",
                   help=f"a module that takes longer to answer is lost: how soon a hang is seen (default: {REPLY_TIMEOUT:g})")
    z.add_argument("--round-timeout", type=float, default=None, metavar="SECONDS",
                   help=f"an exchange round waits this long for a missing report (default: {ROUND_TIMEOUT:g})")
    fault_flags.add_arguments(p.add_argument_group("faults (--engine zenoh; docs/explanation/faults.md)"))
    h = p.add_argument_group("several hosts (--engine zenoh; docs/how-to/several-hosts.md)")
    h.add_argument("--hosts", type=Path, metavar="FILE",
                   help="TOML hosts file: the modules each host agent (dgaps host) runs, the coordinator host's router")
    h.add_argument("--run-id", metavar="ID", help="the run's id, as every dgaps host was given it (needed with --hosts)")
    h.add_argument("--key-file", type=Path, metavar="FILE",
                   help="the run key (dgaps key FILE; mode 600), as every host has it; default: DGAPS_RUN_KEY "
                        "(one of them needed with --hosts)")


def hosts_options(args, scenario: Scenario) -> dict:
    """The LaunchOptions fields of --hosts, --run-id and --key-file, checked; UserError naming what is wrong."""
    from coordinator.hosts.hosts_file import load_hosts
    from protocol.key_file import key_from
    from protocol.keys import check_run_id

    try:
        key = key_from(args.key_file)
        if args.run_id is not None:
            check_run_id(args.run_id)
        if args.hosts is None:
            return {"run_id": args.run_id, "run_key": key}
        hosts = load_hosts(args.hosts)
        hosts.check(scenario.robot.modules)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for flag, given in (("--connect", args.connect), ("--zenoh-config", args.zenoh_config is not None)):
        if given:
            raise UserError(f"{flag} cannot be combined with --hosts (the hosts file's [coordinator] connect says "
                            f"where the coordinator joins)")
    if args.run_id is None:
        raise UserError("--hosts needs --run-id ID, the id every dgaps host of the run was started with")
    if key is None:
        raise UserError("--hosts needs the run key every host has: --key-file FILE or DGAPS_RUN_KEY")
    if args.runs != 1:
        raise UserError("--hosts runs one run per command (the host agents serve one run id): use --runs 1")
    return {"hosts": hosts, "run_id": args.run_id, "run_key": key}


def watch_target(args) -> "Target | None":
    """Where --rerun and --rerun-save send the recording (None: neither given); UserError without the viz extra."""
    if args.rerun is None and args.rerun_save is None:
        return None
    from coordinator.viz.recording import MissingSdk, Target, require_sdk

    try:
        require_sdk()
        if args.rerun_save is True:
            return Target(viewer=args.rerun, in_run_dir=True)
        if args.rerun_save is not None and args.runs != 1:
            raise UserError(f"--rerun-save {args.rerun_save} names one file: use --runs 1, or --rerun-save alone "
                            f"(each run's recording in its run-<r>/)")
        return Target(viewer=args.rerun, save=None if args.rerun_save is None else Path(args.rerun_save))
    except (MissingSdk, ValueError) as exc:
        raise UserError(str(exc)) from None


def _asked_for_episodes(args) -> bool:
    """The command line chose the episode budget (--episodes, or --set episode.episodes=...)."""
    return args.episodes is not None or any(o.partition("=")[0].strip() == "episode.episodes" for o in args.overrides)


def zenoh_estimate_s(scenario: Scenario) -> float:
    """Rough wall seconds of one zenoh run of the scenario, from ZENOH_MODULE_STEP_S (start-up not included)."""
    return scenario.episode.episodes * scenario.episode.steps * scenario.robot.modules * ZENOH_MODULE_STEP_S


def scenario_from_args(args) -> Scenario:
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
                                            ("--record-actions", args.record_actions),
                                            ("--reply-timeout", args.reply_timeout is not None),
                                            ("--round-timeout", args.round_timeout is not None),
                                            ("--hosts", args.hosts is not None), ("--run-id", args.run_id is not None),
                                            ("--key-file", args.key_file is not None)) if given]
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
        from coordinator.faults import fault_plan

        sc = scenario
        try:
            fault_plan.plan(sc.faults, args.seed, 0, sc.robot.modules, sc.episode.episodes, sc.episode.steps)
        except ValueError as exc:
            raise UserError(str(exc)) from None
    if args.zenoh_config is not None and not Path(args.zenoh_config).is_file():
        raise UserError(f"--zenoh-config {args.zenoh_config}: no such file")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    episodes = scenario.episode.episodes
    if args.engine == "zenoh" and episodes > ZENOH_UNASKED_EPISODES and not _asked_for_episodes(args):
        from coordinator.cli.progress import duration

        raise UserError(f"{scenario.scenario.name} asks for {episodes} episodes a run; over zenoh that is roughly "
                        f"{duration(zenoh_estimate_s(scenario))} a run on a 2-core machine; say --episodes N "
                        f"(e.g. --episodes 400) or use --engine local, which computes the same run in minutes")
    return scenario


def claim_out(out: Path, plan: dict, *, resume: bool, force: bool) -> None:
    """Make out ready for a run with this plan (results.PLAN_FILE): UserError, nothing touched, when it holds a
    run and neither --resume nor --force says what to do, or --resume meets a run made otherwise."""
    from coordinator import results

    plan = json.loads(json.dumps(plan))  # as it reads back: tuples as lists
    held = results.run_entries(out)
    if held and not (resume or force):
        names = ", ".join(p.name for p in held[:4]) + (", ..." if len(held) > 4 else "")
        raise UserError(f"{out} already holds a run ({names}); add --resume to continue it, --force to replace it, "
                        f"or choose another --out")
    if held and resume:
        old = results.read_plan(out)
        if old is None:
            raise UserError(f"--resume: {out} has no readable {results.PLAN_FILE} to check the settings against; "
                            f"use --force to replace it or another --out")
        for key in ("condition", "seed"):
            if old.get(key) != plan[key]:
                raise UserError(f"--resume: {out} was run with {key} {old.get(key)!r}, not {plan[key]!r}")
        for section, values in plan["settings"].items():
            for key, value in values.items():
                was = old.get("settings", {}).get(section, {}).get(key)
                if was != value:
                    raise UserError(f"--resume: {out} was run with {section}.{key} = {was!r}, not {value!r}; "
                                    f"give the run's own settings")
    if held and force:
        results.clear_run(out)
    out.mkdir(parents=True, exist_ok=True)
    results.write_plan(out, plan)


# ---------------------------------------------------------------------------
# Parallel runs: each worker runs whole learning runs and reports progress on a
# queue, so one progress display in the parent shows all of them.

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


def run_local_runs(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path,
                   workers: int | None = None, label: str | None = None) -> None:
    """Run the given run indices of the local engine into out, with one progress display."""
    from coordinator import results
    from coordinator.cli.progress import Progress
    from coordinator.engine.local import run_local

    total = scenario.episode.episodes * len(runs)
    workers = max(1, min(workers or mp.cpu_count(), len(runs)))
    bar = Progress(total, label or condition)
    try:
        if workers == 1:
            for r in runs:
                result = run_local(scenario, condition, seed=seed, run=r, progress=bar.episodes)
                results.write_run(out, r, result)
            return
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
                time.sleep(0.1)
            while not queue.empty():
                bar.episodes(queue.get())
            pool.close()
        finally:
            # On success the workers are idle; on error or interrupt they are
            # stopped mid-run (their finished runs are already on disk).
            pool.terminate()
            pool.join()
    finally:
        bar.close()


ESTIMATE_AFTER = 10
"""A zenoh run prints its estimated time once this many episodes are done."""


def run_zenoh_runs(scenario: Scenario, condition: str, seed: int, runs: list[int], out: Path,
                   options: "LaunchOptions", label: str | None = None,
                   resume: set[int] = frozenset()) -> list["LaunchResult"]:
    """Run the given run indices over zenoh, one after the other, with one progress display (resume: those to
    continue); the estimated time is printed after the first ESTIMATE_AFTER episodes."""
    from coordinator import results
    from coordinator.cli.progress import JournalProgress, Progress
    from coordinator.processes.launcher import launch_run

    bar = Progress(scenario.episode.episodes * len(runs), label or condition,
                   estimate_after=min(ESTIMATE_AFTER, scenario.episode.episodes))
    try:
        return [launch_run(scenario, condition, seed=seed, run=r, out=out, options=options,
                           progress=JournalProgress(results.run_dir(out, r), bar), resume=r in resume)
                for r in runs]
    finally:
        bar.close()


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
        state = point.state
        saved = load(d / "scenario.toml")
        if saved.to_dict() != scenario.to_dict():
            diff = next(f"{sec}.{key}" for sec, vals in scenario.to_dict().items()
                        for key, v in vals.items() if saved.to_dict()[sec][key] != v)
            raise UserError(f"--resume: {diff} differs from {d / 'scenario.toml'}; give the run's own settings")
        for key, want in (("condition", condition), ("seed", seed)):
            if state[key] != want:
                raise UserError(f"--resume: {d} was run with {key} {state[key]!r}, not {want!r}")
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
    from coordinator import results

    final = {}
    for r in runs:
        dx = results.read_metrics(results.run_dir(out, r) / "metrics.csv")["dx"]
        final[str(r)] = float(results.smoothed(dx)[-1])
    summary = {
        "scenario": scenario.scenario.name,
        "scenario_file": shown_source(scenario.source),
        "settings": scenario.to_dict(),
        "condition": condition,
        "engine": engine,
        "seed": seed,
        "runs": len(runs),
        "episodes": scenario.episode.episodes,
        "versions": results.versions(),
        "wall_time_s": round(wall, 3),
        "final_smoothed_dx": final,
        "final_smoothed_dx_mean": sum(final.values()) / len(final),
        **(extra or {}),
    }
    results.write_summary(out, summary)
    return summary


def main(args) -> int:
    from coordinator import results
    from coordinator.analysis import tensorboard

    scenario = scenario_from_args(args)
    if args.tensorboard:
        tensorboard.require_writer()
    several = hosts_options(args, scenario) if args.engine == "zenoh" else {}
    watch = watch_target(args)
    condition = args.condition or scenario.scenario.condition
    out: Path = args.out
    writable_dir(out)
    claim_out(out, {"condition": condition, "seed": args.seed, "engine": args.engine, "settings": scenario.to_dict()},
              resume=args.resume, force=args.force)
    runs = list(range(args.runs))
    finished = results.finished_runs(out) if args.resume else set()
    start = time.perf_counter()
    extra = None
    if args.engine == "zenoh":
        from coordinator.processes.launcher import CoordinatorKilled, LaunchError, LaunchOptions

        defaults = LaunchOptions()
        options = LaunchOptions(
            zenoh_config=args.zenoh_config, connect=tuple(args.connect), record_actions=args.record_actions,
            checkpoint_every=1 if args.checkpoint_every is None else args.checkpoint_every,
            reply_timeout=args.reply_timeout or defaults.reply_timeout,
            round_timeout=args.round_timeout or defaults.round_timeout, watch=watch, **several)
        todo, cont, notes = resumable(out, scenario, condition, args.seed, runs) if args.resume else (runs, set(), {})
        for r, note in notes.items():
            print(f"dgaps run: run {r}: {note}", file=sys.stderr)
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
        todo = [r for r in runs if r not in finished]
        if todo:
            run_local_runs(scenario, condition, args.seed, todo, out, args.workers)
        if watch is not None:
            from coordinator.viz.sessions import record_local_runs

            from coordinator.viz.recording import ViewerUnreachable

            try:
                record_local_runs(scenario, condition, args.seed, todo, out, watch)
            except ViewerUnreachable as exc:
                print(f"dgaps run: warning: {exc}", file=sys.stderr)
    wall = time.perf_counter() - start
    results.assemble(out, runs)
    summary = summarize(out, scenario, condition, args.seed, runs, wall, args.engine, extra)
    if args.tensorboard:
        tensorboard.log_run_dir(out, args.tensorboard, condition, runs)
    from coordinator.analysis.report import curve_figure, load_condition  # matplotlib only once the runs are done

    curve_figure([load_condition(out, condition, runs)],
                 f"{scenario.scenario.name}, {condition}, {args.engine} engine, seed {args.seed}",
                 out / results.CURVE_FILE)
    finals = ", ".join(f"{v:.2f}" for v in summary["final_smoothed_dx"].values())
    kept = f" ({len(runs) - len(todo)} kept from before)" if len(todo) < len(runs) else ""
    print(f"{scenario.scenario.name} {condition}: {len(runs)} run(s) x {scenario.episode.episodes} episodes{kept} "
          f"in {wall:.1f} s; final smoothed dx per run: {finals}; written to {out} "
          f"(learning curve: {results.CURVE_FILE})")
    return 0
