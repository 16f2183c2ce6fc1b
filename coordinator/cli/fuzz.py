"""``dgaps fuzz``: hostile input at volume, through every decoder and into a live run.

Core objects: ``add_arguments``, ``fuzz_live`` (a real zenoh run with a
``coordinator.rigs.hostile_peer.HostilePeer`` beside it, checked against
the clean run of the same seed) and ``main``; the in-process part is
``coordinator.analysis.fuzzing.fuzz_decoders``.

Of ``--messages N``, the share ``--live`` is published into the live run
(random and mutated bytes, mutated captured envelopes, messages sealed with
a stranger's key or for another run, verbatim replays of captured genuine
envelopes) and the rest goes through every decoder in this process. It
passes when no decoder crashed, no process of the live run crashed (exit
status, no traceback in a log) and the live run equals the clean run (dx
of every episode, theta): nothing hostile was learned from. Exit status 0
then, 1 otherwise. Printed: inputs per second, rejects by decoder and
reason, the slowest input of each kind, peak RSS; ``--json`` prints it all.
numpy, zenoh and the launcher are imported when the command runs.
"""

import json
import resource
import time
from collections import Counter
from pathlib import Path

from coordinator.cli.flags import writable_dir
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


def _logged_tracebacks(directory: Path) -> list[str]:
    return sorted(p.name for p in (directory / "logs").glob("*.log") if "Traceback" in p.read_text(errors="replace"))


def fuzz_live(count: int, args) -> dict:
    """A real zenoh run with a HostilePeer publishing count messages into it, against the clean run."""
    import numpy as np

    from coordinator.engine.local import run_local
    from coordinator.results import read_metrics, run_dir
    from coordinator.rigs.hostile_peer import HostilePeer
    from coordinator.processes.launcher import LaunchError, LaunchOptions, launch_run
    from protocol.transport_zenoh import free_loopback_endpoint
    from scenarios.loader import load, replace, resized

    scenario = resized(load(args.scenario), args.modules)
    scenario = replace(scenario, "episode", episodes=args.episodes, steps=args.steps)
    endpoint = free_loopback_endpoint()
    peer = HostilePeer(endpoint, args.modules, count, args.rate, args.seed)
    out = Path(args.out)
    failure = None
    t0 = time.perf_counter()
    try:
        result = launch_run(scenario, args.condition, seed=args.seed, run=0, out=out,
                            options=LaunchOptions(connect=(endpoint,), start_timeout=60.0))
    except LaunchError as exc:
        result, failure = None, str(exc).splitlines()[0]
    finally:
        peer.close()
    seconds = time.perf_counter() - t0
    live = {"published": sum(peer.sent.values()), "published_by_kind": dict(peer.sent), "captured": len(peer.captured),
            "run_id_found": peer.run_id is not None and result is not None and peer.run_id == result.run_id,
            "seconds": round(seconds, 2), "peer_error": peer.error, "failure": failure,
            "children_peak_rss_mib": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1)}
    if result is None:
        return {**live, "crashes": 1, "equal_to_clean_run": False}
    clean = run_local(scenario, args.condition, seed=args.seed)
    rd = run_dir(out, 0)
    dx_equal = bool(np.array_equal(read_metrics(rd / "metrics.csv")["dx"], clean.dx))
    theta_diff = float(np.abs(np.load(rd / "theta.npy") - clean.theta).max())
    rejected = Counter()
    for reasons in result.timing["rejected"].values():
        rejected.update(reasons)
    tracebacks = _logged_tracebacks(rd)
    exits = result.faults.get("module_exits", {})
    return {**live, "crashes": len(tracebacks) + len(exits), "tracebacks": tracebacks, "exits": exits,
            "equal_to_clean_run": dx_equal and theta_diff <= 1e-9, "dx_equal": dx_equal, "theta_max_diff": theta_diff,
            "rejected": dict(rejected.most_common()), "rejected_by_process": result.timing["rejected"]}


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
    from coordinator.analysis.fuzzing import fuzz_decoders
    from coordinator.cli.progress import Progress

    if args.messages < 1:
        raise UserError(f"--messages must be at least 1, got {args.messages}")
    if not 0 <= args.live <= 1:
        raise UserError(f"--live must lie in 0..1, got {args.live:g}")
    for flag in ("modules", "episodes", "steps"):
        if getattr(args, flag) < 1:
            raise UserError(f"--{flag} must be at least 1, got {getattr(args, flag)}")
    if not args.rate > 0:
        raise UserError(f"--rate must be positive, got {args.rate:g}")
    if args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
    writable_dir(args.out)
    live_count = round(args.messages * args.live)
    bar = Progress(args.messages - live_count, "fuzz", unit="msg")
    try:
        decoders = fuzz_decoders(args.messages - live_count, args.seed, bar.update)
    finally:
        bar.close()
    report = {"messages": args.messages, "seed": args.seed, "decoders": decoders}
    if live_count:
        report["live"] = fuzz_live(live_count, args)
    report["pass"] = report["decoders"]["crashes"] == 0 and (
        live_count == 0 or (report["live"]["crashes"] == 0 and report["live"]["equal_to_clean_run"]))
    (Path(args.out) / "fuzz.json").write_text(json.dumps(report, indent=2) + "\n")
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print(report)
    return 0 if report["pass"] else 1
