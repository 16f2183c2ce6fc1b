"""The CLI's error for bad input from the person at the keyboard.

Core objects: ``UserError`` and ``writable_dir`` (an output directory
checked before any work). ``coordinator.cli.main`` prints a UserError (and
the scenario, experiment and analysis errors) as one line and exits with
status 2.
It has a module of its own so that command modules can raise it without
importing the entry point (``python -m coordinator.cli.main`` would otherwise
hold two copies of the class).
"""

import tempfile
from pathlib import Path


class UserError(Exception):
    """Bad input from the person at the keyboard: printed as one line, exit status 2."""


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
