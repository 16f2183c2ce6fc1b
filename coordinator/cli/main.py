"""The ``dgaps`` command line: one subcommand per module, registered below.

Core objects: ``COMMANDS`` (subcommand name -> module path; each module has
``add_arguments(parser)`` and ``main(args) -> int``), ``build_parser`` and
``main``. Bad input is one clear line on stderr and exit status 2.
"""

import argparse
import importlib
import signal
import sys
import threading

from scenarios.loader import ScenarioError

COMMANDS = {
    "run": ("coordinator.cli.run", "run learning: the in-process engine or N module processes over zenoh"),
    "bench": ("coordinator.cli.bench", "print the engine's module-steps per second"),
    "bench-zenoh": ("coordinator.cli.bench_zenoh", "print the zenoh runtime's round trip, step and episode times"),
    "evaluate": ("coordinator.cli.evaluate", "test every learned policy of a run directory: non-gait trials (Table 5.1)"),
    "experiment": ("coordinator.cli.experiment", "run a named experiment of the seed's chapter 5 and write its report"),
    "render": ("coordinator.cli.render", "draw a learned policy's gait as a PNG strip and an animated GIF"),
    "bandwidth": ("coordinator.cli.bandwidth", "bytes per exchange message and per module-episode for every experience encoding"),
    "faults": ("coordinator.cli.faults", "a seeded battery of faults on short zenoh runs: time to see each, episodes lost, learning"),
}


class UserError(Exception):
    """Bad input from the person at the keyboard: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dgaps", description="Distributed GAPS learning for lattice modular robots.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod = importlib.import_module(module)
        mod.add_arguments(p)
        p.set_defaults(_main=mod.main)
    return parser


def _terminated(signum, frame):
    # SIGTERM unwinds like Ctrl-C, so every command stops the children it started.
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminated)
    try:
        return int(args._main(args) or 0)
    except (ScenarioError, UserError) as exc:
        print(f"dgaps {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dgaps {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
