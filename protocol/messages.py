"""Messages between the coordinator and the modules, and their wire form.

Core objects: one frozen ``msgspec.Struct`` per message kind (``Hello``,
``EpisodeStart``, ``Observe``, ``ObserveAll``, ``Act``, ``Neighbours``,
``EpisodeEnd``, ``RoundTick``, ``RewardShare``, ``ExperienceShare``, ``ParameterShare``,
``Flood``, ``Gossip``, ``SharedUpdate``, ``RoundDone``, ``UpdateDone``,
``Bye``, ``Shutdown``, ``Placement``, and the host agents' ``HostHello``,
``HostRun``, ``HostOrder``, ``HostAck``, ``ModuleExit`` and, in a signed
run, ``HostKeys`` and ``RunKeys``), ``Message`` (their
union), ``KINDS`` (kind name -> class), ``encode``, ``decode``, ``expect``,
``experience_of`` (the counts an experience field carries), ``parameters_of``
(the theta a parameter field carries), ``sender_error``
(does a body name the sender its envelope says), ``seal_message`` /
``open_message`` (a message in and out of its envelope: the check at the
boundary) and ``check_sends`` (the send-side check).

Wire form: a msgpack array, the kind's tag (a small int, ``TAG``) first,
then every field in the order declared below; lists are msgpack arrays,
an experience is msgpack bin holding a ``protocol.experience`` payload.
The protocol's version is not repeated here: it is the first byte of the
envelope every message travels in (``protocol.envelope.PROTOCOL_VERSION``). One typed
``msgspec`` decoder per process takes any kind in one call and checks
every field as the annotations below say (the class definitions are the
specification): ranges and lengths are ``Meta`` bounds, fixed vocabularies
``Literal``s, unknown or missing fields and trailing bytes are refused,
bool is not an int, an int is accepted (and held as a float) where a float
is expected, floats are finite; a check that spans fields is the class's
``__post_init__``. ``decode`` raises ``ProtocolError`` (only) naming the
problem (``"Act.action: expected int <= 8, got 9"``).

An experience field is decoded once, by the receiver's decoder, into a
``protocol.experience.Payload`` that holds the bytes and their counts; a
sender makes its own with ``Payload.of`` (its table kept, never decoded).
A ``ParameterShare``'s theta likewise: decoded once by the receiver's
decoder into a ``protocol.parameters.Parameters``; its sender sends the
bytes of ``protocol.parameters.encode``.

Sending checks nothing by default: our own messages are built by our own
code. ``check_sends(True)`` (the test suite, ``dgaps run --check-sends``,
``CHECK_SENDS_ENV`` in a child's environment) makes ``encode`` decode what
it made and raise ``MisuseError`` naming the problem. On encode, numpy
scalars and arrays are written as the plain values they hold.

Conventions: modules have ids 0..N-1; a ``sender`` is the sending module's
id, -1 for the coordinator. ``round`` counts exchange rounds from 0 within
an episode (for per-step agreement, round = step * k + j for exchange j of
k). ``sent_by`` (a class attribute) says who may send a kind: a field that
names the sender, or the coordinator, the launcher, a host agent.
``Placement`` carries a module's four faces, with empty ones, its cell
parity and its displacement in one step, which the exchange cores need and
``Neighbours`` cannot say. The host agents' kinds serve runs over several
hosts (docs/how-to/several-hosts.md).
"""

import os
import re
import sys
from typing import Annotated, ClassVar, Literal

import msgspec
import numpy as np

from protocol.constants import HOST_ACTIONS
from protocol.envelope import Seal
from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError
from protocol.experience import Payload
from protocol.parameters import Parameters

NO_FACE = -1
"""``Placement.faces`` entry of a free face (or ground, or a dead module)."""
COORDINATOR_ID = -1
"""The coordinator's id: the sender of its messages and the address of messages for it (modules are 0..N-1)."""
LAUNCHER_ID = -2
"""The sender id of the launcher of a run over several hosts (it talks to the host agents)."""
MAX_MODULES = 1 << 16  # bounds ids and list lengths
MAX_TEXT = 4096  # characters in a reason string
HOST_NAME = re.compile(r"[0-9a-z][0-9a-z_-]{0,31}")
"""A host's name in a run over several hosts (a key element, so no '/')."""
INT_MAX = 2**63 - 1  # msgpack's signed range; larger ints are rejected
CHECK_SENDS_ENV = "DGAPS_CHECK_SENDS"
"""Environment variable: "1" turns the send-side check on in a process (and the children it starts)."""


def host_agent_id(modules) -> int:
    """The sender id of the host agent of these modules: -3 - the lowest (hosts have disjoint modules)."""
    return -3 - min(modules)


# --------------------------------------------------------------------------
# Field types: the annotation is the check.

_DBL_MAX = sys.float_info.max


def _int(lo: int, hi: int = INT_MAX):
    return Annotated[int, msgspec.Meta(ge=lo, le=hi)]


NonNegInt = _int(0)
PositiveInt = _int(1)
ModuleId = _int(0, MAX_MODULES - 1)
SenderId = _int(COORDINATOR_ID, MAX_MODULES - 1)
Observation = _int(0, 255)
ActionIndex = _int(0, 8)
Real = Annotated[float, msgspec.Meta(ge=-_DBL_MAX, le=_DBL_MAX)]  # NaN fails both bounds: finite
NonNegReal = Annotated[float, msgspec.Meta(ge=0.0, le=_DBL_MAX)]
Text = Annotated[str, msgspec.Meta(max_length=MAX_TEXT)]
ObservationList = Annotated[list[_int(-1, 255)], msgspec.Meta(min_length=1, max_length=MAX_MODULES)]
IdList = Annotated[list[ModuleId], msgspec.Meta(max_length=MAX_MODULES)]
Faces = Annotated[list[_int(NO_FACE, MAX_MODULES - 1)], msgspec.Meta(min_length=4, max_length=4)]
Parity = Annotated[list[_int(0, 1)], msgspec.Meta(min_length=2, max_length=2)]
Displacement = _int(-1, 1)
HostName = Annotated[str, msgspec.Meta(pattern=f"^{HOST_NAME.pattern}$")]
HostAction = Literal[HOST_ACTIONS]
TextList = Annotated[list[Text], msgspec.Meta(max_length=256)]
ExitStatus = _int(-255, 255)
PublicKey = Annotated[bytes, msgspec.Meta(min_length=32, max_length=32)]
"""An Ed25519 public key, raw (``protocol.identity``)."""


def _unique(cls: str, field: str, ids) -> None:
    named = [j for j in ids if j != NO_FACE]
    if len(set(named)) != len(named):
        raise MisuseError(f"{cls}.{field}: duplicate ids in {list(ids)[:8]}")


class _Kind(msgspec.Struct, frozen=True, forbid_unknown_fields=True, array_like=True, gc=False):
    """A message kind: its fields are its wire form, in order, after its tag."""

    kind: ClassVar[str]
    """The kind's name (counts, logs): "act", "observe_all", ..."""
    sent_by: ClassVar[str] = "coordinator"
    """Who may send it: "coordinator", "launcher", "coordinator or launcher", "host agent", or the field naming the sender."""


# --------------------------------------------------------------------------
# Message kinds (the tag is the wire's; the kind's name is for people)


class Hello(_Kind, tag=1):
    """Module -> coordinator at start-up (and to rejoin): module id, OS process id, episodes learned from."""

    kind: ClassVar[str] = "hello"
    sent_by: ClassVar[str] = "module"
    module: ModuleId
    pid: PositiveInt
    episodes_done: NonNegInt
    """Updates its theta has had: where a rejoining module's copy of central's shared theta stands."""


class EpisodeStart(_Kind, tag=2):
    """Coordinator -> modules: the episode's learning rate, temperature, length T."""

    kind: ClassVar[str] = "episode_start"
    episode: NonNegInt
    alpha: NonNegReal
    beta: NonNegReal
    steps: PositiveInt


class Observe(_Kind, tag=3):
    """Coordinator -> one module: decide an action for this observation."""

    kind: ClassVar[str] = "observe"
    episode: NonNegInt
    step: NonNegInt
    module: ModuleId
    observation: Observation


class ObserveAll(_Kind, tag=4):
    """Coordinator -> all modules: every module's observation (index = id, -1 dead)."""

    kind: ClassVar[str] = "observe_all"
    episode: NonNegInt
    step: NonNegInt
    observations: ObservationList


class Act(_Kind, tag=5):
    """Module -> coordinator: the action chosen for an Observe(All)."""

    kind: ClassVar[str] = "act"
    sent_by: ClassVar[str] = "module"
    episode: NonNegInt
    step: NonNegInt
    module: ModuleId
    action: ActionIndex


class Neighbours(_Kind, tag=6):
    """Coordinator -> module: its face neighbours as they stand at ``round``."""

    kind: ClassVar[str] = "neighbours"
    episode: NonNegInt
    module: ModuleId
    neighbours: IdList
    round: NonNegInt

    def __post_init__(self):
        _unique("Neighbours", "neighbours", self.neighbours)


class EpisodeEnd(_Kind, tag=7):
    """Coordinator -> module: its own displacement R_i, and mean dx (oracle)."""

    kind: ClassVar[str] = "episode_end"
    episode: NonNegInt
    module: ModuleId
    reward: Real
    mean_reward: Real


class RoundTick(_Kind, tag=8):
    """Coordinator clock -> modules: start exchange round ``round``."""

    kind: ClassVar[str] = "round_tick"
    episode: NonNegInt
    round: NonNegInt


class RewardShare(_Kind, tag=9):
    """Module -> neighbour: its current reward estimate, for reward averaging."""

    kind: ClassVar[str] = "reward_share"
    sent_by: ClassVar[str] = "sender"
    episode: NonNegInt
    round: NonNegInt
    sender: SenderId
    value: Real


class ExperienceShare(_Kind, tag=10):
    """Module -> neighbour: reward estimate and counters together (Algorithm 5); central's upload and answer."""

    kind: ClassVar[str] = "experience_share"
    sent_by: ClassVar[str] = "sender"
    episode: NonNegInt
    round: NonNegInt
    sender: SenderId
    reward: Real
    experience: Payload


class ParameterShare(_Kind, tag=24):
    """Module -> neighbour: its theta, for parameter averaging (params, params-agree; ``protocol.parameters``)."""

    kind: ClassVar[str] = "parameter_share"
    sent_by: ClassVar[str] = "sender"
    episode: NonNegInt
    round: NonNegInt
    sender: SenderId
    parameters: Parameters
    """Its theta (``protocol.parameters``), decoded as it is read."""


class Flood(_Kind, tag=11):
    """Module -> neighbours: module ``origin``'s R and counters (Algorithm 3)."""

    kind: ClassVar[str] = "flood"
    sent_by: ClassVar[str] = "sender"
    episode: NonNegInt
    sender: SenderId
    origin: ModuleId
    reward: Real
    experience: Payload


class Gossip(_Kind, tag=12):
    """Module -> one neighbour: push-sum mass (Algorithm 4).

    The receiver adds ``s_reward``, ``weight`` and the experience counts to its
    own sums; its estimates are sum / weight. ``seq`` numbers a sender's pushes.
    """

    kind: ClassVar[str] = "gossip"
    sent_by: ClassVar[str] = "sender"
    episode: NonNegInt
    seq: NonNegInt
    sender: SenderId
    s_reward: Real
    weight: NonNegReal
    experience: Payload


class SharedUpdate(_Kind, tag=13):
    """Coordinator -> a module rejoining under central: one update of the shared theta it missed.

    The update of ``episode`` as every module that took part applied it: that
    episode's alpha and beta, dx and the summed counters of the modules.
    """

    kind: ClassVar[str] = "shared_update"
    episode: NonNegInt
    alpha: NonNegReal
    beta: NonNegReal
    reward: Real
    experience: Payload


class RoundDone(_Kind, tag=14):
    """Module -> coordinator: finished ``round``; ``converged`` as it sees it."""

    kind: ClassVar[str] = "round_done"
    sent_by: ClassVar[str] = "module"
    episode: NonNegInt
    round: NonNegInt
    module: ModuleId
    converged: bool
    value: Real


class UpdateDone(_Kind, tag=15):
    """Module -> coordinator: its learning update for the episode is applied."""

    kind: ClassVar[str] = "update_done"
    sent_by: ClassVar[str] = "module"
    episode: NonNegInt
    module: ModuleId


class Bye(_Kind, tag=16):
    """Module -> coordinator: the module is leaving, and why."""

    kind: ClassVar[str] = "bye"
    sent_by: ClassVar[str] = "module"
    module: ModuleId
    reason: Text


class Shutdown(_Kind, tag=17):
    """Coordinator -> modules (launcher -> host agents): stop, and why."""

    kind: ClassVar[str] = "shutdown"
    sent_by: ClassVar[str] = "coordinator or launcher"
    reason: Text


class Placement(_Kind, tag=18):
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

    def __post_init__(self):
        _unique("Placement", "faces", self.faces)
        if self.module in self.faces:
            raise MisuseError(f"Placement.faces: {list(self.faces)} names the module itself")


# Host agents (a run over several hosts; coordinator.hosts.host_agent): between
# the launcher of ``dgaps run --hosts`` and the agent that owns a host's modules.


class HostHello(_Kind, tag=19):
    """Host agent -> launcher at start-up, repeated until answered: its name, its modules, its process id."""

    kind: ClassVar[str] = "host_hello"
    sent_by: ClassVar[str] = "host agent"
    host: HostName
    modules: IdList
    pid: PositiveInt

    def __post_init__(self):
        _unique("HostHello", "modules", self.modules)


class HostRun(_Kind, tag=20):
    """Launcher -> host agent: the flags every module process of the run gets (the agent adds its own)."""

    kind: ClassVar[str] = "host_run"
    sent_by: ClassVar[str] = "launcher"
    host: HostName
    flags: TextList


class HostOrder(_Kind, tag=21):
    """Launcher -> host agent: do ``action`` (HOST_ACTIONS) to ``module``; ``index`` numbers the orders."""

    kind: ClassVar[str] = "host_order"
    sent_by: ClassVar[str] = "launcher"
    host: HostName
    index: NonNegInt
    action: HostAction
    module: ModuleId
    from_checkpoint: Text
    """start: '' (from scratch), 'latest' or a number of episodes (module_node --from-checkpoint)."""


class HostAck(_Kind, tag=22):
    """Host agent -> launcher: order ``index`` done at ``done_at`` (its wall clock, s), or not, and why."""

    kind: ClassVar[str] = "host_ack"
    sent_by: ClassVar[str] = "host agent"
    host: HostName
    index: NonNegInt
    done: bool
    done_at: NonNegReal
    reason: Text


class ModuleExit(_Kind, tag=23):
    """Host agent -> launcher: a module process it started has exited with ``status`` (-N: signal N)."""

    kind: ClassVar[str] = "module_exit"
    sent_by: ClassVar[str] = "host agent"
    host: HostName
    module: ModuleId
    status: ExitStatus


class HostKeys(_Kind, tag=25):
    """Host agent -> launcher, beside each HostHello of a signed run: its modules' public keys (their private keys
    were made on its host and stay there)."""

    kind: ClassVar[str] = "host_keys"
    sent_by: ClassVar[str] = "host agent"
    host: HostName
    keys: Annotated[dict[ModuleId, PublicKey], msgspec.Meta(min_length=1, max_length=MAX_MODULES)]


class RunKeys(_Kind, tag=26):
    """Launcher -> host agent of a signed run, just before HostRun: every sender's public key (the coordinator's
    as -1), for its modules to check what they take in."""

    kind: ClassVar[str] = "run_keys"
    sent_by: ClassVar[str] = "launcher"
    host: HostName
    keys: Annotated[dict[SenderId, PublicKey], msgspec.Meta(min_length=1, max_length=MAX_MODULES + 1)]


Message = (
    Hello | EpisodeStart | Observe | ObserveAll | Act | Neighbours | EpisodeEnd | RoundTick
    | RewardShare | ExperienceShare | Flood | Gossip | SharedUpdate | RoundDone | UpdateDone | Bye | Shutdown
    | Placement | HostHello | HostRun | HostOrder | HostAck | ModuleExit | ParameterShare | HostKeys | RunKeys
)
KINDS: dict[str, type] = {cls.kind: cls for cls in Message.__args__}
"""Kind name -> class, in tag order."""
TAG: dict[type, int] = {cls: cls.__struct_config__.tag for cls in KINDS.values()}
"""Class -> its wire tag."""
_WITH_EXPERIENCE = (ExperienceShare, Flood, Gossip, SharedUpdate)


# --------------------------------------------------------------------------
# Codec


def enc_hook(obj):
    """What msgspec cannot write itself: a payload's bytes, numpy values as plain ones."""
    if isinstance(obj, (Payload, Parameters)):
        return obj.data
    if isinstance(obj, (np.integer, np.floating, np.bool_)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


def dec_hook(cls, obj):
    """What msgspec cannot read itself: a payload field's bin as a Payload or Parameters, decoded."""
    if cls is Payload or cls is Parameters:
        if not isinstance(obj, bytes):
            raise TypeError(f"Expected `bytes`, got `{type(obj).__name__}`")
        return cls.read(obj)  # ProtocolError (a ValueError): the decoder names the field
    raise NotImplementedError(f"no decoder for {cls!r}")


_encoder = msgspec.msgpack.Encoder(enc_hook=enc_hook)
_decoder = msgspec.msgpack.Decoder(Message, dec_hook=dec_hook)
_checking = os.environ.get(CHECK_SENDS_ENV) == "1"


def check_sends(on: bool) -> None:
    """Turn the send-side check on (``encode`` decodes what it made) or off, in this process."""
    global _checking
    _checking = bool(on)


def checking_sends() -> bool:
    """Whether ``encode`` checks what it makes."""
    return _checking


_AT = re.compile(r" - at \$((?:\[\d+\])+)$")
_INDEX = re.compile(r"\[(\d+)\]")
_BY_TAG = {tag: cls for cls, tag in TAG.items()}


def _generic(data: bytes):
    """data decoded without a type (to name the place of a problem), or None if it is no msgpack."""
    try:
        return msgspec.msgpack.decode(data)
    except (msgspec.MsgspecError, RecursionError):
        return None


def _problem(data: bytes, exc: msgspec.MsgspecError) -> str:
    """The decoder's complaint, with the kind and field named: "Act.action: expected int <= 8, got 9"."""
    text = str(exc).replace(f"`float` >= {-_DBL_MAX}", "a finite `float`").replace(
        f"`float` <= {_DBL_MAX}", "a finite `float`").replace("`", "")
    if not isinstance(exc, msgspec.ValidationError):  # (a ValidationError is a DecodeError too)
        return f"not msgpack: {text}"
    obj = _generic(data)
    if obj is None:
        return f"not a message: {text}"
    if not isinstance(obj, list) or not obj:
        return f"not a message: expected a non-empty array, got {_msgpack_type(obj)}"
    cls = _BY_TAG.get(obj[0]) if type(obj[0]) is int else None
    if cls is None:
        return f"unknown kind {obj[0]!r:.32}"
    name, fields = cls.__name__, cls.__struct_fields__
    at = _AT.search(text)
    if at is None:
        if text.startswith("Expected array of at"):
            return f"{name}: {len(obj) - 1} fields, expected {len(fields)}"
        return text if text.startswith(name + ".") else f"{name}: {text}"  # a check across fields names its own
    path = [int(i) for i in _INDEX.findall(at.group(1))]
    value = obj
    for i in path:
        value = value[i] if isinstance(value, list) and i < len(value) else None
    text = text[:at.start()]
    place = "".join(f"[{i}]" for i in path[1:])
    got = "" if ", got " in text else f", got {value!r:.40}"
    return f"{name}.{fields[path[0] - 1]}{place}: {text[0].lower()}{text[1:]}{got}"


def _msgpack_type(obj) -> str:
    return {dict: "map", list: "an empty array", type(None): "nil", bytes: "bin"}.get(type(obj), type(obj).__name__)


def decode(data: bytes) -> Message:
    """The message in ``data``; raises ProtocolError (only) if it is not valid."""
    if len(data) > MAX_PAYLOAD:
        raise ProtocolError(f"message of {len(data)} bytes exceeds MAX_PAYLOAD")
    try:
        return _decoder.decode(data)
    except msgspec.MsgspecError as exc:
        raise ProtocolError(_problem(data, exc)) from None
    except RecursionError:
        raise ProtocolError("not msgpack: nested too deeply") from None
    except TypeError:
        raise MisuseError(f"decode expects bytes, got {type(data).__name__}") from None


def encode(msg: Message) -> bytes:
    """msgpack bytes of ``msg``; with the send-side check on, MisuseError if a field is invalid."""
    try:
        data = _encoder.encode(msg)
    except (TypeError, NotImplementedError, UnicodeEncodeError, OverflowError) as exc:
        raise MisuseError(f"{type(msg).__name__}: cannot encode: {exc}") from None
    if len(data) > MAX_PAYLOAD:
        raise MisuseError(f"{type(msg).__name__}: {len(data)} bytes exceeds MAX_PAYLOAD")
    if _checking:
        if type(msg) not in TAG:
            raise MisuseError(f"not a protocol message: {type(msg).__name__}")
        try:
            decode(data)
        except ProtocolError as exc:
            raise MisuseError(str(exc)) from None
    return data


_ROLES = {"coordinator": (COORDINATOR_ID,), "launcher": (LAUNCHER_ID,),
          "coordinator or launcher": (COORDINATOR_ID, LAUNCHER_ID)}


def sender_error(msg: Message, sender: int) -> str | None:
    """Why ``msg`` cannot come from ``sender`` (the sender its envelope names), or None if it can."""
    by = msg.sent_by
    roles = _ROLES.get(by)
    name = type(msg).__name__
    if roles is not None:
        return None if sender in roles else f"{name} comes from the {by}, not from sender {sender}"
    if by == "host agent":
        ids = msg.modules if isinstance(msg, HostHello) else msg.keys if isinstance(msg, HostKeys) else None
        agent = host_agent_id(ids) if ids else None
        ok = sender == agent if agent is not None else sender <= host_agent_id([0])
        return None if ok else f"{name} comes from a host agent, not from sender {sender}"
    named = getattr(msg, by)
    return None if named == sender else f"{name}.{by} is {named}, its envelope's sender {sender}"


def seal_message(seal: Seal, msg: Message, key: str) -> tuple[bytes, int]:
    """(the envelope of msg's encoding, the encoding's length), to be published on the zenoh key ``key``."""
    body = encode(msg)
    return seal.seal(body, key), len(body)


def open_message(seal: Seal, data: bytes, key: str) -> Message:
    """The message of a fresh envelope received on ``key``, decoded and checked against its envelope's sender.

    ProtocolError (with .reason) otherwise: ``Seal.open``'s reasons, ``malformed message``,
    ``sender mismatch`` (``protocol.envelope.REASONS``)."""
    body, sender = seal.open_from(data, key)
    try:
        msg = decode(body)
    except ProtocolError as exc:
        raise ProtocolError(str(exc), reason="malformed message") from None
    problem = sender_error(msg, sender)
    if problem is not None:
        raise ProtocolError(problem, reason="sender mismatch")
    return msg


def experience_of(msg: "ExperienceShare | Flood | Gossip | SharedUpdate") -> np.ndarray:
    """The 256 x 9 counts (read-only) of ``msg.experience``: decoded by the decoder, or kept by the sender.

    A message built in memory with plain bytes has them decoded now
    (ProtocolError if they are invalid)."""
    if not isinstance(msg, _WITH_EXPERIENCE):
        raise MisuseError(f"experience_of: {type(msg).__name__} carries no experience")
    payload = msg.experience
    return payload.counts if isinstance(payload, Payload) else Payload.read(payload).counts


def parameters_of(msg: ParameterShare) -> np.ndarray:
    """The 256 x 9 theta (read-only) of ``msg.parameters``: decoded by the decoder, or, for a message built in
    memory with plain bytes, decoded now (ProtocolError if they are invalid)."""
    if not isinstance(msg, ParameterShare):
        raise MisuseError(f"parameters_of: {type(msg).__name__} carries no parameters")
    value = msg.parameters
    return value.theta if isinstance(value, Parameters) else Parameters.read(value).theta


def expect(msg: Message, cls: type):
    """``msg`` if it is a ``cls``, else ProtocolError (a peer sent the wrong kind)."""
    if cls not in TAG:
        raise MisuseError(f"not a protocol message class: {cls!r}")
    if not isinstance(msg, cls):
        raise ProtocolError(f"expected {cls.kind}, got {getattr(msg, 'kind', type(msg).__name__)}")
    return msg
