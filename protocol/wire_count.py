"""What one process really puts on and takes off zenoh, counted in memory: ``WireCount``.

Core objects: ``WireCount`` (tallies keyed by direction, episode and message
kind: messages, payload bytes, sealed bytes; ``write`` as JSON at exit),
``read`` (one file back), ``WIRE_DIR`` / ``wire_file`` (where a process's
file goes: ``run-<r>/wire/coordinator.json``, ``run-<r>/wire/module-<i>.json``),
``spool_file``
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
depend on when a message arrives. A process's tallies of past episodes
are spooled to ``run-<r>/wire/<process>.rows`` (``spool_file``) as the run
goes on, so what the count holds in memory does not grow with the episodes;
``write`` makes the JSON file from both and removes the spool.
"""

import json
import logging
import os
import threading
from pathlib import Path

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


def spool_file(run_dir: Path, module: int | None) -> Path:
    """Where a process's tallies of past episodes wait for its wire file: wire/coordinator.rows, wire/module-<i>.rows."""
    return wire_file(run_dir, module).with_suffix(".rows")


class WireCount:
    """Messages and bytes one process sent and received, by (direction, episode, kind).

    With a spool (``spool_to``) the tallies of past episodes leave memory:
    once a message of an episode LAG episodes later is counted, the rows of
    the episodes before go to the spool, one JSON row a line, so memory holds
    a few episodes however long the run. A message of an episode already
    spooled (more than LAG late) is kept in memory and added in at ``write``,
    which writes the same file, byte for byte, as without a spool."""

    LAG = 2
    """Episodes a tally stays in memory after a later one began (late messages of it are still usual)."""

    def __init__(self, shared: bool = True):
        """shared: counted from more than one thread (a transport with an impairment's sender thread)."""
        self._lock = threading.Lock()
        self._rows: dict[tuple[str, int, str], list[int]] = {}
        self._spool: Path | None = None
        self._spooled = NO_EPISODE  # every row of an episode up to this one is in the spool
        self._top = NO_EPISODE  # the latest episode counted
        self._add = self._add_shared if shared else self._count  # a lock costs a third of a count

    def _add_shared(self, key: tuple[str, int, str], payload: int, sealed: int) -> None:
        with self._lock:
            self._count(key, payload, sealed)

    def spool_to(self, path: Path) -> None:
        """Send the tallies of past episodes to the file at path (made afresh) from now on."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"")
        with self._lock:
            self._spool = path

    def _count(self, key: tuple[str, int, str], payload: int, sealed: int) -> None:
        row = self._rows.get(key)
        if row is None:
            row = self._rows[key] = [0, 0, 0]
        row[0] += 1
        row[1] += payload
        row[2] += sealed
        if key[1] > self._top:
            self._top = key[1]
            if self._spool is not None and self._top - self.LAG > self._spooled:
                self._spool_until(self._top - self.LAG)

    def _spool_until(self, episode: int) -> None:
        """Append the rows of episodes (spooled, episode] to the spool, sorted by (episode, direction, kind), then
        the late ones (of episodes spooled before); the rows of later episodes and episode-less ones stay (under
        the lock, when shared)."""
        keys = [key for key in self._rows if key[1] != NO_EPISODE and key[1] <= episode]
        keys.sort(key=lambda key: (key[1] <= self._spooled, key[1], key[0], key[2]))
        lines = [json.dumps([*key, *self._rows.pop(key)]) + "\n" for key in keys]
        self._spooled = episode
        try:
            with open(self._spool, "a") as f:
                f.writelines(lines)
        except OSError as exc:
            log.warning("could not spool the wire counts to %s (kept in memory from now on): %s", self._spool, exc)
            self._spool = None
            for line in lines:
                d, e, k, *v = json.loads(line)
                self._rows[(d, e, k)] = v

    def sent(self, kind: str, episode: int, payload: int, sealed: int) -> None:
        """One put of a message of ``kind`` and ``episode``: ``payload`` bytes of its encoding, ``sealed`` on the wire."""
        self._add(("sent", episode, kind), payload, sealed)

    def received(self, kind: str, episode: int, payload: int, sealed: int) -> None:
        """One delivery of a message (decoded) of ``kind`` and ``episode``: ``payload`` and ``sealed`` bytes."""
        self._add(("received", episode, kind), payload, sealed)

    def refused(self, sealed: int) -> None:
        """One delivery of ``sealed`` bytes that the receiver refused."""
        self._add(("received", NO_EPISODE, REJECTED), 0, sealed)

    def held(self) -> int:
        """Tallies held in memory (the spool's not counted)."""
        with self._lock:
            return len(self._rows)

    def rows(self) -> list[list]:
        """Every tally as a COLUMNS row, sorted (the spooled ones read back)."""
        with self._lock:
            return list(self._merged())

    def _merged(self):
        """Every row in order, the spool's and the ones in memory (lock held).

        The spool's rows in (episode, direction, kind) order are read once per direction and merged with the
        ones in memory; the rest (the late ones, written after) are added to those in memory first."""
        extra = {key: list(v) for key, v in self._rows.items()}
        for in_order, key, v in self._spooled_rows():
            if not in_order:
                have = extra.setdefault(key, [0, 0, 0])
                extra[key] = [a + b for a, b in zip(have, v)]
        memory = sorted(extra.items())
        at = 0
        for direction in ("received", "sent"):
            for in_order, key, v in self._spooled_rows():
                if not in_order or key[0] != direction:
                    continue
                while at < len(memory) and memory[at][0] < key:
                    yield [*memory[at][0], *memory[at][1]]
                    at += 1
                if at < len(memory) and memory[at][0] == key:
                    v = [a + b for a, b in zip(v, memory[at][1])]
                    at += 1
                yield [*key, *v]
            while at < len(memory) and memory[at][0][0] == direction:
                yield [*memory[at][0], *memory[at][1]]
                at += 1

    def _spooled_rows(self):
        """(in order, key, values) of every spooled row: in order when it sorts after every in-order row before."""
        if self._spool is None or not self._spool.is_file():
            return
        last = None
        with open(self._spool) as f:
            for line in f:
                d, e, k, *v = json.loads(line)
                order = (e, d, k)
                in_order = last is None or order > last
                if in_order:
                    last = order
                yield in_order, (d, e, k), v

    def write(self, path: Path, **header) -> bool:
        """The tallies and header (who counted: process, module, ...) as JSON at path, atomically; the spool removed.

        The rows are streamed from the spool: writing holds no more of them in memory than counting did.
        False (and a warning) if it cannot be written: the process is on its way out, and its exit
        status must stay the run's, not the count's."""
        path = Path(path)
        head = json.dumps({**header, "columns": list(COLUMNS), "rows": []})[:-2]  # the rows go between "[" and "]}"
        tmp = path.with_name(path.name + ".tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with self._lock, open(tmp, "w") as f:
                f.write(head)
                for n, row in enumerate(self._merged()):
                    f.write((", " if n else "") + json.dumps(row))
                f.write("]}\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            if self._spool is not None:
                self._spool.unlink(missing_ok=True)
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
