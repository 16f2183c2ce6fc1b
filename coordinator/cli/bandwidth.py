"""``dgaps bandwidth``: bytes per exchange message and per module per episode, every encoding.

Core objects: ``add_arguments``, ``scenario_from_args`` and ``main``; the
work is ``coordinator.analysis.bandwidth`` (``measure``, ``sweep``, ``format_table``,
``plot_sweep``). It prints the table (or, with --json, the same numbers as
JSON) and writes DIR/bandwidth.json and DIR/bandwidth-vs-T.png. The
analysis (numba, matplotlib) is imported when the command runs.
"""

import argparse
import json
from pathlib import Path

from coordinator.cli.errors import UserError, writable_dir
from scenarios.conditions import CONDITIONS
from scenarios.loader import Scenario, load, with_overrides

REPORT_FILE = "bandwidth.json"
PLOT_FILE = "bandwidth-vs-T.png"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML file (or the name of a shipped one, e.g. locomotion-15)")
    p.add_argument("--condition", choices=CONDITIONS, default="central",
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


def main(args) -> int:
    from coordinator.analysis import bandwidth as bw
    from coordinator.cli.progress import Progress
    from protocol import files

    scenario = scenario_from_args(args)
    unknown = [e for e in args.exchange or () if e not in bw.EXCHANGES]
    if unknown:
        raise UserError(f"--exchange {unknown[0]}: not one of {', '.join(bw.EXCHANGES)}")
    exchanges = tuple(dict.fromkeys(args.exchange or bw.EXCHANGES))
    writable_dir(args.out)
    train = Progress(args.episodes, f"train {args.condition}")
    swap = Progress(2 * args.sample * len(exchanges), "exchanges", unit="exchange")
    try:
        report = bw.measure(scenario, condition=args.condition, episodes=args.episodes, sample=args.sample,
                            seed=args.seed, exchanges=exchanges, train_progress=train.episodes,
                            exchange_progress=swap.update)
    finally:
        train.close()
        swap.close()
    report["sweep"] = bw.sweep(scenario, sample=args.sample, seed=args.seed)
    text = json.dumps(report, indent=1)
    files.atomic_write_bytes(args.out / REPORT_FILE, (text + "\n").encode())
    bw.plot_sweep(report["sweep"], args.out / PLOT_FILE)
    if args.json:
        print(text)
    else:
        print(bw.format_table(report))
        print(f"written to {args.out / REPORT_FILE} and {args.out / PLOT_FILE}")
    return 0
