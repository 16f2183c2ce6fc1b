"""The project's numba decorator: ``njit``, cached per version of the compiled sources.

numba's on-disk cache checks only the decorated function's own file, so a
kernel that calls a changed function in another file would silently run the
old code. Keying the cache directory by a hash of every project file that
holds compiled code (compiled code only calls compiled code) makes any edit
to a kernel start a fresh cache. Kernels also freeze the module-level
constants they read; a file without compiled code whose constants a kernel
reads carries the line ``CONSTANTS_MARK`` and is hashed too. A
NUMBA_CACHE_DIR set by the user wins.
"""

import hashlib
import os
from pathlib import Path

import numba

_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = ("coordinator", "module_node", "protocol", "scenarios")
CONSTANTS_MARK = b"# numba: compiled kernels read this file's constants."


def _source_hash() -> str:
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        for path in sorted((_ROOT / pkg).rglob("*.py")):
            text = path.read_bytes()
            if b"@njit" in text or CONSTANTS_MARK in text:
                h.update(str(path.relative_to(_ROOT)).encode())
                h.update(text)
    return h.hexdigest()[:16]


if not os.environ.get("NUMBA_CACHE_DIR"):
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dgaps-numba"
    numba.config.CACHE_DIR = str(base / _source_hash())


def njit(fn=None, *, leaf: bool = False):
    """numba.njit with the on-disk cache; ``@njit(leaf=True)`` for the helpers of hot loops.

    numba counts references to the arrays that compiled functions pass each
    other (an atomic add and subtract per array per call); in the engine's
    innermost loops that counting took a third of the time. A leaf allocates
    no array and calls only leaves, so it is compiled without numba's
    reference counting (``_nrt=False``); its callers pass it the arrays.
    """
    def wrap(f):
        return numba.njit(cache=True, _nrt=not leaf)(f)

    return wrap if fn is None else wrap(fn)
