"""Checks of command-line values that several commands share, each failing with a ``UserError`` naming the flag.

Core objects: ``writable_dir`` (an output directory checked before any
work) and ``at_least`` (integer flags and their least values).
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
