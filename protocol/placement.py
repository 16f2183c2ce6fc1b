"""``Placement``: what the coordinator tells a module about where it stands, for exchanges.

Core objects: ``Placement`` (frozen message), ``encode`` / ``decode`` and
``KIND``. ``protocol.messages`` has no field for a module's four faces (with
empty ones), the parity of its cell or its displacement in one step, which
the exchange cores need (``module_node.exchange``: ``start`` and agree-step's
``step``), so the zenoh runtime sends this message alongside the others, on
its own key (``protocol.keys.Keys.module_placement``).

Wire form, in the style of ``protocol.messages``: a msgpack map
``{"kind": "placement", "version": 1, "episode", "step", "module", "faces",
"parity", "displacement"}``; ``decode`` accepts exactly that and raises
``ProtocolError`` naming the field at fault; ``encode`` raises
``MisuseError`` for an invalid field of our own.

A module learns only its 2-colouring (``parity`` = cell x and y mod 2, what
the pairwise matchings use), never its cell.
"""

from dataclasses import dataclass

import msgpack
import numpy as np

from protocol.errors import MisuseError, ProtocolError
from protocol.messages import MAX_MODULES, PROTOCOL_VERSION

KIND = "placement"
NO_FACE = -1
"""``faces`` entry of a free face (or ground, or a dead module)."""
_FIELDS = ("episode", "step", "module", "faces", "parity", "displacement")
_INT_MAX = 2**63 - 1


@dataclass(frozen=True, slots=True)
class Placement:
    """Coordinator -> module: its faces and cell parity after ``step`` (``step == T``: the episode's end)."""

    episode: int
    """The episode."""
    step: int
    """The time step just played (agree-step), or T for the episode's end."""
    module: int
    """The module it is for."""
    faces: tuple[int, int, int, int]
    """Live face neighbours N, E, S, W; NO_FACE where there is none."""
    parity: tuple[int, int]
    """The module's cell (x mod 2, y mod 2)."""
    displacement: int
    """Its x-displacement in that step (-1, 0 or 1; 0 at the episode's end)."""


def _int(name, v, lo, hi):
    if isinstance(v, bool | np.bool_) or not isinstance(v, int | np.integer):
        raise ValueError(f"Placement.{name}: expected int, got {type(v).__name__}")
    v = int(v)
    if not lo <= v <= hi:
        raise ValueError(f"Placement.{name}: {v} outside {lo}..{hi}")
    return v


def _ints(name, v, length, lo, hi):
    if not isinstance(v, list | tuple | np.ndarray) or len(v) != length:
        raise ValueError(f"Placement.{name}: expected {length} ints")
    return tuple(_int(f"{name}[{k}]", x, lo, hi) for k, x in enumerate(v))


def _checked(values: dict) -> dict:
    out = {
        "episode": _int("episode", values["episode"], 0, _INT_MAX),
        "step": _int("step", values["step"], 0, _INT_MAX),
        "module": _int("module", values["module"], 0, MAX_MODULES - 1),
        "faces": _ints("faces", values["faces"], 4, NO_FACE, MAX_MODULES - 1),
        "parity": _ints("parity", values["parity"], 2, 0, 1),
        "displacement": _int("displacement", values["displacement"], -1, 1),
    }
    ids = [j for j in out["faces"] if j != NO_FACE]
    if len(set(ids)) != len(ids) or out["module"] in ids:
        raise ValueError(f"Placement.faces: {out['faces']} repeats a module or names the module itself")
    return out


def encode(msg: Placement) -> bytes:
    """msgpack bytes of msg; MisuseError if a field is invalid."""
    if not isinstance(msg, Placement):
        raise MisuseError(f"not a Placement: {type(msg).__name__}")
    try:
        values = _checked({name: getattr(msg, name) for name in _FIELDS})
    except ValueError as exc:
        raise MisuseError(str(exc)) from None
    values = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    return msgpack.packb({"kind": KIND, "version": PROTOCOL_VERSION, **values}, use_bin_type=True)


def decode(data: bytes) -> Placement:
    """The Placement in data; ProtocolError (only) if it is not a valid one."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise MisuseError(f"decode expects bytes, got {type(data).__name__}")
    if len(data) > 1024:
        raise ProtocolError(f"placement of {len(data)} bytes is too long")
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True, max_map_len=16, max_array_len=16,
                              max_str_len=64, max_bin_len=0, max_ext_len=0)
    except (ValueError, TypeError, OverflowError, RecursionError, MemoryError) as exc:
        raise ProtocolError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict) or obj.get("kind") != KIND:
        raise ProtocolError("not a placement message")
    if obj.get("version") != PROTOCOL_VERSION or isinstance(obj.get("version"), bool):
        raise ProtocolError(f"Placement: version {obj.get('version')!r:.32}, expected {PROTOCOL_VERSION}")
    if set(obj) != {"kind", "version", *_FIELDS}:
        extra = sorted(map(str, set(obj) ^ {"kind", "version", *_FIELDS}))
        raise ProtocolError(f"Placement: unexpected or missing field {extra[0]!r:.64}")
    try:
        return Placement(**_checked(obj))
    except ValueError as exc:
        raise ProtocolError(str(exc)) from None
