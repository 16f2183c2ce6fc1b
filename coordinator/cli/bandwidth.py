"""``dgaps bandwidth``: bytes per exchange message and per module per episode, every encoding.

Core objects: ``add_arguments``, ``scenario_from_args`` and ``main``; the
work is ``coordinator.analysis.bandwidth.bandwidth_study`` (``measure`` and
``sweep``, written to DIR/bandwidth.json and plotted to
DIR/bandwidth-vs-T.png). It prints the table (``format_table``; with --json,
the same numbers as JSON). With ``--run RUNDIR`` it reads instead what a
zenoh run's processes counted on the wire (``run-<r>/wire/``), replays the
same run in memory, prints the two side by side (``format_wire``) and writes
DIR/bandwidth-wire.json (``wire_study``). The analysis (numba, matplotlib)
is imported when the command runs.
"""

import argparse
import json
import sys
from pathlib import Path

from coordinator.cli.flags import writable_dir
from coordinator.errors import UserError
from scenarios.conditions import CONDITIONS, ConditionName as C
from scenarios.loader import Scenario, load, with_overrides

REPORT_FILE = "bandwidth.json"
WIRE_FILE = "bandwidth-wire.json"
PLOT_FILE = "bandwidth-vs-T.png"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", help="scenario TOML file (or the name of a shipped one, e.g. locomotion-15); "
                                               "not with --run")
    p.add_argument("--run", type=Path, metavar="RUNDIR",
                   help="a zenoh run's directory (DIR or DIR/run-<r>): its wire counts beside the same run in memory")
    p.add_argument("--no-memory", action="store_true", help="with --run: the wire counts only, no in-memory replay")
    p.add_argument("--condition", choices=CONDITIONS, default=C.CENTRAL,
                   help="condition the learned policy is trained under (default: central)")
    p.add_argument("--exchange", action="append", metavar="NAME",
                   help="exchange condition to measure, repeatable (default: every condition that exchanges at an "
                        "episode's end, agree-rc first)")
    p.add_argument("--episodes", type=int, default=20000, metavar="N",
                   help="training episodes of the learned policy (default: 20000)")
    p.add_argument("--sample", type=int, default=20, metavar="K",
                   help="episodes played per policy, each followed by every exchange (default: 20)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed of every random stream (default: 0)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", dest="overrides",
                   help="override one scenario value, TOML syntax; repeatable")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of the table")
    p.add_argument("--out", type=Path, default=Path("runs/bandwidth"), metavar="DIR",
                   help=f"where {REPORT_FILE} and {PLOT_FILE} go (default: runs/bandwidth)")


def scenario_from_args(args) -> Scenario:
    scenario = with_overrides(load(args.scenario), args.overrides)
    for flag, value in (("--episodes", args.episodes), ("--sample", args.sample)):
        if value < 1:
            raise UserError(f"{flag} must be at least 1, got {value}")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    return scenario


def _note(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def wire_main(args) -> int:
    """--run: every run directory's wire report, printed and written to --out."""
    from coordinator.analysis import bandwidth as bw

    if args.scenario is not None:
        raise UserError("--run takes the scenario from the run directory: give no SCENARIO")
    if not args.run.is_dir():
        raise UserError(f"--run {args.run}: no such directory")
    writable_dir(args.out)
    reports = bw.wire_study(args.run, args.out / WIRE_FILE, memory=not args.no_memory, say=_note)
    if args.json:
        print(json.dumps(reports, indent=1))
    else:
        print("\n\n".join(bw.format_wire(r) for r in reports))
        print(f"written to {args.out / WIRE_FILE}")
    return 0


def main(args) -> int:
    from coordinator.analysis import bandwidth as bw
    from coordinator.progress import Progress

    if args.run is not None:
        return wire_main(args)
    if args.scenario is None:
        raise UserError("give a SCENARIO (or --run RUNDIR)")
    if args.no_memory:
        raise UserError("--no-memory goes with --run")
    scenario = scenario_from_args(args)
    unknown = [e for e in args.exchange or () if e not in bw.MEASURED_EXCHANGES]
    if unknown:
        raise UserError(f"--exchange {unknown[0]}: not one of {', '.join(bw.MEASURED_EXCHANGES)}")
    exchanges = tuple(dict.fromkeys(args.exchange or bw.MEASURED_EXCHANGES))
    writable_dir(args.out)
    train = Progress(args.episodes, f"train {args.condition}")
    swap = Progress(2 * args.sample * len(exchanges), "exchanges", unit="exchange")
    try:
        report = bw.bandwidth_study(scenario, condition=args.condition, episodes=args.episodes, sample=args.sample,
                                    seed=args.seed, exchanges=exchanges, report_file=args.out / REPORT_FILE,
                                    plot_file=args.out / PLOT_FILE, train_progress=train.episodes,
                                    exchange_progress=swap.update)
    finally:
        train.close()
        swap.close()
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(bw.format_table(report))
        print(f"written to {args.out / REPORT_FILE} and {args.out / PLOT_FILE}")
    return 0
