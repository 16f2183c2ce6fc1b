"""``dgaps bench engine|zenoh|cpu|profile|hosts|links|codec|sign|watch``: the benchmarks, one sub-command each, and ``--record DIR``.

Core objects: ``SUBCOMMANDS`` (name -> one line of help, its flags, its
run), ``add_arguments`` and ``main``. Each run checks its flags and calls its
function of ``coordinator.bench`` (imported when it runs), which prints the
table line by line and returns the figures; with ``--record DIR`` they are
written to ``DIR/<sub-command>-<timestamp>.json`` with the command line, the
commit and the machine (``coordinator.bench.record``).
"""

import argparse
import sys
from pathlib import Path

from coordinator.cli.flags import at_least, writable_dir
from coordinator.errors import UserError
from scenarios.conditions import CONDITIONS, ConditionName as C

DEFAULT_SCENARIO = "locomotion-15"


def _say(line: str) -> None:
    print(line, flush=True)


def _note(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help=f"scenario (default: {DEFAULT_SCENARIO})")


def _engine_flags(p: argparse.ArgumentParser) -> None:
    _scenario(p)
    p.add_argument("--episodes", type=int, default=10000, metavar="N", help="episodes timed per condition (default: 10000)")
    p.add_argument("--condition", action="append", metavar="NAME",
                   help=f"condition to time; repeatable (default: every one: {', '.join(CONDITIONS)})")
    p.add_argument("--against", type=Path, metavar="TREE",
                   help="another checkout of dgaps (e.g. from git worktree add) whose engine is timed beside this one")
    p.add_argument("--repeat", type=int, default=1, metavar="K",
                   help="timings per condition and engine, median reported (default: 1)")
    p.add_argument("--env-episodes", type=int, default=20, metavar="N",
                   help="episodes of the PettingZoo env timed per schedule (default: 20; 0: none)")


def _engine(args) -> dict:
    from coordinator.bench.engine import bench_engine

    conditions = args.condition or list(CONDITIONS)
    for c in conditions:
        if c not in CONDITIONS:
            raise UserError(f"--condition {c}: not one of {', '.join(CONDITIONS)}")
    at_least(("--episodes", args.episodes, 1), ("--repeat", args.repeat, 1), ("--env-episodes", args.env_episodes, 0))
    return bench_engine(args.scenario, episodes=args.episodes, conditions=conditions, against=args.against,
                        repeat=args.repeat, env_episodes=args.env_episodes, say=_say)


def _zenoh_flags(p: argparse.ArgumentParser) -> None:
    _scenario(p)
    p.add_argument("--modules", type=int, action="append", metavar="N", help="robot sizes; repeatable (default: 6 15 30)")
    p.add_argument("--episodes", type=int, default=3, metavar="E", help="episodes of each dgaps run (default: 3)")
    p.add_argument("--rounds", type=int, default=30, metavar="K",
                   help="agree-rc's exchange capped at K rounds an episode (default: 30)")
    p.add_argument("--floor-steps", type=int, default=200, metavar="S",
                   help="timed steps of each floor step pattern (default: 200)")
    p.add_argument("--pings", type=int, default=1000, metavar="K",
                   help="adapter ping-pong round trips timed (default: 1000)")
    _against_flags(p, "measured by its own dgaps bench zenoh", "the medians of each are set side by side")


def _zenoh(args) -> dict:
    from coordinator.bench.runtime import bench_zenoh

    sizes = args.modules or [6, 15, 30]
    at_least(*(("--modules", n, 2) for n in sizes), ("--episodes", args.episodes, 1), ("--rounds", args.rounds, 1),
             ("--floor-steps", args.floor_steps, 1), ("--pings", args.pings, 1), ("--repeat", args.repeat, 1))
    return bench_zenoh(args.scenario, sizes=sizes, episodes=args.episodes, rounds=args.rounds,
                       floor_steps=args.floor_steps, pings=args.pings, against=args.against, repeat=args.repeat,
                       say=_say, note=_note)


def _cpu_flags(p: argparse.ArgumentParser, episodes: int = 3, measured: str = "measured, between a first and a "
               "last one left out") -> None:
    """The flags of the CPU benchmarks (cpu, profile): a robot of N modules, E episodes a run, the floor's length."""
    _scenario(p)
    p.add_argument("--modules", type=int, default=15, metavar="N", help="robot size (default: 15)")
    p.add_argument("--episodes", type=int, default=episodes, metavar="E",
                   help=f"episodes {measured} (default: {episodes})")
    p.add_argument("--floor-steps", type=int, default=500, metavar="S",
                   help="steps the floor times of each step pattern (default: 500)")
    p.add_argument("--floor-rounds", type=int, default=500, metavar="K",
                   help="exchange rounds the floor times (default: 500)")


def _cpu_checked(args) -> dict:
    """The CPU benchmarks' common arguments, checked."""
    at_least(("--modules", args.modules, 2), ("--episodes", args.episodes, 1), ("--floor-steps", args.floor_steps, 1),
             ("--floor-rounds", args.floor_rounds, 1))
    return dict(modules=args.modules, episodes=args.episodes, floor_steps=args.floor_steps,
                floor_rounds=args.floor_rounds, say=_say, note=_note)


def _against_flags(p: argparse.ArgumentParser, what: str, shown: str) -> None:
    """--against TREE and --repeat K (coordinator.bench.against)."""
    p.add_argument("--against", type=Path, metavar="TREE",
                   help=f"another checkout of dgaps (e.g. from git worktree add, with its .venv) {what} beside "
                        "this one, alternately")
    p.add_argument("--repeat", type=int, default=1, metavar="K",
                   help=f"runs of each checkout, in turn; {shown} (default: 1)")


def _cpu_and_against_flags(p: argparse.ArgumentParser) -> None:
    _cpu_flags(p)
    _against_flags(p, "measured by its own dgaps bench cpu", "the medians of each are set side by side")


def _cpu(args) -> dict:
    from coordinator.bench.cpu import bench_cpu

    at_least(("--repeat", args.repeat, 1))
    return bench_cpu(args.scenario, against=args.against, repeat=args.repeat, **_cpu_checked(args))


def _profile_flags(p: argparse.ArgumentParser) -> None:
    _cpu_flags(p, episodes=10, measured="profiled of each run, between a first and a last one left out")
    _against_flags(p, "profiled", "the median run of each pattern is shown")


def _profile(args) -> dict:
    from coordinator.bench.profile import bench_profile

    at_least(("--repeat", args.repeat, 1))
    return bench_profile(args.scenario, against=args.against, repeat=args.repeat, **_cpu_checked(args))


def _hosts_flags(p: argparse.ArgumentParser) -> None:
    _scenario(p)
    p.add_argument("--modules", type=int, default=6, metavar="N", help="robot size, split over two hosts (default: 6)")
    p.add_argument("--latency-ms", type=float, action="append", metavar="MS",
                   help="one-way latency of each host link; repeatable (default: 0 1 5)")
    p.add_argument("--episodes", type=int, default=10, metavar="E", help="episodes of each dgaps run (default: 10)")
    p.add_argument("--agree-episodes", type=int, default=3, metavar="E", help="episodes of the agree-rc run (default: 3)")
    p.add_argument("--pings", type=int, default=300, metavar="K", help="round trips timed for the floor (default: 300)")


def _hosts(args) -> dict | None:
    from coordinator.bench.host_links import RunFailed, bench_hosts

    if any(ms < 0 for ms in args.latency_ms or ()):
        raise UserError("--latency-ms must be non-negative")
    at_least(("--modules", args.modules, 2), ("--episodes", args.episodes, 1),
             ("--agree-episodes", args.agree_episodes, 1), ("--pings", args.pings, 1))
    try:
        return bench_hosts(args.scenario, modules=args.modules, latencies_ms=args.latency_ms, episodes=args.episodes,
                           agree_episodes=args.agree_episodes, pings=args.pings, say=_say)
    except RunFailed as exc:
        _note(f"dgaps bench hosts: error: {exc}")
        return None


def _links_flags(p: argparse.ArgumentParser) -> None:
    _scenario(p)
    p.add_argument("--modules", type=int, default=15, metavar="N", help="robot size, split over two hosts (default: 15)")
    p.add_argument("--rate", action="append", metavar="RATE",
                   help="a link rate in tc's units (12mbit, 250kbit), no loss; repeatable (default: 12mbit 1mbit 250kbit)")
    p.add_argument("--loss", type=float, action="append", metavar="P",
                   help="a loss probability of every packet on an unlimited link; repeatable (default: 0.01 0.05 0.2)")
    p.add_argument("--condition", action="append", choices=CONDITIONS, dest="conditions",
                   help="a scheme to run at every setting; repeatable (default: central agree-end agree-rc flood-id gossip)")
    p.add_argument("--episodes", type=int, default=4, metavar="E", help="episodes of each run (default: 4)")


def _links(args) -> dict:
    from coordinator.bench.links import SCHEMES, bench_links, settings_of

    at_least(("--modules", args.modules, 2), ("--episodes", args.episodes, 2))
    settings = settings_of(args.rate or (), args.loss or ())
    return bench_links(args.scenario, modules=args.modules, settings=settings,
                       schemes=tuple(args.conditions or SCHEMES), episodes=args.episodes, say=_say)


def _codec_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeat", type=int, default=300, metavar="K", help="calls per timed batch (default: 300)")


def _codec(args) -> dict:
    from coordinator.bench.codec import bench_codec

    at_least(("--repeat", args.repeat, 1))
    return bench_codec(repeat=args.repeat, say=_say)


def _sign_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--messages", type=int, default=2000, metavar="K",
                   help="messages sealed and opened per timed batch (default: 2000)")


def _sign(args) -> dict:
    from coordinator.bench.signing import bench_signing

    at_least(("--messages", args.messages, 1))
    return bench_signing(messages=args.messages, say=_say)


def _watch_flags(p: argparse.ArgumentParser) -> None:
    _scenario(p)
    p.add_argument("--modules", type=int, default=15, metavar="N", help="robot size (default: 15)")
    p.add_argument("--episodes", type=int, default=100, metavar="E", help="episodes of each run (default: 100)")
    p.add_argument("--condition", default=C.CENTRAL, choices=CONDITIONS, help="learning condition (default: %(default)s)")
    p.add_argument("--pairs", type=int, default=2, metavar="K", help="unwatched and watched runs, K of each (default: 2)")


def _watch(args) -> dict:
    from coordinator.bench.watch import bench_watch
    from coordinator.viz.recording import MissingSdk

    at_least(("--modules", args.modules, 2), ("--episodes", args.episodes, 1), ("--pairs", args.pairs, 1))
    try:
        return bench_watch(args.scenario, modules=args.modules, episodes=args.episodes, condition=args.condition,
                           pairs=args.pairs, say=_say)
    except MissingSdk as exc:
        raise UserError(str(exc)) from None


SUBCOMMANDS = {
    "engine": ("the engine's module-steps per second per condition, and the PettingZoo env's", _engine_flags, _engine),
    "zenoh": ("the zenoh runtime beside a plain zenoh-python floor, pattern by pattern", _zenoh_flags, _zenoh),
    "cpu": ("CPU per step and per exchange round: the runtime, its floor, the cores' own work",
            _cpu_and_against_flags, _cpu),
    "profile": ("where a zenoh run's CPU goes: by process, thread and step of the message path, beside the floor",
                _profile_flags, _profile),
    "hosts": ("what a host link's latency costs a run over several hosts (root: network namespaces)", _hosts_flags,
              _hosts),
    "links": ("each scheme over host links rate-limited and lossy (root: network namespaces, tc)", _links_flags,
              _links),
    "codec": ("microseconds per call of the experience codecs and the exchange messages", _codec_flags, _codec),
    "sign": ("CPU per message sealed and opened, with the run key's tag alone and with each process's signature",
             _sign_flags, _sign),
    "watch": ("what watching a zenoh run in Rerun costs: wall time watched and not, the recording's size",
              _watch_flags, _watch),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="bench", required=True, metavar="BENCHMARK", parser_class=type(p))
    for name, (help_text, flags, _) in SUBCOMMANDS.items():
        s = sub.add_parser(name, help=help_text, description=help_text)
        flags(s)
        s.add_argument("--record", type=Path, metavar="DIR",
                       help="also write the figures, the command line, the commit and the machine to "
                            f"DIR/{name}-<timestamp>.json")


def main(args) -> int:
    if args.record is not None:
        writable_dir(args.record, "--record")
    figures = SUBCOMMANDS[args.bench][2](args)
    if figures is None:
        return 1
    if args.record is not None:
        from coordinator.bench.record import write_record

        print(f"recorded in {write_record(args.record, args.bench, figures, args.command_line)}")
    return 0
