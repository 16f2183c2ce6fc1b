"""What a zenoh coordinator writes as it goes, so that a run whose coordinator died can resume.

Core objects: ``Journal`` (``run-<r>/episodes.csv``: one metrics row per
completed episode, appended and fdatasync'ed), ``recover_rows`` (the complete
rows of a journal: a torn last line and anything after a bad row dropped),
``save_state`` / ``state_files`` / ``load_states`` / ``load_state`` (``run-<r>/coordinator.json``,
the coordinator's checkpoint, written atomically, and the generation before
it, ``coordinator.prev.json``) and ``EventLog``
(``run-<r>/faults.jsonl``: what was injected and what was seen, one JSON
object a line, appended and fdatasync'ed).

The journal's rows are exactly the rows of ``coordinator.results``'
``metrics.csv`` (same columns, floats as repr), so the final metrics.csv of
a resumed run is the journal's content. docs/explanation/faults.md says how a resume
uses these files.
"""

import csv
import io
import json
import os
from pathlib import Path

from coordinator import results
from protocol import files

JOURNAL_FILE = "episodes.csv"
STATE_FILE = "coordinator.json"
PREV_STATE_FILE = "coordinator.prev.json"
EVENTS_FILE = "faults.jsonl"


def _append(path: Path, text: str) -> None:
    with open(path, "a", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fdatasync(f.fileno())


def recover_rows(path: Path, run: int) -> list[list[str]]:
    """The journal's complete rows in episode order 0, 1, ...; [] if it does not exist."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    if not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]  # a row torn by a crash mid-write
    lines = text.splitlines()
    if not lines or lines[0] != ",".join(results.METRIC_COLUMNS):
        return []
    rows = []
    for row in csv.reader(lines[1:]):
        if len(row) != len(results.METRIC_COLUMNS) or row[0] != str(run) or row[1] != str(len(rows)):
            break
        try:
            [float(v) for v in row[2:]]
        except ValueError:
            break
        rows.append(row)
    return rows


class Journal:
    """The per-episode metrics rows of run `run` in `run_dir`, durable one row at a time."""

    def __init__(self, run_dir: Path, run: int):
        self.path = Path(run_dir) / JOURNAL_FILE
        self.run = run

    def start(self, keep: int) -> list[list[str]]:
        """Keep the first `keep` complete rows (0: a fresh journal), rewrite the file; the rows kept."""
        rows = recover_rows(self.path, self.run)[:keep] if keep else []
        if len(rows) < keep:
            raise ValueError(f"{self.path} has {len(rows)} complete rows, the checkpoint needs {keep}")
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(results.METRIC_COLUMNS)
        w.writerows(rows)
        files.atomic_write_bytes(self.path, buf.getvalue().encode())
        return rows

    def append(self, episode: int, alpha: float, beta: float, dx: float, moves: int, rounds: int) -> None:
        """One completed episode's row, on disk when this returns."""
        row = [self.run, episode, repr(float(alpha)), repr(float(beta)), repr(float(dx)), int(moves), int(rounds)]
        _append(self.path, ",".join(map(str, row)) + "\n")


def _state(path: Path) -> dict | None:
    try:
        state = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return state if isinstance(state, dict) and isinstance(state.get("episodes_done"), int) else None


def save_state(run_dir: Path, state: dict) -> None:
    """The coordinator's checkpoint; the one it replaces (of other episodes) becomes the previous generation."""
    current, prev = Path(run_dir) / STATE_FILE, Path(run_dir) / PREV_STATE_FILE
    old = _state(current)
    if old is not None and old["episodes_done"] != state["episodes_done"]:
        prev.unlink(missing_ok=True)  # see module_node.checkpoint: a rename over a file costs a flush on ext4
        os.replace(current, prev)
    files.atomic_write_bytes(current, (json.dumps(state) + "\n").encode())


def state_files(run_dir: Path) -> dict[str, dict | None]:
    """The coordinator checkpoint files that exist in run_dir, name -> their state (None: damaged)."""
    return {name: _state(Path(run_dir) / name) for name in (STATE_FILE, PREV_STATE_FILE)
            if (Path(run_dir) / name).exists()}


def load_states(run_dir: Path) -> list[dict]:
    """The intact coordinator checkpoints of run_dir, newest first (a file that does not parse is left out)."""
    return sorted((s for s in state_files(run_dir).values() if s is not None), key=lambda s: -s["episodes_done"])


def load_state(run_dir: Path) -> dict | None:
    """The newest intact coordinator checkpoint, or None."""
    states = load_states(run_dir)
    return states[0] if states else None


class EventLog:
    """run-<r>/faults.jsonl: fault events, durable as they happen."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / EVENTS_FILE
        self.events: list[dict] = []

    def start(self, keep=None) -> None:
        """A fresh log, or (resume) the events of the old one for which keep(event) is true."""
        old = []
        if keep is not None and self.path.exists():
            for line in self.path.read_text(encoding="utf-8").splitlines():
                try:
                    event = json.loads(line)
                except ValueError:
                    break  # torn by a crash
                if keep(event):
                    old.append(event)
        self.events = old
        text = "".join(json.dumps(e) + "\n" for e in old)
        files.atomic_write_bytes(self.path, text.encode())

    def append(self, event: dict) -> None:
        self.events.append(event)
        _append(self.path, json.dumps(event) + "\n")
