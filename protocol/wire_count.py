"""What one process really puts on and takes off zenoh, counted in memory: ``WireCount``.

Core objects: ``WireCount`` (tallies keyed by direction, episode and message
kind: messages, payload bytes, sealed bytes; ``write`` as JSON at exit),
``read`` (one file back), ``WIRE_DIR`` / ``wire_file`` (where a process's
file goes: ``run-<r>/wire/coordinator.json``, ``run-<r>/wire/module-<i>.json``)
and ``COLUMNS``.

``protocol.transport_zenoh.ZenohTransport`` holds one and updates it at
every put (``sent``) and every delivery (``received``), with the message
in hand: the kind and episode are the message's own (the one it sends, the
one it decoded), never read back from bytes; the payload is the
``protocol.messages`` body, the sealed bytes the envelope around it, what
zenoh carried. A put is counted once whatever the number of subscribers
(a broadcast is one put, N deliveries); an impaired send is counted when it
goes on the wire (a dropped one never, a duplicate twice). A delivery the
receiver refused (``protocol.envelope.REASONS``) is counted under kind
``REJECTED`` with no payload. The episode is the message's ``episode``
field (``NO_EPISODE`` for Hello, Bye, Shutdown), so the count does not
depend on when a message arrives. Nothing is written until ``write``.
"""

import json
import logging
import threading
from pathlib import Path

from protocol.files import atomic_write_bytes

log = logging.getLogger("dgaps.wire")

COLUMNS = ("direction", "episode", "kind", "messages", "payload_bytes", "sealed_bytes")
"""One row of a wire file: direction is "sent" or "received"."""
NO_EPISODE = -1
"""The episode of a message without one (Hello, Bye, Shutdown, a refused delivery)."""
REJECTED = "rejected"
"""Kind of a received envelope the receiver refused (its sealed bytes only)."""
WIRE_DIR = "wire"


def wire_file(run_dir: Path, module: int | None) -> Path:
    """run_dir/wire/coordinator.json (module None) or run_dir/wire/module-<i>.json."""
    return Path(run_dir) / WIRE_DIR / ("coordinator.json" if module is None else f"module-{int(module)}.json")


class WireCount:
    """Messages and bytes one process sent and received, by (direction, episode, kind)."""

    def __init__(self):
        self._lock = threading.Lock()  # the main thread and the impairment's sender both count
        self._rows: dict[tuple[str, int, str], list[int]] = {}

    def _add(self, key: tuple[str, int, str], payload: int, sealed: int) -> None:
        with self._lock:
            row = self._rows.get(key)
            if row is None:
                row = self._rows[key] = [0, 0, 0]
            row[0] += 1
            row[1] += payload
            row[2] += sealed

    def sent(self, kind: str, episode: int, payload: int, sealed: int) -> None:
        """One put of a message of ``kind`` and ``episode``: ``payload`` bytes of its encoding, ``sealed`` on the wire."""
        self._add(("sent", episode, kind), payload, sealed)

    def received(self, kind: str, episode: int, payload: int, sealed: int) -> None:
        """One delivery of a message (decoded) of ``kind`` and ``episode``: ``payload`` and ``sealed`` bytes."""
        self._add(("received", episode, kind), payload, sealed)

    def refused(self, sealed: int) -> None:
        """One delivery of ``sealed`` bytes that the receiver refused."""
        self._add(("received", NO_EPISODE, REJECTED), 0, sealed)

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
