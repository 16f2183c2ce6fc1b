"""The run key in a file: how the secret of a run over several hosts reaches every host.

Core objects: ``write_new_key`` (a fresh key, created with mode 0600, never
over an existing file), ``read_key`` (a key file's key as hex, refused when
anyone but its owner may read or write it) and ``key_from`` (the key a
command uses: its ``--key-file``, else ``DGAPS_RUN_KEY``, else none).

The key never travels over the zenoh network: a person copies the file to
each host over an encrypted channel (scp, a secrets manager), or sets
``DGAPS_RUN_KEY`` there (docs/how-to/several-hosts.md). Commands pass it on to the
processes they start in their environment, never on a command line (which
other users can read in /proc).
"""

import os
import secrets
import stat
from pathlib import Path

from protocol.envelope import RUN_KEY_ENV, parse_run_key

KEY_BYTES = 32
"""Bytes of a fresh key (64 hex digits)."""


def write_new_key(path: Path) -> None:
    """Write a fresh key to path, readable by its owner only; FileExistsError if path exists."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(KEY_BYTES) + "\n")


def read_key(path: Path) -> str:
    """The key in path as hex; ValueError naming what is wrong (missing, open to others, not a key)."""
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"key file {path}: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"key file {path} is not a regular file")
    if st.st_mode & 0o077:
        raise ValueError(f"key file {path} may be read or written by others (mode {stat.S_IMODE(st.st_mode):o}); "
                         f"chmod 600 {path}")
    text = Path(path).read_text(errors="replace").strip()
    parse_run_key(text, f"key file {path}")
    return text


def key_from(key_file: Path | None) -> str | None:
    """The run key as hex: the key file's if given, else DGAPS_RUN_KEY's, else None; ValueError if unusable."""
    if key_file is not None:
        return read_key(key_file)
    text = os.environ.get(RUN_KEY_ENV)
    if not text:
        return None
    parse_run_key(text)
    return text.strip()
