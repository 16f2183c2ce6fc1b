"""A module's checkpoint on disk: theta and what it covers, in three generations.

Core objects: ``Checkpoint`` (theta, episodes completed, the module's stream
states and counters, where its process started from), ``save``, ``load``,
``forget_after``, ``sha256_of``, ``theta_path`` and ``GENERATIONS``.

Files, in ``RUN_DIR/modules/``: ``module-<i>.npy`` (theta) and
``module-<i>.json`` (the note: episodes completed, the SHA-256 of the .npy
bytes, stream states, rejected-message and impairment counters), and the
two before it as ``module-<i>.prev.npy`` / ``.prev.json`` and
``.prev2.npy`` / ``.prev2.json``. Each file is
written atomically (temporary name, rename; fsync only with ``sync``, which
the module asks for at the end of its run: fsyncing 2 files per module per
episode cost about 20 ms an episode at N = 6 here, and a rename already
survives any process crash; an OS crash may cost the last generations). A
new generation first shifts the older ones down (``.prev`` to ``.prev2``,
the current pair to ``.prev``), so a coordinator that died after some
modules had already saved its next episode can still resume from the
episode it completed, and a resume can fall back one generation further when
a file of the newest common one is damaged (docs/explanation/faults.md); a note names
its array by hash, so a crash between the renames never pairs a note with
the wrong theta: ``load`` matches notes and arrays by hash, so a truncated
or altered array, or a note that does not parse, is no checkpoint at all.
"""

import hashlib
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol import files

MODULES_DIR = "modules"
GENERATIONS = ("", ".prev", ".prev2")
"""File name infixes of the generations, newest first."""


@dataclass(frozen=True, slots=True)
class Checkpoint:
    """One saved state of a module."""

    theta: np.ndarray
    """256 x 9 parameters."""
    episodes_done: int
    """Episodes completed (learned from) when it was saved."""
    streams: dict = field(default_factory=dict)
    """bit_generator.state of the module's streams whose position is not a function of the episode (gossip, impairment)."""
    counters: dict = field(default_factory=dict)
    """What the module counted so far: rejected messages by reason, impairment drops/duplicates/reorders."""
    origin: dict = field(default_factory=dict)
    """The checkpoint the module's process started from ({episodes_done, sha256}; empty: from scratch)."""
    sha256: str = ""
    """SHA-256 of the theta file (set by ``load``)."""


def theta_path(run_dir: Path, module: int) -> Path:
    """The latest theta of module `module` in run_dir."""
    return Path(run_dir) / MODULES_DIR / f"module-{module}.npy"


def _pair(run_dir: Path, module: int, generation: str) -> tuple[Path, Path]:
    base = Path(run_dir) / MODULES_DIR / f"module-{module}{generation}"
    return base.with_name(base.name + ".npy"), base.with_name(base.name + ".json")


def _note(path: Path) -> dict | None:
    try:
        note = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return note if isinstance(note, dict) and isinstance(note.get("episodes_done"), int) else None


def _write(path: Path, data: bytes, sync: bool) -> None:
    if sync:
        files.atomic_write_bytes(path, data)
        return
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _npy(theta) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(theta, dtype=np.float64))
    return buf.getvalue()


def sha256_of(theta) -> str:
    """The SHA-256 a checkpoint file of this theta has."""
    return hashlib.sha256(_npy(theta)).hexdigest()


def save(run_dir: Path, module: int, ckpt: Checkpoint, sync: bool = False) -> None:
    """Write ckpt as the latest generation; the one it replaces becomes .prev (unless it covers the same episodes)."""
    array, note_path = _pair(run_dir, module, "")
    array.parent.mkdir(parents=True, exist_ok=True)
    current = _note(note_path)
    if current is not None and current["episodes_done"] != ckpt.episodes_done:
        # Unlink first: on ext4 a rename over an existing file forces the renamed file's data out
        # (auto_da_alloc), which made a save 4 to 6 times slower with 15 modules saving at once.
        for path in _pair(run_dir, module, GENERATIONS[-1]):
            path.unlink(missing_ok=True)
        for older, newer in zip(GENERATIONS[:0:-1], GENERATIONS[-2::-1]):
            for src, dst in zip(_pair(run_dir, module, newer), _pair(run_dir, module, older)):
                if src.exists():
                    os.replace(src, dst)
    data = _npy(ckpt.theta)
    _write(array, data, sync)
    note = {"module": module, "episodes_done": ckpt.episodes_done, "sha256": hashlib.sha256(data).hexdigest(),
            "streams": ckpt.streams, "counters": ckpt.counters, "origin": ckpt.origin}
    _write(note_path, (json.dumps(note) + "\n").encode(), sync)


def load(run_dir: Path, module: int, episodes_done: int | None = None) -> Checkpoint | None:
    """The checkpoint covering `episodes_done` episodes (None: the latest), or None if there is no such one."""
    arrays = {}
    for generation in GENERATIONS:
        path = _pair(run_dir, module, generation)[0]
        try:
            data = path.read_bytes()
        except OSError:
            continue
        arrays[hashlib.sha256(data).hexdigest()] = data
    best = None
    for generation in GENERATIONS:
        note = _note(_pair(run_dir, module, generation)[1])
        if note is None or note.get("sha256") not in arrays:
            continue
        if episodes_done is not None and note["episodes_done"] != episodes_done:
            continue
        if best is None or note["episodes_done"] > best["episodes_done"]:
            best = note
    if best is None:
        return None
    theta = np.load(io.BytesIO(arrays[best["sha256"]]))
    return Checkpoint(theta=theta, episodes_done=best["episodes_done"], streams=best.get("streams", {}),
                      counters=best.get("counters", {}), origin=best.get("origin", {}), sha256=best["sha256"])


def forget_after(run_dir: Path, module: int, episodes_done: int) -> None:
    """Remove the generations that cover more than episodes_done episodes (a resume went back before them)."""
    for generation in GENERATIONS:
        array, note_path = _pair(run_dir, module, generation)
        note = _note(note_path)
        if note is not None and note["episodes_done"] > episodes_done:
            array.unlink(missing_ok=True)
            note_path.unlink(missing_ok=True)
