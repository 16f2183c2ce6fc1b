"""What one process really puts on and takes off zenoh, counted in memory: ``WireCount``.

Core objects: ``WireCount`` (tallies keyed by direction, episode and message
kind: messages, payload bytes, sealed bytes; ``write`` as JSON at exit),
``peek`` (the kind and episode of an encoded message without decoding it),
``read`` (one file back), ``WIRE_DIR`` / ``wire_file`` (where a process's
file goes: ``run-<r>/wire/coordinator.json``, ``run-<r>/wire/module-<i>.json``)
and ``COLUMNS``.

``protocol.transport_zenoh.ZenohTransport`` holds one and updates it at
every put (``sent``) and every delivery (``received``): the payload is the
``protocol.messages`` body, the sealed bytes the envelope around it, what
zenoh carried. A put is counted once whatever the number of subscribers
(a broadcast is one put, N deliveries); an impaired send is counted when it
goes on the wire (a dropped one never, a duplicate twice). An envelope that
does not open is counted received under kind ``REJECTED`` with no payload.
The episode is the message's own ``episode`` field (``NO_EPISODE`` for
Hello, Bye, Shutdown), so the count does not depend on when a message
arrives. Counting costs a few byte slices, a lock and a dict update per
message (4 us measured under load 15 on this machine, against some 100 us of
CPU per zenoh put); nothing is written until ``write``.
"""

import json
import logging
import threading
from collections import defaultdict
from pathlib import Path

from protocol.files import atomic_write_bytes

log = logging.getLogger("dgaps.wire")

COLUMNS = ("direction", "episode", "kind", "messages", "payload_bytes", "sealed_bytes")
"""One row of a wire file: direction is "sent" or "received"."""
NO_EPISODE = -1
"""The episode of a message without one (Hello, Bye, Shutdown) or that cannot be read."""
REJECTED = "rejected"
"""Kind of a received envelope that did not open (its sealed bytes only)."""
UNREADABLE = "unreadable"
"""Kind of a payload whose kind cannot be read (a malformed body)."""
WIRE_DIR = "wire"
_KIND, _VERSION, _EPISODE = b"\xa4kind", b"\xa7version", b"\xa7episode"  # msgpack fixstr keys
_UINT_SIZES = {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8}


def wire_file(run_dir: Path, module: int | None) -> Path:
    """run_dir/wire/coordinator.json (module None) or run_dir/wire/module-<i>.json."""
    return Path(run_dir) / WIRE_DIR / ("coordinator.json" if module is None else f"module-{int(module)}.json")


def _uint(p: bytes, i: int) -> int:
    """The msgpack unsigned integer at p[i] (positive fixint, uint 8/16/32/64); NO_EPISODE for anything else."""
    h = p[i]
    if h < 0x80:
        return h
    size = _UINT_SIZES.get(h)
    return NO_EPISODE if size is None or len(p) < i + 1 + size else int.from_bytes(p[i + 1:i + 1 + size], "big")


def peek(payload: bytes) -> tuple[str, int]:
    """(kind, episode) of an encoded message; UNREADABLE / NO_EPISODE where the body does not say.

    ``protocol.messages.encode`` writes a map whose first pairs are kind,
    version and, where the message has one, episode: those bytes are read
    in place (a few slices, no decoding: this runs on every put and
    delivery). A body laid out otherwise is not read further.
    """
    p = payload
    try:
        if p[0] & 0xF0 != 0x80 or p[1:6] != _KIND or p[6] & 0xE0 != 0xA0:
            return UNREADABLE, NO_EPISODE
        end = 7 + (p[6] & 0x1F)
        if len(p) < end:
            return UNREADABLE, NO_EPISODE
        kind = p[7:end].decode("ascii")
        i = end + len(_VERSION) + 1
        if p[end:i - 1] != _VERSION or p[i - 1] >= 0x80 or p[i:i + len(_EPISODE)] != _EPISODE:
            return kind, NO_EPISODE
        return kind, _uint(p, i + len(_EPISODE))
    except (IndexError, UnicodeDecodeError):
        return UNREADABLE, NO_EPISODE


class WireCount:
    """Messages and bytes one process sent and received, by (direction, episode, kind)."""

    def __init__(self):
        self._lock = threading.Lock()  # the main thread and the impairment's sender both count
        self._rows: dict[tuple[str, int, str], list[int]] = defaultdict(lambda: [0, 0, 0])

    def _add(self, direction: str, payload: bytes | None, sealed: int) -> None:
        kind, episode = (REJECTED, NO_EPISODE) if payload is None else peek(payload)
        with self._lock:
            row = self._rows[(direction, episode, kind)]
            row[0] += 1
            row[1] += 0 if payload is None else len(payload)
            row[2] += sealed

    def sent(self, payload: bytes, sealed: int) -> None:
        """One put of ``payload``, ``sealed`` bytes on the wire."""
        self._add("sent", payload, sealed)

    def received(self, payload: bytes | None, sealed: int) -> None:
        """One delivery: the opened payload (None: the envelope did not open) of ``sealed`` bytes."""
        self._add("received", payload, sealed)

    def rows(self) -> list[list]:
        """Every tally as a COLUMNS row, sorted."""
        with self._lock:
            return [[d, e, k, *v] for (d, e, k), v in sorted(self._rows.items())]

    def write(self, path: Path, **header) -> bool:
        """The tallies and header (who counted: process, module, ...) as JSON at path, atomically.

        False (and a warning) if it cannot be written: the process is on its way out, and its exit
        status must stay the run's, not the count's."""
        path = Path(path)
        doc = {**header, "columns": list(COLUMNS), "rows": self.rows()}
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(path, (json.dumps(doc) + "\n").encode())
        except OSError as exc:
            log.warning("could not write the wire counts to %s: %s", path, exc)
            return False
        return True


def read(path: Path) -> dict:
    """A wire file: its header and ``rows`` as dicts of COLUMNS; ValueError naming what is wrong."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a wire count file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("columns") != list(COLUMNS) or not isinstance(doc.get("rows"), list):
        raise ValueError(f"{path}: not a wire count file (columns {COLUMNS} and rows expected)")
    rows = []
    for r in doc["rows"]:
        if not isinstance(r, list) or len(r) != len(COLUMNS):
            raise ValueError(f"{path}: a row is not {len(COLUMNS)} values: {r!r}")
        rows.append(dict(zip(COLUMNS, r)))
    return {**doc, "rows": rows}
