"""Messages between the coordinator and the modules, and their wire form.

Core objects: one frozen dataclass per message kind (``Hello``,
``EpisodeStart``, ``Observe``, ``ObserveAll``, ``Act``, ``Neighbours``,
``EpisodeEnd``, ``RoundTick``, ``RewardShare``, ``ExperienceShare``, ``ParameterShare``,
``Flood``, ``Gossip``, ``SharedUpdate``, ``RoundDone``, ``UpdateDone``,
``Bye``, ``Shutdown``, ``Placement``,
and the host agents' ``HostHello``, ``HostRun``, ``HostOrder``, ``HostAck``,
``ModuleExit``),
``Message`` (their union), ``KINDS`` (wire kind -> class), ``encode``,
``decode``, ``expect``, ``experience_of`` (the counts of an experience
field, decoded once) and ``encode_experience`` (our own table's payload,
known valid).

Wire form: a msgpack map with str keys, ``"kind"`` (the class's ``kind``,
e.g. ``"act"``), ``"version"`` (``PROTOCOL_VERSION``) and every field by
name; lists are msgpack arrays, experience is msgpack bin holding a
``protocol.experience`` payload. ``decode`` accepts exactly these maps and
raises ``ProtocolError`` for anything else, naming the problem
(``"Act.action: 9 outside 0..8"``); ``encode`` applies the same checks to our
own messages and raises ``MisuseError``. A field's annotation carries its
check, so the class definitions below are the specification; a check that
spans fields is the class's ``_invariant`` (``Placement``'s faces).

Conventions: modules have ids 0..N-1; a ``sender`` is the sending module's id,
-1 for the coordinator. ``round`` counts exchange rounds from 0 within an
episode (for per-step agreement, round = step * k + j for exchange j of k).
Field types: bool is not an int, an int is accepted (and stored as float)
where a float is expected, floats are finite, counters and ids are never
negative. On encode, numpy scalars and arrays are accepted for ints, floats,
bools and int lists and stored as plain Python values, so that equality with
a decoded message holds. Experience fields are validated by decoding them;
the tables are kept for ``experience_of``, so a receiver decodes a payload
once, and a payload made by ``encode_experience`` (a sender's own table) is
never decoded. Every field of the frequent kinds has a fast check as well
(a plain value of the right type, in range, or bytes checked before):
``encode`` and ``decode`` try those first and run the full checks, which
name the problem, only when one fails.
``Placement`` carries a module's four faces, with empty ones, its cell
parity and its displacement in one step, which the exchange cores need and
``Neighbours`` cannot say. The host agents' kinds serve runs over several
hosts (docs/how-to/several-hosts.md).
"""

import math
import numbers
import re
from dataclasses import dataclass, fields
from typing import Annotated, ClassVar, get_type_hints

import msgpack
import numpy as np

from protocol import experience, parameters
from protocol.constants import HOST_ACTIONS
from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError

PROTOCOL_VERSION = 1
NO_FACE = -1
"""``Placement.faces`` entry of a free face (or ground, or a dead module)."""
COORDINATOR_ID = -1
"""The coordinator's id: the sender of its messages and the address of messages for it (modules are 0..N-1)."""

LAUNCHER_ID = -2
"""The sender id of the launcher of a run over several hosts (it talks to the host agents)."""
MAX_MODULES = 1 << 16  # bounds ids and list lengths
MAX_TEXT = 4096  # UTF-8 bytes in a reason string
HOST_NAME = re.compile(r"[0-9a-z][0-9a-z_-]{0,31}")
"""A host's name in a run over several hosts (a key element, so no '/')."""
DECODED_KEPT = 64
"""Experience payloads whose decoded counts ``experience_of`` keeps (the latest checked)."""
INT_MAX = 2**63 - 1  # msgpack's signed range; larger ints are rejected

_UNPACK_LIMITS = dict(
    max_str_len=MAX_PAYLOAD,
    max_bin_len=MAX_PAYLOAD,
    max_array_len=MAX_PAYLOAD,
    max_map_len=64,
    max_ext_len=0,  # no extension types at all
)
# What msgpack raises on bad input (FormatError, StackError and ExtraData are
# ValueErrors, so is UnicodeDecodeError); the rest guard exotic inputs.
_UNPACK_ERRORS = (ValueError, TypeError, OverflowError, RecursionError, MemoryError)


_MISSING = object()  # a field absent from a decoded map (fails every fast check)


class _Invalid(Exception):
    """A field check failed; the caller turns it into Protocol- or MisuseError."""


def host_agent_id(modules) -> int:
    """The sender id of the host agent of these modules: -3 - the lowest (hosts have disjoint modules)."""
    return -3 - min(modules)


# --------------------------------------------------------------------------
# Field checks: each returns the value normalised to plain Python types.


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))


@dataclass(frozen=True, slots=True)
class _Int:
    lo: int
    hi: int = INT_MAX

    def describe(self) -> str:
        return f"{self.lo}..{'2**63-1' if self.hi == INT_MAX else self.hi}"

    def fast(self):
        lo, hi = self.lo, self.hi
        return lambda v: type(v) is int and lo <= v <= hi

    def check(self, v):
        if type(v) is not int:  # plain ints (all that msgpack gives) skip the slow ABC checks
            if not _is_int(v):
                raise _Invalid(f"expected int, got {type(v).__name__}")
            v = int(v)
        if not self.lo <= v <= self.hi:
            raise _Invalid(f"{v} outside {self.describe()}")
        return v


@dataclass(frozen=True, slots=True)
class _Float:
    lo: float = -math.inf

    def fast(self):
        lo, finite = self.lo, math.isfinite
        return lambda v: type(v) is float and finite(v) and v >= lo

    def check(self, v):
        if type(v) is not float:  # plain floats skip the slow ABC checks
            if not isinstance(v, numbers.Real) or isinstance(v, (bool, np.bool_)):
                raise _Invalid(f"expected float, got {type(v).__name__}")
            try:
                v = float(v)
            except OverflowError:
                raise _Invalid("int too large for a float") from None
        if not math.isfinite(v):
            raise _Invalid(f"{v} is not finite")
        if v < self.lo:
            raise _Invalid(f"{v} below {self.lo}")
        return v


@dataclass(frozen=True, slots=True)
class _Bool:
    def fast(self):
        return lambda v: type(v) is bool

    def check(self, v):
        if not isinstance(v, (bool, np.bool_)):
            raise _Invalid(f"expected bool, got {type(v).__name__}")
        return bool(v)


@dataclass(frozen=True, slots=True)
class _Text:
    pattern: re.Pattern | None = None
    """The whole text must match it (None: any text)."""
    choices: tuple[str, ...] = ()
    """The text must be one of these (empty: any text)."""

    def fast(self):
        return None  # texts are rare (Bye, Shutdown, the host agents' kinds): the full check

    def check(self, v):
        if not isinstance(v, str):
            raise _Invalid(f"expected str, got {type(v).__name__}")
        try:
            size = len(v.encode("utf-8"))
        except UnicodeEncodeError:
            raise _Invalid("not encodable as UTF-8") from None
        if size > MAX_TEXT:
            raise _Invalid(f"{size} bytes, at most {MAX_TEXT}")
        if self.pattern is not None and not self.pattern.fullmatch(v):
            raise _Invalid(f"{v[:64]!r} does not match {self.pattern.pattern}")
        if self.choices and v not in self.choices:
            raise _Invalid(f"{v[:64]!r} is not one of {', '.join(self.choices)}")
        return v


@dataclass(frozen=True, slots=True)
class _TextList:
    max_len: int = 256

    def fast(self):
        return None

    def check(self, v):
        if not isinstance(v, (list, tuple)):
            raise _Invalid(f"expected list of str, got {type(v).__name__}")
        if len(v) > self.max_len:
            raise _Invalid(f"length {len(v)} above {self.max_len}")
        out = []
        for i, x in enumerate(v):
            try:
                out.append(_Text().check(x))
            except _Invalid as exc:
                raise _Invalid(f"[{i}]: {exc}") from None
        return out


@dataclass(frozen=True, slots=True)
class _Experience:
    def fast(self):
        # Bytes checked before (received earlier, or our own from encode_experience) are valid.
        return lambda v: type(v) is bytes and v in _decoded

    def check(self, v):
        if not isinstance(v, (bytes, bytearray, memoryview)):
            raise _Invalid(f"expected bytes, got {type(v).__name__}")
        v = bytes(v)
        if v not in _decoded:
            try:
                _remember(v, experience.decode(v))
            except ProtocolError as exc:
                raise _Invalid(str(exc)) from None
        return v


@dataclass(frozen=True, slots=True)
class _Parameters:
    def fast(self):
        return None  # a parameter payload is checked by decoding it, every time

    def check(self, v):
        if not isinstance(v, (bytes, bytearray, memoryview)):
            raise _Invalid(f"expected bytes, got {type(v).__name__}")
        v = bytes(v)
        try:
            parameters.decode(v)
        except ProtocolError as exc:
            raise _Invalid(str(exc)) from None
        return v


# Payload -> its read-only count table, for the payloads checked last (oldest first).
_decoded: dict[bytes, np.ndarray] = {}


def _remember(data: bytes, table: np.ndarray) -> None:
    table.flags.writeable = False  # shared by every message that carries these bytes
    if len(_decoded) >= DECODED_KEPT:
        del _decoded[next(iter(_decoded))]
    _decoded[data] = table


@dataclass(frozen=True, slots=True)
class _IntList:
    item: _Int
    min_len: int = 0
    unique: bool = False
    """No id twice (NO_FACE excepted)."""
    max_len: int = MAX_MODULES

    def fast(self):
        if self.unique:
            return None  # rare kinds (Neighbours, Placement): the full check
        lo, hi, shortest, longest = self.item.lo, self.item.hi, self.min_len, self.max_len
        return lambda v: (type(v) is list and shortest <= len(v) <= longest and all(type(x) is int for x in v)
                          and (not v or (lo <= min(v) and max(v) <= hi)))

    def check(self, v):
        if isinstance(v, np.ndarray) and v.ndim == 1:
            v = v.tolist()
        if not isinstance(v, (list, tuple)):
            raise _Invalid(f"expected list of int, got {type(v).__name__}")
        if not self.min_len <= len(v) <= self.max_len:
            raise _Invalid(f"length {len(v)} outside {self.min_len}..{self.max_len}")
        out = []
        for i, x in enumerate(v):
            try:
                out.append(self.item.check(x))
            except _Invalid as exc:
                raise _Invalid(f"[{i}]: {exc}") from None
        ids = [x for x in out if x != NO_FACE]
        if self.unique and len(set(ids)) != len(ids):
            raise _Invalid("duplicate ids")
        return out


# Field types: the annotation names the Python type, the metadata its check.
NonNegInt = Annotated[int, _Int(0)]
PositiveInt = Annotated[int, _Int(1)]
ModuleId = Annotated[int, _Int(0, MAX_MODULES - 1)]
SenderId = Annotated[int, _Int(-1, MAX_MODULES - 1)]
Observation = Annotated[int, _Int(0, 255)]
ActionIndex = Annotated[int, _Int(0, 8)]
Real = Annotated[float, _Float()]
NonNegReal = Annotated[float, _Float(0.0)]
Flag = Annotated[bool, _Bool()]
Text = Annotated[str, _Text()]
ExperienceBytes = Annotated[bytes, _Experience()]
ParameterBytes = Annotated[bytes, _Parameters()]
ObservationList = Annotated[list[int], _IntList(_Int(-1, 255), min_len=1)]
IdList = Annotated[list[int], _IntList(_Int(0, MAX_MODULES - 1), unique=True)]
Faces = Annotated[list[int], _IntList(_Int(NO_FACE, MAX_MODULES - 1), min_len=4, max_len=4, unique=True)]
Parity = Annotated[list[int], _IntList(_Int(0, 1), min_len=2, max_len=2)]
Displacement = Annotated[int, _Int(-1, 1)]
HostName = Annotated[str, _Text(pattern=HOST_NAME)]
HostAction = Annotated[str, _Text(choices=HOST_ACTIONS)]
TextList = Annotated[list[str], _TextList()]
ExitStatus = Annotated[int, _Int(-255, 255)]

KINDS: dict[str, type] = {}
_SPECS: dict[type, tuple[tuple[str, object], ...]] = {}
_KEYS: dict[type, frozenset[str]] = {}  # the keys of each kind's map
_FAST: dict[type, tuple[tuple[str, ...], tuple]] = {}
"""Per kind without a cross-field invariant whose every field has a fast check: (names, predicates)."""


def _message(cls):
    """Register a message class: its kind and the checks of its fields."""
    hints = get_type_hints(cls, include_extras=True)
    _SPECS[cls] = tuple((f.name, hints[f.name].__metadata__[0]) for f in fields(cls))
    _KEYS[cls] = frozenset(("kind", "version", *(name for name, _ in _SPECS[cls])))
    predicates = tuple(check.fast() for _, check in _SPECS[cls])
    if None not in predicates and not hasattr(cls, "_invariant"):
        _FAST[cls] = (tuple(name for name, _ in _SPECS[cls]), predicates)
    KINDS[cls.kind] = cls
    return cls


# --------------------------------------------------------------------------
# Message kinds


@_message
@dataclass(frozen=True, slots=True)
class Hello:
    """Module -> coordinator at start-up (and to rejoin): module id, OS process id, episodes learned from."""

    kind: ClassVar[str] = "hello"
    module: ModuleId
    pid: PositiveInt
    episodes_done: NonNegInt
    """Updates its theta has had: where a rejoining module's copy of central's shared theta stands."""


@_message
@dataclass(frozen=True, slots=True)
class EpisodeStart:
    """Coordinator -> modules: the episode's learning rate, temperature, length T."""

    kind: ClassVar[str] = "episode_start"
    episode: NonNegInt
    alpha: NonNegReal
    beta: NonNegReal
    steps: PositiveInt


@_message
@dataclass(frozen=True, slots=True)
class Observe:
    """Coordinator -> one module: decide an action for this observation."""

    kind: ClassVar[str] = "observe"
    episode: NonNegInt
    step: NonNegInt
    module: ModuleId
    observation: Observation


@_message
@dataclass(frozen=True, slots=True)
class ObserveAll:
    """Coordinator -> all modules: every module's observation (index = id, -1 dead)."""

    kind: ClassVar[str] = "observe_all"
    episode: NonNegInt
    step: NonNegInt
    observations: ObservationList


@_message
@dataclass(frozen=True, slots=True)
class Act:
    """Module -> coordinator: the action chosen for an Observe(All)."""

    kind: ClassVar[str] = "act"
    episode: NonNegInt
    step: NonNegInt
    module: ModuleId
    action: ActionIndex


@_message
@dataclass(frozen=True, slots=True)
class Neighbours:
    """Coordinator -> module: its face neighbours as they stand at ``round``."""

    kind: ClassVar[str] = "neighbours"
    episode: NonNegInt
    module: ModuleId
    neighbours: IdList
    round: NonNegInt


@_message
@dataclass(frozen=True, slots=True)
class EpisodeEnd:
    """Coordinator -> module: its own displacement R_i, and mean dx (oracle)."""

    kind: ClassVar[str] = "episode_end"
    episode: NonNegInt
    module: ModuleId
    reward: Real
    mean_reward: Real


@_message
@dataclass(frozen=True, slots=True)
class RoundTick:
    """Coordinator clock -> modules: start exchange round ``round``."""

    kind: ClassVar[str] = "round_tick"
    episode: NonNegInt
    round: NonNegInt


@_message
@dataclass(frozen=True, slots=True)
class RewardShare:
    """Module -> neighbour: its current reward estimate, for reward averaging."""

    kind: ClassVar[str] = "reward_share"
    episode: NonNegInt
    round: NonNegInt
    sender: SenderId
    value: Real


@_message
@dataclass(frozen=True, slots=True)
class ExperienceShare:
    """Module -> neighbour: reward estimate and counters together (Algorithm 5)."""

    kind: ClassVar[str] = "experience_share"
    episode: NonNegInt
    round: NonNegInt
    sender: SenderId
    reward: Real
    experience: ExperienceBytes


@_message
@dataclass(frozen=True, slots=True)
class ParameterShare:
    """Module -> neighbour: its theta, for parameter averaging (params, params-agree; ``protocol.parameters``)."""

    kind: ClassVar[str] = "parameter_share"
    episode: NonNegInt
    round: NonNegInt
    sender: SenderId
    parameters: ParameterBytes


@_message
@dataclass(frozen=True, slots=True)
class Flood:
    """Module -> neighbours: module ``origin``'s R and counters (Algorithm 3)."""

    kind: ClassVar[str] = "flood"
    episode: NonNegInt
    sender: SenderId
    origin: ModuleId
    reward: Real
    experience: ExperienceBytes


@_message
@dataclass(frozen=True, slots=True)
class Gossip:
    """Module -> one neighbour: push-sum mass (Algorithm 4).

    The receiver adds ``s_reward``, ``weight`` and the experience counts to its
    own sums; its estimates are sum / weight. ``seq`` numbers a sender's pushes.
    """

    kind: ClassVar[str] = "gossip"
    episode: NonNegInt
    seq: NonNegInt
    sender: SenderId
    s_reward: Real
    weight: NonNegReal
    experience: ExperienceBytes


@_message
@dataclass(frozen=True, slots=True)
class SharedUpdate:
    """Coordinator -> a module rejoining under central: one update of the shared theta it missed.

    The update of ``episode`` as every module that took part applied it: that
    episode's alpha and beta, dx and the summed counters of the modules.
    """

    kind: ClassVar[str] = "shared_update"
    episode: NonNegInt
    alpha: NonNegReal
    beta: NonNegReal
    reward: Real
    experience: ExperienceBytes


@_message
@dataclass(frozen=True, slots=True)
class RoundDone:
    """Module -> coordinator: finished ``round``; ``converged`` as it sees it."""

    kind: ClassVar[str] = "round_done"
    episode: NonNegInt
    round: NonNegInt
    module: ModuleId
    converged: Flag
    value: Real


@_message
@dataclass(frozen=True, slots=True)
class UpdateDone:
    """Module -> coordinator: its learning update for the episode is applied."""

    kind: ClassVar[str] = "update_done"
    episode: NonNegInt
    module: ModuleId


@_message
@dataclass(frozen=True, slots=True)
class Bye:
    """Module -> coordinator: the module is leaving, and why."""

    kind: ClassVar[str] = "bye"
    module: ModuleId
    reason: Text


@_message
@dataclass(frozen=True, slots=True)
class Shutdown:
    """Coordinator -> modules: stop, and why."""

    kind: ClassVar[str] = "shutdown"
    reason: Text


@_message
@dataclass(frozen=True, slots=True)
class Placement:
    """Coordinator -> module: its faces and cell parity after ``step`` (``step == T``: the episode's end).

    A module learns only its 2-colouring (``parity``, what the pairwise
    matchings use), never its cell.
    """

    kind: ClassVar[str] = "placement"
    episode: NonNegInt
    step: NonNegInt
    """The time step just played (agree-step), or T for the episode's end."""
    module: ModuleId
    faces: Faces
    """Live face neighbours N, E, S, W; NO_FACE where there is none."""
    parity: Parity
    """The module's cell (x mod 2, y mod 2)."""
    displacement: Displacement
    """Its x-displacement in that step (0 at the episode's end)."""

    @staticmethod
    def _invariant(values: dict) -> str | None:
        if values["module"] in values["faces"]:
            return f"faces: {values['faces']} names the module itself"
        return None


# Host agents (a run over several hosts; coordinator.hosts.host_agent): between
# the launcher of ``dgaps run --hosts`` and the agent that owns a host's modules.


@_message
@dataclass(frozen=True, slots=True)
class HostHello:
    """Host agent -> launcher at start-up, repeated until answered: its name, its modules, its process id."""

    kind: ClassVar[str] = "host_hello"
    host: HostName
    modules: IdList
    pid: PositiveInt


@_message
@dataclass(frozen=True, slots=True)
class HostRun:
    """Launcher -> host agent: the flags every module process of the run gets (the agent adds its own)."""

    kind: ClassVar[str] = "host_run"
    host: HostName
    flags: TextList


@_message
@dataclass(frozen=True, slots=True)
class HostOrder:
    """Launcher -> host agent: do ``action`` (HOST_ACTIONS) to ``module``; ``index`` numbers the orders."""

    kind: ClassVar[str] = "host_order"
    host: HostName
    index: NonNegInt
    action: HostAction
    module: ModuleId
    from_checkpoint: Text
    """start: '' (from scratch), 'latest' or a number of episodes (module_node --from-checkpoint)."""


@_message
@dataclass(frozen=True, slots=True)
class HostAck:
    """Host agent -> launcher: order ``index`` done at ``done_at`` (its wall clock, s), or not, and why."""

    kind: ClassVar[str] = "host_ack"
    host: HostName
    index: NonNegInt
    done: Flag
    done_at: NonNegReal
    reason: Text


@_message
@dataclass(frozen=True, slots=True)
class ModuleExit:
    """Host agent -> launcher: a module process it started has exited with ``status`` (-N: signal N)."""

    kind: ClassVar[str] = "module_exit"
    host: HostName
    module: ModuleId
    status: ExitStatus


_WITH_EXPERIENCE = (ExperienceShare, Flood, Gossip, SharedUpdate)

Message = (
    Hello | EpisodeStart | Observe | ObserveAll | Act | Neighbours | EpisodeEnd | RoundTick
    | RewardShare | ExperienceShare | ParameterShare | Flood | Gossip | SharedUpdate | RoundDone | UpdateDone | Bye | Shutdown
    | Placement | HostHello | HostRun | HostOrder | HostAck | ModuleExit
)


# --------------------------------------------------------------------------
# Codec


def _check_fields(cls, values, error: type[ValueError]) -> dict:
    out = {}
    for name, check in _SPECS[cls]:
        try:
            out[name] = check.check(values[name])
        except _Invalid as exc:
            sep = "" if str(exc).startswith("[") else ": "
            raise error(f"{cls.__name__}.{name}{sep}{exc}") from None
    invariant = getattr(cls, "_invariant", None)
    problem = None if invariant is None else invariant(out)
    if problem is not None:
        raise error(f"{cls.__name__}.{problem}")
    return out


def _fast_values(cls, get) -> dict | None:
    """The fields as ``get(name)`` gives them if each passes its kind's fast check (plain, valid values); else None.

    The fast checks accept only values the full checks accept unchanged, so
    a None sends the caller to ``_check_fields``, which accepts or names
    the problem.
    """
    fast = _FAST.get(cls)
    if fast is None:
        return None
    names, predicates = fast
    values = {}
    for name, ok in zip(names, predicates):
        v = get(name)
        if not ok(v):
            return None
        values[name] = v
    return values


def encode(msg: Message) -> bytes:
    """msgpack bytes of ``msg``; raises MisuseError if a field is invalid."""
    cls = type(msg)
    if cls not in _SPECS:
        raise MisuseError(f"not a protocol message: {cls.__name__}")
    values = _fast_values(cls, msg.__getattribute__)
    if values is None:
        values = _check_fields(cls, {name: getattr(msg, name) for name, _ in _SPECS[cls]}, MisuseError)
    data = msgpack.packb({"kind": cls.kind, "version": PROTOCOL_VERSION, **values}, use_bin_type=True)
    if len(data) > MAX_PAYLOAD:
        raise MisuseError(f"{cls.__name__}: {len(data)} bytes exceeds MAX_PAYLOAD")
    return data


def decode(data: bytes) -> Message:
    """The message in ``data``; raises ProtocolError (only) if it is not valid."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MisuseError(f"decode expects bytes, got {type(data).__name__}")
    if len(data) > MAX_PAYLOAD:
        raise ProtocolError(f"message of {len(data)} bytes exceeds MAX_PAYLOAD")
    try:
        obj = msgpack.unpackb(data, raw=False, use_list=True, strict_map_key=True, **_UNPACK_LIMITS)
    except _UNPACK_ERRORS as exc:
        raise ProtocolError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"not a map: {type(obj).__name__}")
    kind = obj.get("kind")
    if not isinstance(kind, str):
        raise ProtocolError("missing or non-string 'kind'")
    cls = KINDS.get(kind)
    if cls is None:
        raise ProtocolError(f"unknown kind {kind[:64]!r}")
    version = obj.get("version")
    if type(version) is not int or version != PROTOCOL_VERSION:
        raise ProtocolError(f"{cls.__name__}: version {version!r:.32}, expected {PROTOCOL_VERSION}")
    if len(obj) == len(_KEYS[cls]):
        values = _fast_values(cls, lambda name: obj.get(name, _MISSING))
        if values is not None:
            return cls(**values)
    extra = obj.keys() - _KEYS[cls]
    if extra:
        raise ProtocolError(f"{cls.__name__}: unexpected field {sorted(map(repr, extra))[0]:.64}")
    missing = [name for name, _ in _SPECS[cls] if name not in obj]
    if missing:
        raise ProtocolError(f"{cls.__name__}: missing field {missing[0]!r}")
    return cls(**_check_fields(cls, obj, ProtocolError))


def encode_experience(counts: np.ndarray, scheme: str) -> bytes:
    """``experience.encode(counts, scheme)`` of our own 256 x 9 count table, remembered as checked.

    Every scheme gives back exactly the table encoded once -0.0 is +0.0
    (the codec's zeros), so that table is kept for the payload: ``encode``
    of a message carrying it and ``experience_of`` take it without decoding
    it again.
    """
    table = np.asarray(counts, dtype=np.float64) + 0.0  # a new array; -0.0 -> +0.0
    if table.shape != experience.TABLE_SHAPE:
        raise MisuseError(f"encode_experience: counts must be {experience.TABLE_SHAPE}, got {table.shape}")
    data = experience.encode(table, scheme)
    if data not in _decoded:
        _remember(data, table)
    return data


def experience_of(msg: "ExperienceShare | Flood | Gossip") -> np.ndarray:
    """The 256 x 9 counts (read-only) of ``msg.experience``, decoded once.

    ``encode`` and ``decode`` validate a payload by decoding it and keep the
    table of the last ``DECODED_KEPT`` payloads they checked, so the counts
    of a message just decoded cost nothing more. Any other payload is
    decoded now: ProtocolError if it is invalid (a message built in memory,
    never checked).
    """
    if not isinstance(msg, _WITH_EXPERIENCE):
        raise MisuseError(f"experience_of: {type(msg).__name__} carries no experience")
    data = msg.experience
    table = _decoded.get(data) if isinstance(data, bytes) else None
    if table is None:
        table = experience.decode(data)
        if isinstance(data, bytes):
            _remember(data, table)
    return table


def expect(msg: Message, cls: type):
    """``msg`` if it is a ``cls``, else ProtocolError (a peer sent the wrong kind)."""
    if cls not in _SPECS:
        raise MisuseError(f"not a protocol message class: {cls!r}")
    if not isinstance(msg, cls):
        raise ProtocolError(f"expected {cls.kind}, got {getattr(msg, 'kind', type(msg).__name__)}")
    return msg
