"""The project's numba decorator: ``njit``, cached per version of the compiled sources.

Core objects: ``njit`` and ``defer_compilation`` (a process that should not
load numba unless it must).

numba's on-disk cache checks only the decorated function's own file, so a
kernel that calls a changed function in another file would silently run the
old code. Keying the cache directory by a hash of every project file that
holds compiled code (compiled code only calls compiled code) makes any edit
to a kernel start a fresh cache. Kernels also freeze the module-level
constants they read; a file without compiled code whose constants a kernel
reads carries the line ``CONSTANTS_MARK`` and is hashed too. A
NUMBA_CACHE_DIR set by the user wins.

Deferred compilation (``defer_compilation``, called by a module process
before it imports any kernel): numba's LLVM is about 70 MB resident per
process and loading the cached kernels about a second of start-up, while a
module's own work per step is a softmax over nine numbers. Then kernels
marked ``plain`` run as plain Python, giving the same bits (IEEE double
arithmetic in the same order and the C library's exp, which numba calls
too; tests/test_gaps.py checks a run of the engine both ways), and the
first call of any other kernel (the experience codec's bit fields rely on
numba's fixed-width integers) imports numba and compiles every kernel of
the process, from the cache.
"""

import hashlib
import os
import sys
from pathlib import Path

_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = ("coordinator", "module_node", "protocol", "scenarios")
CONSTANTS_MARK = b"# numba: compiled kernels read this file's constants."

_state = {"deferred": False, "compiled": False}
_kernels: list[tuple] = []  # deferred mode: (function, leaf, inline) of every kernel defined so far


def _source_hash() -> str:
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        for path in sorted((_ROOT / pkg).rglob("*.py")):
            text = path.read_bytes()
            if b"@njit" in text or CONSTANTS_MARK in text:
                h.update(str(path.relative_to(_ROOT)).encode())
                h.update(text)
    return h.hexdigest()[:16]


def _numba():
    """numba, its cache directory set (once)."""
    import numba

    if not _state["compiled"]:
        _state["compiled"] = True
        if not os.environ.get("NUMBA_CACHE_DIR"):
            base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "dgaps-numba"
            numba.config.CACHE_DIR = str(base / _source_hash())
    return numba


def _compiled(f, leaf: bool, inline: bool):
    if inline:
        return _numba().njit(cache=True, inline="always")(f)
    return _numba().njit(cache=True, _nrt=not leaf)(f)


def defer_compilation() -> None:
    """From now on kernels are plain Python until one not marked plain is called (see the module docstring)."""
    if _kernels or _state["compiled"]:
        raise RuntimeError("defer_compilation must come before any kernel is defined")
    _state["deferred"] = True


def deferred() -> bool:
    """Whether this process still runs its kernels uncompiled."""
    return _state["deferred"]


def _compile_all() -> None:
    """Compile every kernel and rebind each module's name to it (numba resolves a kernel's callees there)."""
    _state["deferred"] = False
    for f, leaf, inline in _kernels:
        setattr(sys.modules[f.__module__], f.__name__, _compiled(f, leaf, inline))
    _kernels.clear()


class _Deferred:
    """A kernel that compiles (every kernel of the process) at its first call."""

    __slots__ = ("fn", "__wrapped__")

    def __init__(self, fn):
        self.fn = fn
        self.__wrapped__ = fn

    def __call__(self, *args):
        if _state["deferred"]:
            _compile_all()
        return getattr(sys.modules[self.fn.__module__], self.fn.__name__)(*args)


def njit(fn=None, *, leaf: bool = False, plain: bool = False, inline: bool = False):
    """numba.njit with the on-disk cache; ``@njit(leaf=True)`` for the small functions of hot loops.

    numba counts references to the arrays that compiled functions pass each
    other (an atomic add and subtract per array per call); in the engine's
    innermost loops that counting took a third of the time. A leaf allocates
    no array and calls only leaves, so it is compiled without numba's
    reference counting (``_nrt=False``); its callers pass it the arrays.
    ``plain``: the kernel gives the same bits as plain Python (see
    ``defer_compilation``). ``inline``: numba puts the function's body into
    every kernel that calls it (for the bit readers and writers of the
    experience codec, called a few times per count: a call each took about
    40 % of a payload's encoding and decoding).
    """
    def wrap(f):
        if not _state["deferred"]:
            return _compiled(f, leaf, inline)
        _kernels.append((f, leaf, inline))
        return f if plain else _Deferred(f)

    return wrap if fn is None else wrap(fn)
