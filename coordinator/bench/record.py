"""The JSON record of one benchmark: its figures, the command line, the commit and the machine, in one small file.

Core objects: ``write_record(directory, bench, figures, argv)`` (writes
``DIR/<bench>-<timestamp>.json``, returns its path), ``machine()`` and
``commit()``; every ``dgaps bench`` sub-command writes one with
``--record DIR``.

The record is one JSON object (schema 1)::

    {
      "schema": 1,
      "bench": "zenoh",                     # the sub-command: engine, zenoh, cpu, hosts or codec
      "written": "2026-12-21T10:15:00Z",    # UTC, when the benchmark ended
      "command": ["dgaps", "bench", ...],   # the command line as typed, argv[0] as "dgaps"
      "commit": {"sha": "40 hex digits", "dirty": false} | null,   # the checkout's HEAD (null: not a git checkout)
      "machine": {
        "cores": 2,                         # cores this process may run on (its affinity)
        "cpu_count": 2,                     # cores the machine has
        "memory_mb": 15990.1,               # MemTotal
        "load_average": [1.2, 0.9, 0.7],    # 1, 5 and 15 minutes, when the benchmark ended
        "python": "3.11.2", "numba": "0.60.0", "zenoh": "1.4.0",   # versions; "not installed" when absent
        "platform": "Linux-6.1-x86_64"
      },
      "figures": {...}                      # the sub-command's own figures: what its table prints, as numbers
    }

A figure that could not be measured (NaN, e.g. a round time of a run with
no rounds) is ``null``.

The file name's timestamp is the ``written`` time without punctuation
(``zenoh-20261221T101500Z.json``); a second record of the same sub-command
within the same second gets ``-2``, ``-3``, ... before ``.json``. The
``figures`` of each sub-command are the dict its ``coordinator.bench``
function returns (keys named as the table's columns, times in the unit the
key names: ``_ms``, ``_us``, ``_s``).
"""

import json
import math
import os
import platform
import subprocess
import time
from importlib import metadata
from pathlib import Path

SCHEMA = 1
"""The record's schema version: it changes when a key above changes meaning or goes."""
DISTRIBUTIONS = {"python": None, "numba": "numba", "zenoh": "eclipse-zenoh"}
"""Versions in the record: its key -> the installed distribution (None: the interpreter itself)."""
GIT_TIMEOUT = 10.0
"""Seconds git may take to say the commit."""
CHECKOUT = Path(__file__).resolve().parents[2]
"""The directory this package was imported from: a git checkout when dgaps runs from one."""


def commit(root: Path = CHECKOUT) -> dict | None:
    """{"sha", "dirty"} of the checkout at root, or None when it is not one (or git is not installed)."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=GIT_TIMEOUT)
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                capture_output=True, text=True, timeout=GIT_TIMEOUT)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if sha.returncode != 0 or status.returncode != 0:
        return None
    return {"sha": sha.stdout.strip(), "dirty": bool(status.stdout.strip())}


def _version(dist: str | None) -> str:
    if dist is None:
        return platform.python_version()
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine() -> dict:
    """This machine as the record describes it (see the module docstring)."""
    from coordinator.processes.process_stats import memory_total_mb

    return {"cores": len(os.sched_getaffinity(0)), "cpu_count": os.cpu_count(),
            "memory_mb": round(memory_total_mb(), 1), "load_average": [round(v, 2) for v in os.getloadavg()],
            **{key: _version(dist) for key, dist in DISTRIBUTIONS.items()}, "platform": platform.platform()}


def _finite(value):
    """value with every NaN or infinite float, however deep, as None (JSON has no NaN), numpy scalars as Python's."""
    if getattr(value, "shape", None) == ():
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def write_record(directory: Path, bench: str, figures: dict, argv: list[str]) -> Path:
    """Write the record of one benchmark into directory (made if missing); return the file's path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    now = time.gmtime()
    record = {"schema": SCHEMA, "bench": bench, "written": time.strftime("%Y-%m-%dT%H:%M:%SZ", now),
              "command": ["dgaps", *argv], "commit": commit(), "machine": machine(), "figures": _finite(figures)}
    text = json.dumps(record, indent=2, allow_nan=False) + "\n"
    stem = f"{bench}-{time.strftime('%Y%m%dT%H%M%SZ', now)}"
    for k in range(1, 1000):
        path = directory / (f"{stem}.json" if k == 1 else f"{stem}-{k}.json")
        try:
            with open(path, "x") as f:
                f.write(text)
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"{directory}: a thousand {stem} records already")
