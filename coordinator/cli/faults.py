"""``dgaps faults``: a fixed, seeded battery of faults on short zenoh runs, as a table.

Core objects: ``add_arguments``, ``BATTERY`` (the faults, as functions of
the run's size), ``battery_scenarios`` (name -> scenario with that fault),
``run_battery`` (every run, and the same run without faults; one row each)
and ``main``.

Each row: the fault; how long until the system saw it (ms: the kill or stop
to the coordinator's loss, by liveliness for a kill and by the reply timeout
for a hang; the coordinator's SIGKILL to the launcher noticing); whether the
run finished (for the coordinator kill: after ``--resume``); episodes lost
(missing from metrics.csv) and counted twice, both must be 0; the learning
figure, mean dx over the run (= the final smoothed dx while the run is
shorter than the smoothing window), against the run without faults.
Exchange faults need an exchange, so the battery's condition is agree-end
unless ``--condition`` says otherwise. Timeouts are short (``--reply-timeout``
1 s, ``--round-timeout`` 0.1 s) and ``agreement.max_rounds`` at most 30, to
keep the battery to a few minutes. ``--storm K`` runs K faults over one
long run per condition instead (``run_storm``, ``coordinator.faults.storm``);
``--loss-study`` learns under message loss and duplication in the in-memory
stack, against the loss-free run of each seed (``loss_study_main``,
``coordinator.analysis.loss_study``). The launcher and numpy are imported
when the command runs.
"""

import json
import sys
import time
from collections import Counter
from pathlib import Path

from coordinator.cli.flags import writable_dir
from coordinator.errors import UserError
from protocol.constants import START_TIMEOUT
from scenarios.conditions import CONDITIONS, ConditionName as C
from scenarios.loader import Scenario, load, replace, resized, with_overrides

MAX_ROUNDS = 30
STORM_CONDITIONS = (C.CENTRAL, C.AGREE_END, C.AGREE_RC)
"""The conditions a storm runs, unless --condition names one."""
LOSS_CONDITIONS = (C.AGREE_END, C.AGREE_RC)
"""The conditions a loss study runs, unless --condition names one (the others exchange nothing between modules)."""


def add_arguments(p) -> None:
    p.add_argument("scenario", help="scenario TOML file (or a shipped one's name, e.g. locomotion-15)")
    p.add_argument("--episodes", type=int, default=12, metavar="N", help="episodes per run (default: 12)")
    p.add_argument("--modules", type=int, metavar="N", help="resize the robot to N modules (default: the scenario's)")
    p.add_argument("--condition", choices=CONDITIONS,
                   help=f"learning condition (default: agree-end; with --storm: {', '.join(STORM_CONDITIONS)})")
    p.add_argument("--storm", type=int, metavar="K",
                   help="instead of the battery: K faults from a seeded mix over one run per condition (docs/explanation/faults.md)")
    p.add_argument("--sample-every", type=float, metavar="SECONDS",
                   help="--storm: a soak; sample every process's memory, descriptors and threads this often into "
                        "DIR/samples.jsonl, print the slopes per hour, exit 1 on a leak (docs/explanation/faults.md)")
    p.add_argument("--loss-study", action="store_true",
                   help="instead of the battery: learning under loss in the in-memory stack, against the loss-free "
                        "run of each seed; a table and DIR/loss-study.png (docs/explanation/faults.md)")
    p.add_argument("--loss-rates", default="0.1,0.2,0.3,0.4", metavar="P,P,...",
                   help="--loss-study: the loss probabilities (default: 0.1,0.2,0.3,0.4)")
    p.add_argument("--duplicate", type=float, default=0.1, metavar="P",
                   help="--loss-study: duplication probability of every lossy run (default: 0.1)")
    p.add_argument("--seeds", type=int, default=3, metavar="K", help="--loss-study: seeds S .. S+K-1 (default: 3)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed (default: 0)")
    p.add_argument("--out", type=Path, default=Path("runs/faults"), metavar="DIR",
                   help="where the runs go, one directory each (default: runs/faults)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help="override one scenario value; repeatable")
    p.add_argument("--reply-timeout", type=float, default=1.0, metavar="SECONDS",
                   help="a module silent this long is lost (default: 1)")
    p.add_argument("--round-timeout", type=float, default=0.1, metavar="SECONDS",
                   help="an exchange round waits this long for a missing report (default: 0.1)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")


def _events(kind: str, module: int, episode: int, step: int, duration: int = 0, group=()) -> dict:
    return {"kind": kind, "module": module, "episode": episode, "step": step, "duration": duration,
            "group": list(group)}


def battery_scenarios(base: Scenario) -> dict[str, Scenario]:
    """The battery's faults on `base`: name -> scenario (the first, 'none', has no fault)."""
    n, e, t = base.robot.modules, base.episode.episodes, base.episode.steps
    at, victim = max(1, e // 3), n // 2
    half = list(range(n // 2))  # the bottom rows: a connected part of the start configuration
    cases = {
        "none": {},
        "kill": {"events": [_events("kill", victim, at, t // 2)]},
        "kill + restart": {"events": [_events("kill", victim, at, t // 2, duration=2)]},
        "hang + resume": {"events": [_events("hang", victim, at, t // 2, duration=2)]},
        "20% loss": {"loss": 0.2},
        "duplication + reorder": {"duplicate": 0.2, "reorder": 0.2},
        "partition": {"events": [_events("partition", -1, at, 0, duration=2, group=half)]},
        "coordinator kill + resume": {"events": [_events("kill-coordinator", -1, at, t // 2)]},
    }
    return {name: replace(base, "faults", **changes) for name, changes in cases.items()}


def _seen(faults: dict) -> tuple[float | None, str]:
    lost = [ev for ev in faults.get("events", []) if ev["event"] == "lost" and "seen_ms" in ev]
    return (lost[0]["seen_ms"], lost[0]["how"]) if lost else (None, "")


def _row(name: str, out: Path, episodes: int, seen, how: str, finished: bool, wall: float) -> dict:
    import numpy as np

    from coordinator import results

    row = {"fault": name, "seen_ms": seen, "seen_by": how, "finished": finished, "episodes_lost": None,
           "episodes_twice": None, "mean_dx": None, "wall_s": round(wall, 1)}
    metrics = results.run_dir(out, 0) / "metrics.csv"
    if finished and metrics.exists():
        m = results.read_metrics(metrics)
        done = m["episode"].astype(int).tolist()
        row["episodes_lost"] = len(set(range(episodes)) - set(done))
        row["episodes_twice"] = len(done) - len(set(done))
        row["mean_dx"] = float(np.mean(m["dx"]))
    return row


def run_battery(base: Scenario, condition: str, seed: int, out: Path, options: "LaunchOptions",
                say=lambda text: None, progress=None) -> list[dict]:
    """Every battery run into out/<name>/; a row per fault (see the module docstring).

    progress: a ``coordinator.cli.progress.Progress`` over every run's episodes, or None."""
    from coordinator import results
    from coordinator.cli.progress import JournalProgress
    from coordinator.processes.launcher import CoordinatorKilled, LaunchError, launch_run

    rows = []
    for name, scenario in battery_scenarios(base).items():
        d = out / name.replace(" + ", "-").replace(" ", "-").replace("%", "pct")
        say(f"{name} ...")
        follow = None if progress is None else JournalProgress(results.run_dir(d, 0), progress)
        t0 = time.perf_counter()
        seen, how, finished = None, "", True
        try:
            res = launch_run(scenario, condition, seed=seed, run=0, out=d, options=options, progress=follow)
            seen, how = _seen(res.faults)
        except CoordinatorKilled as exc:
            seen, how = round(exc.seen_ms, 1), "launcher"
            try:
                launch_run(scenario, condition, seed=seed, run=0, out=d, options=options, resume=True, progress=follow)
            except LaunchError as again:
                say(f"{name}: the resumed run failed: {again}")
                finished = False
        except LaunchError as exc:
            say(f"{name}: failed: {exc}")
            finished = False
        rows.append(_row(name, d, scenario.episode.episodes, seen, how, finished, time.perf_counter() - t0))
    clean = rows[0]["mean_dx"]
    for row in rows:
        row["clean_mean_dx"] = clean
    return rows


def run_storm(base: Scenario, conditions, count: int, seed: int, out: Path, options: "LaunchOptions",
              say=lambda text: None, progress=None) -> list[dict]:
    """One run per condition with `count` faults of the storm mix (the same plan for each); a row each."""
    import numpy as np

    from coordinator import results
    from coordinator.cli.progress import JournalProgress
    from coordinator.engine.local import run_local
    from coordinator.processes.launcher import CoordinatorKilled, LaunchError, launch_run
    from coordinator.faults.storm import check_run, storm_events
    from scenarios.conditions import CONDITIONS as RULES

    n, episodes = base.robot.modules, base.episode.episodes
    events = storm_events(np.random.default_rng([seed, 7]), count, n, episodes, base.episode.steps)
    stormy = replace(base, "faults", events=events)
    kinds = {}
    for ev in events:
        name = "kill + restart" if ev["kind"] == "kill" and ev["duration"] else ev["kind"]
        kinds[name] = kinds.get(name, 0) + 1
    rows = []
    for condition in conditions:
        d = out / f"storm-{condition}"
        say(f"storm of {len(events)} faults, {condition} ...")
        follow = None if progress is None else JournalProgress(results.run_dir(d, 0), progress)
        t0 = time.perf_counter()
        finished = True
        try:
            try:
                launch_run(stormy, condition, seed=seed, run=0, out=d, options=options, progress=follow)
            except CoordinatorKilled:
                launch_run(stormy, condition, seed=seed, run=0, out=d, options=options, resume=True, progress=follow)
        except LaunchError as exc:
            say(f"storm, {condition}: failed: {str(exc).splitlines()[0]}")
            finished = False
        row = {"condition": condition, "faults": len(events), "kinds": kinds, "finished": finished,
               "wall_s": round(time.perf_counter() - t0, 1)}
        rd = results.run_dir(d, 0)
        if finished:
            faults = json.loads((rd / "faults.json").read_text())
            happened = faults["events"]
            row.update(check_run(rd, happened, n, episodes, RULES[condition].shared))
            seen = Counter(ev["event"] for ev in happened)
            # did not rejoin: a restarted or continued module that never said Hello (lost for good, though the
            # plan said not).
            row.update(lost=seen["lost"], rejoined=seen["rejoined"], did_not_rejoin=seen["did not rejoin"])
            clean = run_local(base, condition, seed=seed).dx
            fifth = max(1, len(clean) // 5)
            row["clean_gain"] = float(clean[-fifth:].mean() - clean[:fifth].mean())
        rows.append(row)
    return rows


def storm_ok(row: dict) -> bool:
    return (row["finished"] and row["episodes_once"] and row["learned_only_taking_part"] and row["gain"] > 0
            and not row["left"])


def storm_table(rows: list[dict]) -> str:
    head = ("condition", "faults", "lost", "rejoined", "did not rejoin", "finished", "episodes once",
            "learned only taking part", "gain", "clean gain", "left", "wall s")
    body = []
    for r in rows:
        done = r["finished"]
        yes = lambda v: "-" if not done else ("yes" if v else "NO")  # noqa: E731
        body.append((r["condition"], str(r["faults"]), str(r.get("lost", "-")), str(r.get("rejoined", "-")),
                     str(r.get("did_not_rejoin", "-")), "yes" if done else "NO", yes(r.get("episodes_once")), yes(r.get("learned_only_taking_part")),
                     f"{r['gain']:+.3f}" if done else "-", f"{r['clean_gain']:+.3f}" if done else "-",
                     str(len(r["left"])) if done else "-", f"{r['wall_s']:.1f}"))
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(str(x).ljust(w) for x, w in zip(line, widths)) for line in (head, *body)]
    kinds = ", ".join(f"{k} {v}" for k, v in rows[0]["kinds"].items()) if rows else ""
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:], f"(the storm: {kinds})"])


def table(rows: list[dict]) -> str:
    head = ("fault", "seen (ms)", "by", "finished", "episodes lost", "twice", "mean dx", "clean mean dx", "wall s")
    body = []
    for r in rows:
        fmt = lambda v, f="{:.3f}": "-" if v is None else f.format(v)  # noqa: E731
        body.append((r["fault"], fmt(r["seen_ms"], "{:.1f}"), r["seen_by"] or "-", "yes" if r["finished"] else "NO",
                     fmt(r["episodes_lost"], "{}"), fmt(r["episodes_twice"], "{}"), fmt(r["mean_dx"]),
                     fmt(r["clean_mean_dx"]), f"{r['wall_s']:.1f}"))
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(str(x).ljust(w) for x, w in zip(line, widths)) for line in (head, *body)]
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:]])


def _rates(text: str) -> list[float]:
    try:
        rates = [float(v) for v in text.split(",")]
    except ValueError:
        raise UserError(f"--loss-rates must be comma-separated probabilities, got {text!r}") from None
    bad = [r for r in rates if not 0 < r < 1]
    if bad:
        raise UserError(f"--loss-rates must lie strictly between 0 and 1, got {bad[0]:g}")
    return rates


def loss_study_main(args, scenario: Scenario) -> int:
    """--loss-study: the runs, a line each, the table, loss-study.json and loss-study.png in --out."""
    from coordinator.analysis.loss_study import as_json, loss_study, study_figure, study_table
    from coordinator.cli.progress import Progress
    from coordinator.core.exchange_clock import ClockTiming
    from protocol import files

    rates = _rates(args.loss_rates)
    if not 0 <= args.duplicate < 1:
        raise UserError(f"--duplicate must be in 0..1, got {args.duplicate:g}")
    if args.seeds < 1:
        raise UserError(f"--seeds must be at least 1, got {args.seeds}")
    conditions = LOSS_CONDITIONS if args.condition is None else (args.condition,)
    seeds = range(args.seed, args.seed + args.seeds)
    progress = Progress(args.episodes * len(conditions) * len(seeds) * len(rates), "loss study")
    say = (lambda text: print(text, file=sys.stderr, flush=True))
    try:
        points = loss_study(scenario, conditions, seeds, rates, args.duplicate,
                            ClockTiming(round_timeout=args.round_timeout), args.reply_timeout, args.out / "points",
                            progress, say)  # SettingsDiffer is an AnalysisError: one line, exit 2
    finally:
        progress.close()
    rows = as_json(points)
    files.atomic_write_bytes(args.out / "loss-study.json", (json.dumps(rows, indent=2) + "\n").encode())
    png = args.out / "loss-study.png"
    study_figure(points, f"{scenario.scenario.name}: {scenario.robot.modules} modules, T = {scenario.episode.steps}, "
                         f"{args.episodes} episodes, duplication {args.duplicate:.0%} with every loss", png)
    print(json.dumps(rows, indent=2) if args.json else study_table(points))
    print(f"(plot: {png}; rows: {args.out / 'loss-study.json'})")
    return 0


def storm_main(args, scenario: Scenario, options: "LaunchOptions", say) -> int:
    """--storm, and with --sample-every a soak: the table (and the slopes), exit 1 if a row fails or a process leaks."""
    from contextlib import nullcontext

    from coordinator.cli.progress import Progress
    from coordinator.faults.soak import Sampler, leaks, slope_table, slopes

    if args.storm < 1:
        raise UserError(f"--storm must be at least 1, got {args.storm}")
    if args.episodes < 6 or scenario.robot.modules < 3:
        raise UserError("--storm needs at least 6 --episodes and 3 modules")
    if args.sample_every is not None and not args.sample_every > 0:
        raise UserError(f"--sample-every must be positive, got {args.sample_every:g}")
    conditions = STORM_CONDITIONS if args.condition is None else (args.condition,)
    progress = Progress(args.episodes * len(conditions), "storm")
    sampler = (nullcontext() if args.sample_every is None
               else Sampler(args.out, args.out / "samples.jsonl", args.sample_every, say))
    try:
        with sampler:
            rows = run_storm(scenario, conditions, args.storm, args.seed, args.out, options, say, progress)
    finally:
        progress.close()
    leaked = []
    if args.sample_every is not None:
        fits = slopes(sampler.samples)
        leaked = leaks(fits)
        for row in rows:
            row.update(slopes=fits, leaks=leaked)
    print(json.dumps(rows, indent=2) if args.json else storm_table(rows))
    if args.sample_every is not None and not args.json:
        print(slope_table(fits))
        print("leaks: " + ("; ".join(leaked) if leaked else "none"))
    return 0 if all(storm_ok(r) for r in rows) and not leaked else 1


def main(args) -> int:
    from coordinator.cli.progress import Progress
    from coordinator.processes.launcher import LaunchOptions

    scenario = with_overrides(load(args.scenario), args.overrides)
    if args.modules is not None:
        if args.modules < 2:
            raise UserError(f"--modules must be at least 2, got {args.modules}")
        scenario = resized(scenario, args.modules)
    if args.episodes < 4:
        raise UserError(f"--episodes must be at least 4 (faults at a third of the run, lasting 2), got {args.episodes}")
    for flag, value in (("--reply-timeout", args.reply_timeout), ("--round-timeout", args.round_timeout)):
        if not value > 0:
            raise UserError(f"{flag} must be positive, got {value:g}")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    writable_dir(args.out)
    scenario = replace(scenario, "episode", episodes=args.episodes)
    scenario = replace(scenario, "agreement", max_rounds=min(scenario.agreement.max_rounds, MAX_ROUNDS))
    scenario = replace(scenario, "faults", loss=0.0, duplicate=0.0, delay_ms=0.0, reorder=0.0, events=[])
    options = LaunchOptions(checkpoint_every=1, reply_timeout=args.reply_timeout, round_timeout=args.round_timeout,
                            start_timeout=START_TIMEOUT)
    say = (lambda text: print(text, file=sys.stderr, flush=True))
    what = (f"a loss study, {', '.join(LOSS_CONDITIONS) if args.condition is None else args.condition}"
            if args.loss_study else args.condition or C.AGREE_END)
    say(f"dgaps faults: {scenario.scenario.name}, {scenario.robot.modules} modules, T = {scenario.episode.steps}, "
        f"{args.episodes} episodes, {what}{f', a storm of {args.storm}' if args.storm else ''}, seed {args.seed}, "
        f"reply timeout {args.reply_timeout:g} s, "
        f"round timeout {args.round_timeout:g} s, max_rounds {scenario.agreement.max_rounds}")
    t0 = time.perf_counter()
    if args.loss_study:
        if args.storm is not None:
            raise UserError("--loss-study and --storm are two different commands: give one")
        return loss_study_main(args, scenario)
    if args.storm is not None:
        return storm_main(args, scenario, options, say)
    if args.sample_every is not None:
        raise UserError("--sample-every samples a storm: give --storm K too")
    condition = args.condition or C.AGREE_END
    progress = Progress(args.episodes * len(battery_scenarios(scenario)), "faults")
    try:
        rows = run_battery(scenario, condition, args.seed, args.out, options, say, progress)
    finally:
        progress.close()
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(table(rows))
        print(f"({time.perf_counter() - t0:.0f} s; runs in {args.out})")
    ok = all(r["finished"] and r["episodes_lost"] == 0 and r["episodes_twice"] == 0 for r in rows)
    return 0 if ok else 1
