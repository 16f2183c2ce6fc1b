"""``dgaps faults``: a fixed, seeded battery of faults on short zenoh runs, a storm, or a loss study, as a table.

Core objects: ``add_arguments`` and ``main``. The work is in
``coordinator.faults``: ``battery.run_battery`` (every fault of the battery
and the same run without faults, a row each: how long until the fault was
seen, whether the run finished, episodes lost and counted twice, mean dx
against the clean run), ``storm.run_storm`` (``--storm K``: K faults over
one long run per condition) and ``coordinator.analysis.loss_study``
(``--loss-study``: learning under message loss and duplication in the
in-memory stack, against the loss-free run of each seed). Exchange faults
need an exchange, so the battery's condition is agree-end unless
``--condition`` says otherwise; ``--storm K --sample-every S`` is a soak
(``coordinator.faults.soak``: every process sampled, the slopes per hour). Timeouts are short (``--reply-timeout`` 1 s,
``--round-timeout`` 0.1 s) and ``agreement.max_rounds`` at most 30, to keep
the battery to a few minutes. The launcher and numpy are imported when the
command runs.
"""

import json
import shlex
import sys
import time
from pathlib import Path

from coordinator.cli.flags import writable_dir
from coordinator.errors import UserError
from scenarios.conditions import CONDITIONS, ConditionName as C
from scenarios.loader import Scenario, load, replace, resized, with_overrides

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
    p.add_argument("--lie-study", action="store_true",
                   help="instead of the battery: learning in the engine beside one lying module, every lie x "
                        "scheme x defence, --seeds runs of --episodes each; resumable (the runs already in DIR are "
                        "kept); DIR/cells.jsonl, DIR/lie-study.md and DIR/lie-study.png (docs/how-to/faults-and-resume.md)")
    p.add_argument("--loss-rates", default="0.1,0.2,0.3,0.4", metavar="P,P,...",
                   help="--loss-study: the loss probabilities (default: 0.1,0.2,0.3,0.4)")
    p.add_argument("--duplicate", type=float, default=0.1, metavar="P",
                   help="--loss-study: duplication probability of every lossy run (default: 0.1)")
    p.add_argument("--seeds", type=int, default=3, metavar="K", help="--loss-study, --lie-study: seeds S .. S+K-1, a run each (default: 3)")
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


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _rates(text: str) -> list[float]:
    try:
        rates = [float(v) for v in text.split(",")]
    except ValueError:
        raise UserError(f"--loss-rates must be comma-separated probabilities, got {text!r}") from None
    bad = [r for r in rates if not 0 < r < 1]
    if bad:
        raise UserError(f"--loss-rates must lie strictly between 0 and 1, got {bad[0]:g}")
    return rates


def lie_study_main(args, scenario: Scenario) -> int:
    """--lie-study: the runs not yet in DIR, seed after seed over every cell; DIR/cells.jsonl, the table, the report."""
    from coordinator.analysis.lie_study import SCHEMES, lie_study, study_table, todo_of, write_report
    from coordinator.progress import Progress

    if args.seeds < 1:
        raise UserError(f"--seeds must be at least 1, got {args.seeds}")
    schemes = tuple(SCHEMES) if args.condition is None else (args.condition,)
    if any(c not in SCHEMES for c in schemes):
        raise UserError(f"--lie-study runs {', '.join(SCHEMES)}; not --condition {args.condition}")
    seeds = range(args.seed, args.seed + args.seeds)
    progress = Progress(args.episodes * len(todo_of(scenario, schemes, seeds, args.out)), "lie study")
    try:
        rows = lie_study(scenario, schemes, seeds, args.out, progress, _say)
    finally:
        progress.close()
    report, plot = write_report(scenario, rows, args.out, shlex.join(["dgaps", *sys.argv[1:]]))
    print(json.dumps(rows, indent=2) if args.json else study_table(rows))
    print(f"(report: {report}; plot: {plot}; rows: {args.out / 'cells.jsonl'})")
    return 0


def loss_study_main(args, scenario: Scenario) -> int:
    """--loss-study: the runs, a line each, the table, loss-study.json and loss-study.png in --out."""
    from coordinator.analysis.loss_study import as_json, study_table, write_study
    from coordinator.core.exchange_clock import ClockTiming
    from coordinator.progress import Progress

    rates = _rates(args.loss_rates)
    if not 0 <= args.duplicate < 1:
        raise UserError(f"--duplicate must be in 0..1, got {args.duplicate:g}")
    if args.seeds < 1:
        raise UserError(f"--seeds must be at least 1, got {args.seeds}")
    conditions = LOSS_CONDITIONS if args.condition is None else (args.condition,)
    seeds = range(args.seed, args.seed + args.seeds)
    progress = Progress(args.episodes * len(conditions) * len(seeds) * len(rates), "loss study")
    try:
        points, rows, png = write_study(scenario, conditions, seeds, rates, args.duplicate,
                                        ClockTiming(round_timeout=args.round_timeout), args.reply_timeout, args.out,
                                        progress, _say)  # SettingsDiffer is an AnalysisError: one line, exit 2
    finally:
        progress.close()
    print(json.dumps(as_json(points), indent=2) if args.json else study_table(points))
    print(f"(plot: {png}; rows: {rows})")
    return 0


def storm_main(args, scenario: Scenario, options) -> int:
    """--storm, and with --sample-every a soak: the table (and the slopes); exit status 1 unless every run passed
    its checks and no process leaked."""
    from coordinator.faults.soak import slope_table
    from coordinator.faults.storm import run_soak, run_storm, storm_ok, storm_table
    from coordinator.progress import Progress

    if args.storm < 1:
        raise UserError(f"--storm must be at least 1, got {args.storm}")
    if args.episodes < 6 or scenario.robot.modules < 3:
        raise UserError("--storm needs at least 6 --episodes and 3 modules")
    if args.sample_every is not None and not args.sample_every > 0:
        raise UserError(f"--sample-every must be positive, got {args.sample_every:g}")
    conditions = STORM_CONDITIONS if args.condition is None else (args.condition,)
    progress = Progress(args.episodes * len(conditions), "storm")
    try:
        if args.sample_every is None:
            rows, fits, leaked = run_storm(scenario, conditions, args.storm, args.seed, args.out, options, _say,
                                           progress), None, []
        else:
            rows, fits, leaked = run_soak(scenario, conditions, args.storm, args.seed, args.out, options,
                                          args.sample_every, _say, progress)
    finally:
        progress.close()
    print(json.dumps(rows, indent=2) if args.json else storm_table(rows))
    if fits is not None and not args.json:
        print(slope_table(fits))
        print("leaks: " + ("; ".join(leaked) if leaked else "none"))
    return 0 if all(storm_ok(r) for r in rows) and not leaked else 1


def battery_main(args, scenario: Scenario, options) -> int:
    """The battery, the table; exit status 1 unless every run finished with every episode once."""
    from coordinator.faults.battery import battery_ok, battery_scenarios, run_battery, table
    from coordinator.progress import Progress

    t0 = time.perf_counter()
    progress = Progress(args.episodes * len(battery_scenarios(scenario)), "faults")
    try:
        rows = run_battery(scenario, args.condition or C.AGREE_END, args.seed, args.out, options, _say, progress)
    finally:
        progress.close()
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(table(rows))
        print(f"({time.perf_counter() - t0:.0f} s; runs in {args.out})")
    return 0 if battery_ok(rows) else 1


def main(args) -> int:
    from coordinator.faults.battery import battery_base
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
    rounds = scenario.agreement.max_rounds
    scenario = battery_base(scenario, args.episodes)
    if args.lie_study:  # the engine's study keeps the scenario's rounds; zenoh runs are kept short
        scenario = replace(scenario, "agreement", max_rounds=rounds)
    options = LaunchOptions(checkpoint_every=1, reply_timeout=args.reply_timeout, round_timeout=args.round_timeout)
    what = (f"a loss study, {', '.join(LOSS_CONDITIONS) if args.condition is None else args.condition}"
            if args.loss_study else "a lie study" if args.lie_study else args.condition or C.AGREE_END)
    _say(f"dgaps faults: {scenario.scenario.name}, {scenario.robot.modules} modules, T = {scenario.episode.steps}, "
         f"{args.episodes} episodes, {what}{f', a storm of {args.storm}' if args.storm else ''}, seed {args.seed}, "
         f"reply timeout {args.reply_timeout:g} s, "
         f"round timeout {args.round_timeout:g} s, max_rounds {scenario.agreement.max_rounds}")
    if args.lie_study:
        if args.storm is not None or args.loss_study:
            raise UserError("--lie-study, --loss-study and --storm are different commands: give one")
        return lie_study_main(args, scenario)
    if args.loss_study:
        if args.storm is not None:
            raise UserError("--loss-study and --storm are two different commands: give one")
        return loss_study_main(args, scenario)
    if args.storm is not None:
        return storm_main(args, scenario, options)
    if args.sample_every is not None:
        raise UserError("--sample-every samples a storm: give --storm K too")
    return battery_main(args, scenario, options)
