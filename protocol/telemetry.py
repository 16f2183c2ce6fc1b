"""What a run shows its watchers: one episode as the coordinator saw it, and the run's end, as bytes.

Core objects: ``STATES`` (what a module is doing, as the viewer colours
it), ``EpisodeView`` (one episode: the robot after every step, each
module's state, the exchange's faces and rounds, the metrics row, the fault
events), ``RunEnd``, ``encode`` and ``decode``.

A zenoh run started with a watcher publishes one ``EpisodeView`` per
episode on ``protocol.keys.Keys.watch`` (sealed like every message of the
run) and a ``RunEnd`` when it is done; ``coordinator.viz.observer`` logs
them. One message an episode, not one a step: the coordinator's only cost
is a copy of the positions per step and one put per episode. The form is
msgpack, versioned (``VERSION``); ``decode`` checks every field's type and
every array's shape and raises ``ProtocolError`` naming what is wrong.
"""

from dataclasses import dataclass, field

import msgpack
import numpy as np

from protocol.errors import MAX_PAYLOAD, ProtocolError

VERSION = 1
STATES = ("acting", "exchanging", "waiting", "lost", "hung", "restarted")
"""A module's state, by code: acting in the steps, exchanging or waiting (converged) in a round, lost (killed,
gone or silent), hung (lost to a planned hang), restarted (its first episode back)."""
ACTING, EXCHANGING, WAITING, LOST, HUNG, RESTARTED = range(len(STATES))
FACES = 4
"""Faces per module in ``EpisodeView.faces``: N, E, S, W (-1: free), as the exchange's Placement says."""


@dataclass(frozen=True, slots=True, eq=False)
class EpisodeView:
    """One episode of one run, as its coordinator saw it."""

    episode: int
    alpha: float
    beta: float
    dx: float
    moves: int
    rounds: int
    """The metrics row (coordinator.results.METRIC_COLUMNS) of the episode."""
    positions: np.ndarray
    """(T + 1) x N x 2 int: every module's cell at the episode's start and after each step."""
    at: np.ndarray
    """T + 1 floats: when each of those frames was reached (seconds since the epoch; 0 where unknown)."""
    states: np.ndarray
    """(T + 1) x N uint8: each module's state (STATES) at each frame."""
    faces: np.ndarray
    """N x 4 int: the faces of the end-of-episode exchange (0 x 4: the episode had none)."""
    first_round: int = 0
    """The run's count of exchange rounds before this episode's first."""
    values: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    """rounds x N floats: each module's value after each round of the exchange (NaN: no report)."""
    converged: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    """rounds x N bools: whether the module said it converged in that round."""
    events: tuple = ()
    """The fault events of the episode (coordinator.faults: injected, lost, restarted, rejoined, ...), JSON-able dicts."""

    @property
    def steps(self) -> int:
        return len(self.positions) - 1

    @property
    def modules(self) -> int:
        return self.positions.shape[1]


@dataclass(frozen=True, slots=True)
class RunEnd:
    """The run is over: nothing more comes on the watch key."""

    episodes: int
    """Episodes the run played."""


def _array(a: np.ndarray, dtype: str) -> list:
    a = np.ascontiguousarray(a, dtype=dtype)
    return [list(a.shape), a.tobytes()]


def encode(item: EpisodeView | RunEnd) -> bytes:
    """The bytes of an EpisodeView or a RunEnd."""
    if isinstance(item, RunEnd):
        return msgpack.packb({"v": VERSION, "kind": "end", "episodes": int(item.episodes)})
    v = item
    return msgpack.packb({
        "v": VERSION, "kind": "episode", "episode": int(v.episode), "alpha": float(v.alpha), "beta": float(v.beta),
        "dx": float(v.dx), "moves": int(v.moves), "rounds": int(v.rounds), "first_round": int(v.first_round),
        "positions": _array(v.positions, "<i4"), "at": _array(v.at, "<f8"), "states": _array(v.states, "u1"),
        "faces": _array(v.faces, "<i4"), "values": _array(v.values, "<f8"), "converged": _array(v.converged, "u1"),
        "events": list(v.events)})


def _field(d: dict, name: str, kind):
    if name not in d:
        raise ProtocolError(f"telemetry: no {name!r}")
    value = d[name]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool) and kind is int:
        raise ProtocolError(f"telemetry: {name!r} is {type(value).__name__}, not {kind.__name__}")
    return value


def _read_array(d: dict, name: str, dtype: str, dims: int) -> np.ndarray:
    value = _field(d, name, list)
    if len(value) != 2 or not isinstance(value[0], list) or not isinstance(value[1], bytes):
        raise ProtocolError(f"telemetry: {name!r} is not [shape, bytes]")
    shape, raw = value
    if len(shape) != dims or not all(isinstance(s, int) and 0 <= s <= MAX_PAYLOAD for s in shape):
        raise ProtocolError(f"telemetry: {name!r} has shape {shape!r}, not {dims} sizes")
    a = np.frombuffer(raw, dtype=dtype)
    if a.size != int(np.prod(shape)):
        raise ProtocolError(f"telemetry: {name!r} holds {a.size} values for shape {shape}")
    return a.reshape(shape)


def decode(data: bytes) -> EpisodeView | RunEnd:
    """The EpisodeView or RunEnd in data; ProtocolError naming what is wrong."""
    try:
        d = msgpack.unpackb(data, raw=False, strict_map_key=True, max_bin_len=MAX_PAYLOAD, max_str_len=MAX_PAYLOAD)
    except Exception as exc:  # msgpack raises several types for bad bytes
        raise ProtocolError(f"telemetry: not msgpack: {exc}") from None
    if not isinstance(d, dict):
        raise ProtocolError("telemetry: not a map")
    if d.get("v") != VERSION:
        raise ProtocolError(f"telemetry: version {d.get('v')!r}, not {VERSION}")
    kind = d.get("kind")
    if kind == "end":
        return RunEnd(_field(d, "episodes", int))
    if kind != "episode":
        raise ProtocolError(f"telemetry: unknown kind {kind!r}")
    positions = _read_array(d, "positions", "<i4", 3)
    frames, n = positions.shape[0], positions.shape[1]
    view = EpisodeView(
        episode=_field(d, "episode", int), alpha=_field(d, "alpha", float), beta=_field(d, "beta", float),
        dx=_field(d, "dx", float), moves=_field(d, "moves", int), rounds=_field(d, "rounds", int),
        first_round=_field(d, "first_round", int), positions=positions, at=_read_array(d, "at", "<f8", 1),
        states=_read_array(d, "states", "u1", 2), faces=_read_array(d, "faces", "<i4", 2),
        values=_read_array(d, "values", "<f8", 2), converged=_read_array(d, "converged", "u1", 2).astype(bool),
        events=tuple(_field(d, "events", list)))
    checks = (("positions", positions.shape[2] == 2 and frames >= 1), ("at", view.at.shape == (frames,)),
              ("states", view.states.shape == (frames, n) and (view.states < len(STATES)).all()),
              ("faces", view.faces.shape in ((0, FACES), (n, FACES))),
              ("values", view.values.shape[1:] in ((0,), (n,)) and view.values.shape == view.converged.shape),
              ("events", all(isinstance(e, dict) for e in view.events)))
    for name, ok in checks:
        if not ok:
            raise ProtocolError(f"telemetry: {name!r} does not fit {frames} frames of {n} modules")
    return view
