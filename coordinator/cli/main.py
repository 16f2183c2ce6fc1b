"""The ``dgaps`` command line: one subcommand per module, registered below.

Core objects: ``COMMANDS`` (subcommand name -> module path and one line of
help; each module has ``add_arguments(parser)`` and ``main(args) -> int``;
``args.command_line`` holds the words after ``dgaps``),
``build_parser`` and ``main``. Bad input is one clear line on stderr and exit
status 2; an interrupted command says how to continue it.

Only the command being run is imported, and each command module imports its
heavy modules (numba, scipy, matplotlib, zenoh) inside the functions that use
them, so that ``dgaps --help`` and ``dgaps run --help`` answer at once.
"""

import argparse
import importlib
import shlex
import signal
import sys
import threading

from coordinator.analysis.errors import AnalysisError
from coordinator.errors import UserError
from scenarios.loader import ScenarioError

COMMANDS = {
    "run": ("coordinator.cli.run", "run learning: the in-process engine or N module processes over zenoh"),
    "experiment": ("coordinator.cli.experiment", "run a named experiment of the thesis's chapter 5 and write its report"),
    "list": ("coordinator.cli.listing", "list the shipped scenarios, the conditions and the shipped experiments"),
    "evaluate": ("coordinator.cli.evaluate", "test every learned policy of a run directory: non-gait trials (Table 5.1)"),
    "sweep": ("coordinator.cli.sweep", "learning rate x schedule x reward normalisation: non-gait counts and dx as a heat map"),
    "shape": ("coordinator.cli.shape", "how compact learned gaits are (aspect ratio, layers), per condition, with tests"),
    "agreed": ("coordinator.cli.agreed", "the value neighbour averaging agrees on vs the mean reward, over many episodes"),
    "render": ("coordinator.cli.render", "draw a learned policy's gait as a PNG strip and an animated GIF"),
    "watch": ("coordinator.cli.watch", "a finished run in the Rerun viewer: its recording, or one made from its actions"),
    "bandwidth": ("coordinator.cli.bandwidth", "bytes per exchange message and per module-episode for every experience encoding"),
    "faults": ("coordinator.cli.faults", "a seeded battery of faults on short zenoh runs: time to see each, episodes lost, learning"),
    "bench": ("coordinator.cli.bench", "benchmarks (engine, zenoh, cpu, hosts, codec, watch): numbers printed, --record keeps them"),
    "fuzz": ("coordinator.cli.fuzz", "hostile input at volume: every decoder, and a live run that must not learn from it"),
    "router": ("coordinator.cli.router", "a zenoh router for one host of a run over several hosts"),
    "host": ("coordinator.cli.host", "the host agent of one host of a run over several hosts: starts, watches, stops its modules"),
    "key": ("coordinator.cli.key", "write a fresh run key file (mode 600) for a run over several hosts"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


class _Version(argparse.Action):
    """--version: the installed package's version, looked up only when asked (importlib.metadata is slow to import)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, help="print dgaps's version and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        from importlib import metadata

        try:
            version = metadata.version("dgaps")
        except metadata.PackageNotFoundError:
            version = "unknown (not installed)"
        print(f"dgaps {version}")
        parser.exit(0)


def _command_in(argv: list[str]) -> str | None:
    """The subcommand named by argv: its first word that is not an option."""
    return next((word for word in argv if not word.startswith("-")), None)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser for argv: every subcommand listed, only the named one's flags added (and its module imported)."""
    parser = _Parser(prog="dgaps", description="Distributed GAPS learning for lattice modular robots.")
    parser.add_argument("--version", action=_Version)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    chosen = _command_in(argv)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            p.set_defaults(_main=mod.main, command_line=list(argv))
    return parser


def resume_command(argv: list[str]) -> str:
    """The command line that continues what argv started: the same words, --force dropped, --resume added."""
    words = [w for w in argv if w != "--force"]
    if "--resume" not in words:
        words.append("--resume")
    return shlex.join(["dgaps", *words])


def _terminated(signum, frame):
    # SIGTERM unwinds like Ctrl-C, so every command stops the children it started.
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminated)
    try:
        return int(args._main(args) or 0)
    except (ScenarioError, AnalysisError, UserError) as exc:
        print(f"dgaps {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        resumable = getattr(args, "resume", None) is not None
        hint = f"; to continue: {resume_command(argv)}" if resumable else ""
        print(f"dgaps {args.command}: interrupted{hint}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
