"""``dgaps key FILE``: write a fresh run key for a run over several hosts (docs/how-to/several-hosts.md).

Core objects: ``add_arguments`` and ``main``. The file gets mode 0600 and is
never overwritten; copy it to every host over an encrypted channel and give
it to ``dgaps run --key-file`` and ``dgaps host --key-file``.
"""

from pathlib import Path

from coordinator.errors import UserError
from protocol.key_file import write_new_key


def add_arguments(p) -> None:
    p.add_argument("file", type=Path, help="where to write the key (must not exist)")


def main(args) -> int:
    try:
        write_new_key(args.file)
    except FileExistsError:
        raise UserError(f"{args.file} exists; a key file is never overwritten (remove it first)") from None
    except OSError as exc:
        raise UserError(f"{args.file}: {exc.strerror}") from None
    print(f"wrote a new run key to {args.file} (mode 600): copy it to every host over an encrypted channel")
    return 0
