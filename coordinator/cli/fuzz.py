"""``dgaps fuzz``: hostile input at volume, through every decoder and into a live run.

Core objects: ``add_arguments`` and ``main``; the work is
``coordinator.analysis.fuzzing.fuzz`` (the decoders in this process, a real
zenoh run with a hostile peer beside it, checked against the clean run of
the same seed).

It passes when no decoder crashed, no process of the live run crashed and
the live run equals the clean run: exit status 0 then, 1 otherwise.
Printed: inputs per second, rejects by decoder and reason, the slowest
input of each kind, peak RSS; ``--json`` prints it all, and fuzz.json in
--out holds it.
The fuzzing is imported when the command runs.
"""

import json
from pathlib import Path

from coordinator.cli.flags import at_least, writable_dir
from coordinator.errors import UserError
from scenarios.conditions import CONDITIONS, ConditionName as C

TOP_REASONS = 8
"""Reasons printed per decoder (--json has all)."""


def add_arguments(p) -> None:
    p.add_argument("--messages", type=int, default=100_000, metavar="N", help="hostile inputs in all (default: 100000)")
    p.add_argument("--live", type=float, default=0.02, metavar="SHARE",
                   help="share of them published into a live zenoh run (default: 0.02; 0: no live run)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the inputs and of the live run (default: 0)")
    p.add_argument("--scenario", default="locomotion-15", help="the live run's scenario (default: locomotion-15)")
    p.add_argument("--modules", type=int, default=6, metavar="N", help="the live run's modules (default: 6)")
    p.add_argument("--episodes", type=int, default=20, metavar="E", help="the live run's episodes (default: 20)")
    p.add_argument("--steps", type=int, default=15, metavar="T", help="the live run's episode length (default: 15)")
    p.add_argument("--condition", choices=CONDITIONS, default=C.AGREE_END, help="the live run's condition (default: %(default)s)")
    p.add_argument("--rate", type=float, default=2000.0, metavar="PER_S",
                   help="messages per second the hostile peer publishes at most (default: 2000)")
    p.add_argument("--out", type=Path, default=Path("runs/fuzz"), metavar="DIR",
                   help="the live run's directory and fuzz.json (default: runs/fuzz)")
    p.add_argument("--json", action="store_true", help="print the whole result as JSON")


def _print(report: dict) -> None:
    d = report["decoders"]
    print(f"in-process: {d['inputs']} inputs through every decoder in {d['seconds']} s "
          f"({d['per_s']:.0f} inputs/s), crashes: {d['crashes']}, peak RSS {d['peak_rss_mib']} MiB")
    for decoder, outcomes in d["outcomes"].items():
        top = sorted(outcomes.items(), key=lambda kv: -kv[1])
        print(f"  {decoder:<10} " + ", ".join(f"{r}: {n}" for r, n in top[:TOP_REASONS])
              + (f", ... ({len(top) - TOP_REASONS} more reasons)" if len(top) > TOP_REASONS else ""))
    slow = max(d["slowest_ms"].items(), key=lambda kv: kv[1]["ms"])
    print(f"  slowest input: {slow[1]['ms']} ms ({slow[0]}, {slow[1]['bytes']} bytes)")
    for sample in d["crash_samples"]:
        print(f"  CRASH {sample}")
    live = report.get("live")
    if live is not None:
        print(f"live run: {live['published']} published in {live['seconds']} s "
              f"({', '.join(f'{k}: {n}' for k, n in live['published_by_kind'].items())}); "
              f"crashes: {live['crashes']}; equal to the clean run: {'yes' if live['equal_to_clean_run'] else 'NO'}")
        if live.get("rejected"):
            print("  rejected: " + ", ".join(f"{r}: {n}" for r, n in live["rejected"].items()))
        for key in ("failure", "peer_error"):
            if live.get(key):
                print(f"  {key}: {live[key]}")
    print("PASS" if report["pass"] else "FAIL")


def main(args) -> int:
    from coordinator.analysis.fuzzing import LiveRun, fuzz
    from coordinator.progress import Progress

    at_least(("--messages", args.messages, 1))
    if not 0 <= args.live <= 1:
        raise UserError(f"--live must lie in 0..1, got {args.live:g}")
    at_least(*((f"--{flag}", getattr(args, flag), 1) for flag in ("modules", "episodes", "steps")))
    if not args.rate > 0:
        raise UserError(f"--rate must be positive, got {args.rate:g}")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    writable_dir(args.out)
    live = LiveRun(scenario=args.scenario, modules=args.modules, episodes=args.episodes, steps=args.steps,
                   condition=args.condition, rate=args.rate, out=Path(args.out))
    bar = Progress(args.messages - round(args.messages * args.live), "fuzz", unit="msg")
    try:
        report = fuzz(args.messages, args.live, args.seed, live, bar.update)
    finally:
        bar.close()
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print(report)
    return 0 if report["pass"] else 1
