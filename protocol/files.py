"""Durable files: ``atomic_write_bytes`` and ``save_array``.

A reader (a resuming run, a person) sees the old file or the new one, never a
torn one: the bytes go to a temporary file that is flushed to disk and then
renamed over the target.
"""

import io
import os
from pathlib import Path

import numpy as np


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_array(path: Path, array: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, array)
    atomic_write_bytes(path, buf.getvalue())
