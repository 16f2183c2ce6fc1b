"""Flags and checks of command-line values that several commands share; a bad value is a ``UserError`` naming its flag.

Core objects: ``writable_dir`` (an output directory checked before any
work), ``at_least`` (integer flags and their least values),
``add_cluster_argument`` and ``check_grid_flags`` (``dgaps experiment``'s and
``dgaps sweep``'s).
"""

import tempfile
from pathlib import Path

from coordinator.errors import UserError


def writable_dir(path: Path, flag: str = "--out") -> None:
    """UserError naming flag unless directory path can be made and written in (what the probe made is removed)."""
    path = Path(path)
    made = [p for p in (path, *path.parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise UserError(f"{flag} {path}: cannot write there ({exc.strerror or exc})") from None
    finally:
        for p in made:  # deepest first: a command that fails later on other input leaves no empty folder
            try:
                p.rmdir()
            except OSError:
                pass


def at_least(*checks: tuple[str, int | None, int]) -> None:
    """UserError for the first (flag, value, least) whose value is below least (None: not given, not checked)."""
    for flag, value, least in checks:
        if value is not None and value < least:
            raise UserError(f"{flag} must be at least {least}, got {value}")


def add_cluster_argument(p) -> None:
    """The ``--cluster ADDRESS|local`` flag of ``dgaps experiment`` and ``dgaps sweep`` (coordinator.runs.cluster)."""
    p.add_argument("--cluster", metavar="ADDRESS|local",
                   help="run every (condition, run) as a task on a Dask scheduler, e.g. tcp://10.0.0.1:8786; "
                        "'local' starts a LocalCluster of --workers processes here (default: a process pool)")


def check_grid_flags(args) -> None:
    """--runs, --episodes, --trials and --workers at least 1, --seed not negative (dgaps experiment and sweep)."""
    at_least(*((f"--{flag}", getattr(args, flag), 1) for flag in ("runs", "episodes", "trials", "workers")))
    if args.seed is not None and args.seed < 0:
        raise UserError(f"--seed must be non-negative, got {args.seed}")
