"""Hostile input at volume: seeded streams of bad bytes, every decoder over them, the tally.

Core objects: ``examples`` (valid messages of every kind, experience
payloads of every scheme), ``HostileInputs`` (a seeded stream of
``(class, bytes)``: random bytes, byte-mutated encodings, mutated msgpack
fields, sealed and mutated envelopes, and ``SHAPES``, the pathological
constructions: oversized payloads, deep msgpack nesting, huge declared
lengths), ``DECODERS``, ``Tally`` (outcomes by decoder and reason, crashes,
the slowest input of each class), ``reason_of`` (a reject's reason) and
``fuzz_decoders`` (N inputs of the stream through every decoder: the tally,
the rate, peak RSS), ``LiveRun`` and ``fuzz_live`` (a real zenoh run with a
``coordinator.rigs.hostile_peer.HostilePeer`` beside it, checked against
the clean run of the same seed) and ``fuzz`` (both, the verdict and
fuzz.json: the whole of ``dgaps fuzz``).

What counts as a crash: any exception other than ``ProtocolError`` out of a
decoder, or an accepted input that breaks the decoder's promise (a message
that does not re-encode to itself, a count table that is not 256 x 9,
finite and non-negative). A reject's reason is the envelope's ``reason``
where it has one, else the error text's first two clauses with numbers and
quoted text blanked out (``Act.action: expected int <= N, got N``), so that reasons
form a short list. ``dgaps fuzz`` drives it (``coordinator.cli.fuzz``).

Of ``messages``, the share ``live`` is published into the live run (random
and mutated bytes, mutated captured envelopes, messages sealed with a
stranger's key or for another run, verbatim replays of captured genuine
envelopes) and the rest goes through every decoder in this process. It
passes when no decoder crashed, no process of the live run crashed (exit
status, no traceback in a log) and the live run equals the clean run (dx
of every episode, theta): nothing hostile was learned from. numpy, zenoh
and the launcher of the live run are imported when it starts.
"""

import bisect
import json
import re
import resource
import secrets
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import msgspec.inspect as mi
import numpy as np

from protocol import experience, parameters
from protocol import messages as m
from protocol.envelope import PROTOCOL_VERSION, Seal
from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError
from protocol.mutation import mutate, random_edits
from protocol.parameters import Parameters

DECODERS = ("envelope", "message", "experience")
"""Every decoder a receiving process runs on bytes from the network."""
CLASSES = ("random bytes", "mutated message", "mutated fields", "mutated experience", "mutated envelope",
           "sealed mutated message", "shape")
"""The kinds of hostile input ``HostileInputs`` draws (a shape's class is ``shape: <its name>``)."""
WEIGHTS = (0.15, 0.3, 0.17, 0.15, 0.1, 0.1, 0.03)
"""How often each class is drawn."""
FUZZ_KEY = "dgaps/fuzz/mod/0/x"
"""The zenoh key the in-process inputs are sealed for and opened on."""
KEPT_CRASHES = 5
"""Crashing inputs kept for the report (all are counted)."""


# ---------------------------------------------------------------------------
# Valid examples to mutate


def _history(rng: np.random.Generator) -> np.ndarray:
    t = int(rng.integers(1, 60))
    return np.stack([rng.integers(0, experience.N_OBSERVATIONS, t), rng.integers(0, experience.N_ACTIONS, t)], axis=1)


def _payload(rng: np.random.Generator) -> bytes:
    scheme = experience.SCHEMES[int(rng.integers(len(experience.SCHEMES)))]
    history = _history(rng)
    if scheme in ("dense", "sparse", "rle") and rng.random() < 0.5:
        return experience.encode(experience.counts_from_history(history) / 3, scheme)  # averaged: float64 mode
    return experience.encode(history, scheme)


def _parameters(rng: np.random.Generator) -> bytes:
    theta = np.zeros(experience.TABLE_SHAPE)
    rows = rng.choice(experience.N_OBSERVATIONS, int(rng.integers(0, 12)), replace=False)
    theta[rows] = rng.normal(size=(len(rows), experience.N_ACTIONS))
    return parameters.encode(theta)


def _value(rng: np.random.Generator, t) -> object:
    """A value that the field type t (``msgspec.inspect``'s) accepts: small numbers, so ids, actions,
    observations and counts fit; a list of ints: distinct ones, as many as it takes."""
    if isinstance(t, mi.BoolType):
        return bool(rng.random() < 0.5)
    if isinstance(t, mi.LiteralType):  # e.g. HostOrder.action
        return t.values[int(rng.integers(len(t.values)))]
    if isinstance(t, mi.StrType):
        return "r" * int(rng.integers(0 if t.pattern is None else 1, 20))  # "r..." fits a host name's pattern
    if isinstance(t, mi.CustomType):  # an experience payload, or a theta
        return _parameters(rng) if t.cls is Parameters else _payload(rng)
    if isinstance(t, mi.FloatType):
        return float(np.round(rng.exponential(3), 3))  # non-negative: fits NonNegReal too
    if isinstance(t, mi.IntType):
        return int(rng.integers(max(t.ge, -1), min(t.le, 8) + 1))
    if isinstance(t, mi.DictType):  # HostKeys', RunKeys' sender -> public key
        senders = _value(rng, mi.ListType(t.key_type, min_length=1, max_length=t.max_length))
        return {s: rng.bytes(t.value_type.min_length) for s in senders}
    if isinstance(t.item_type, mi.StrType):  # a list of texts (HostRun.flags)
        return ["r" * int(rng.integers(0, 20)) for _ in range(int(rng.integers(0, 4)))]
    item = t.item_type
    pool = np.arange(max(item.ge, 0), min(item.le, 8) + 1)
    n = int(rng.integers(t.min_length or 0, min(t.max_length, len(pool)) + 1))
    return [int(x) for x in rng.permutation(pool)[:n]]


def _message(rng: np.random.Generator, cls) -> bytes:
    """A valid encoding of a random cls (drawn again where a check across fields refuses it)."""
    info = mi.type_info(cls)
    for _ in range(100):
        try:
            return m.encode(cls(*(_value(rng, f.type) for f in info.fields)))
        except MisuseError:
            continue
    raise AssertionError(f"no valid {cls.__name__} drawn in 100 tries")


def examples(rng: np.random.Generator, per_kind: int = 8) -> dict[str, list[bytes]]:
    """Valid encodings to mutate: "message" (per_kind of every kind), "experience"."""
    return {"message": [_message(rng, cls) for cls in m.KINDS.values() for _ in range(per_kind)],
            "experience": [_payload(rng) for _ in range(per_kind * 4)]}


# ---------------------------------------------------------------------------
# Pathological shapes: what a decoder must refuse in bounded time and memory

_HUGE = (b"\xdd\xff\xff\xff\xff", b"\xdf\xff\xff\xff\xff", b"\xdb\xff\xff\xff\xff", b"\xc6\xff\xff\xff\xff",
         b"\xc9\xff\xff\xff\xff\x01", b"\xdc\xff\xff", b"\xde\xff\xff")  # array32/map32/str32/bin32/ext32/array16/map16


def _in_field(raw: bytes) -> bytes:
    """An Act whose last field holds the raw msgpack bytes raw."""
    head = msgspec.msgpack.encode([m.TAG[m.Act], 0, 0, 0])
    return bytes([head[0] + 1]) + head[1:] + raw


def shapes() -> list[tuple[str, bytes]]:
    big = bytes(MAX_PAYLOAD + 1)
    act = m.TAG[m.Act]
    out = [
        ("oversized envelope", bytes([PROTOCOL_VERSION]) + big),
        ("oversized message", b"\xc6" + (MAX_PAYLOAD + 1).to_bytes(4, "big") + big),
        ("oversized experience", b"\x15" + big),
        ("message at MAX_PAYLOAD", msgspec.msgpack.encode([act, 0, 0, 0, bytes(MAX_PAYLOAD - 64)])),
        ("deep array nesting", b"\x91" * 100_000 + b"\xc0"),
        ("deep map nesting", b"\x81\xa1k" * 50_000 + b"\xc0"),
        ("deep nesting in a field", _in_field(b"\x91" * 10_000 + b"\xc0")),
        ("65 fields", msgspec.msgpack.encode([act, *range(64)])),
        ("65537 observations", msgspec.msgpack.encode([m.TAG[m.ObserveAll], 0, 0, [0] * 65537])),
        ("int beyond 64 bits", msgspec.msgpack.encode([act, 2**64 - 1, 0, 0, 0])),
        ("experience varint 2**63 entries", b"\x12\x00" + b"\xff" * 8 + b"\x7f"),
        ("experience history T = 2**62", b"\x13" + b"\xff" * 8 + b"\x3f"),
        ("experience 2**60 observations", b"\x15\x00" + b"\xff" * 8 + b"\x0f"),
        ("experience gamma 64 zero bits", b"\x15\x00\x01\x05" + b"\x00" * 9),
        ("empty", b""),
    ]
    for header in _HUGE:
        out.append((f"declared length {header[:1].hex()}", header + b"\x00" * 8))
        out.append((f"declared length {header[:1].hex()} in a field", _in_field(header + b"\x00" * 8)))
    return out


SHAPES = tuple(name for name, _ in shapes())
"""The pathological constructions, by name."""

# msgpack values a mutated field takes: boundaries, wrong types, nesting.
_FIELD_VALUES = (None, True, False, -1, 0, 8, 9, 255, 256, 65535, 65536, 2**63 - 1, 2**64 - 1, -(2**63),
                 float("nan"), float("inf"), -0.0, 1.5, 1e308, "", "act", "x" * 5000, b"", b"\x15\x00\x00",
                 b"\x13\x00", b"\x15\x00\x01\x00\x80", [], [1, 2], [-2], [1, 1], [[1]], {"a": 1}, list(range(300)))


# ---------------------------------------------------------------------------
# The stream


class HostileInputs:
    """A seeded stream of (class, bytes): draw() one; sealed inputs use seal (a Seal of the fuzzer's own)."""

    def __init__(self, rng: np.random.Generator, seal: Seal):
        self.rng = rng
        self.seal = seal
        self.valid = examples(rng)
        self.shapes = shapes()
        self._cum = (np.cumsum(WEIGHTS) / sum(WEIGHTS)).tolist()
        self._uniforms: list[float] = []

    def _uniform(self) -> float:
        # Drawn in blocks: one numpy call per input costs more than the decoders.
        if not self._uniforms:
            self._uniforms = self.rng.random(4096).tolist()
        return self._uniforms.pop()

    def _pick(self, items):
        return items[int(self._uniform() * len(items))]

    def _mutated(self, data: bytes) -> bytes:
        return mutate(data, random_edits(self.rng))

    def _fields(self) -> bytes:
        wire = msgspec.msgpack.decode(self._pick(self.valid["message"]))
        for _ in range(1 + int(self._uniform() * 3)):
            op = int(self._uniform() * 4)
            if op == 0 and len(wire) > 1:
                wire[1 + int(self._uniform() * (len(wire) - 1))] = self._pick(_FIELD_VALUES)
            elif op == 1 and len(wire) > 1:
                del wire[1 + int(self._uniform() * (len(wire) - 1))]
            elif op == 2:
                wire.append(self._pick(_FIELD_VALUES))
            else:
                wire[0] = self._pick(list(m.TAG.values()))
        return msgspec.msgpack.encode(wire)

    def draw(self) -> tuple[str, bytes]:
        cls = CLASSES[bisect.bisect_right(self._cum, self._uniform())]
        if cls == "random bytes":
            return cls, self.rng.bytes(int(self._uniform() * 200))
        if cls == "mutated message":
            return cls, self._mutated(self._pick(self.valid["message"]))
        if cls == "mutated fields":
            return cls, self._fields()
        if cls == "mutated experience":
            return cls, self._mutated(self._pick(self.valid["experience"]))
        if cls == "mutated envelope":
            return cls, self._mutated(self.seal.seal(self._pick(self.valid["message"]), FUZZ_KEY))
        if cls == "sealed mutated message":
            return cls, self.seal.seal(self._mutated(self._pick(self.valid["message"])), FUZZ_KEY)
        name, data = self._pick(self.shapes)
        return f"shape: {name}", data


# ---------------------------------------------------------------------------
# Decoding and counting

_NUMBER = re.compile(r"-?\d+(\.\d+)?(e[-+]?\d+)?|0x[0-9a-f]+")
_QUOTED = re.compile(r"b?'[^']*'|b?\"[^\"]*\"")


_REASONS_KEPT = 4096
_reasons: dict[str, str] = {}  # error text -> reason, for the texts seen last (most repeat)


def reason_of(exc: ProtocolError) -> str:
    """A reject's reason: exc.reason, else its text's first two clauses with numbers and quotes blanked."""
    reason = getattr(exc, "reason", None)
    if reason is not None:
        return reason
    text = str(exc)
    reason = _reasons.get(text)
    if reason is None:
        if len(_reasons) >= _REASONS_KEPT:
            _reasons.clear()
        head = ": ".join(text.split(": ")[:2])
        reason = _reasons[text] = _NUMBER.sub("N", _QUOTED.sub("'…'", head))[:80]
    return reason


def _check_message(data: bytes) -> None:
    msg = m.decode(data)
    if m.decode(m.encode(msg)) != msg:
        raise AssertionError(f"{msg.kind} does not re-encode to itself")


def _check_experience(data: bytes) -> None:
    table = experience.decode(data)
    if table.shape != experience.TABLE_SHAPE or not (np.isfinite(table).all() and (table >= 0).all()):
        raise AssertionError("experience decoded to an invalid table")


@dataclass
class Tally:
    """What every decoder did with the inputs: outcomes by (decoder, reason), crashes, time."""

    outcomes: Counter = field(default_factory=Counter)
    """(decoder, "accepted" or a reject reason or "crash: <type>") -> count."""
    classes: Counter = field(default_factory=Counter)
    """Inputs drawn per class."""
    crashes: list = field(default_factory=list)
    """The first KEPT_CRASHES crashes: (class, decoder, error, input hex prefix)."""
    slowest: dict = field(default_factory=dict)
    """class -> (CPU seconds, input size) of its slowest input through every decoder."""

    @property
    def inputs(self) -> int:
        return sum(self.classes.values())

    @property
    def crash_count(self) -> int:
        return sum(n for (_, outcome), n in self.outcomes.items() if outcome.startswith("crash"))

    def _run(self, cls: str, decoder: str, check, data: bytes):
        """check(data)'s value, counting the outcome; None if it rejected or crashed."""
        try:
            value = check(data)
        except ProtocolError as exc:
            self.outcomes[decoder, reason_of(exc)] += 1
            return None
        except Exception as exc:  # a crash: exactly what the fuzzer is looking for
            self.outcomes[decoder, f"crash: {type(exc).__name__}"] += 1
            if len(self.crashes) < KEPT_CRASHES:
                self.crashes.append((cls, decoder, f"{type(exc).__name__}: {exc}"[:200], data[:64].hex()))
            return None
        self.outcomes[decoder, "accepted"] += 1
        return value

    def feed(self, cls: str, data: bytes, seal: Seal) -> None:
        """Run data through every decoder (an envelope that opens: its body through the message decoders too)."""
        t0 = time.thread_time()  # CPU time: what the input costs, not what the scheduler did meanwhile
        self.classes[cls] += 1
        body = self._run(cls, "envelope", lambda d: seal.open(d, FUZZ_KEY), data)
        for each in (data,) if body is None else (data, body):
            self._run(cls, "message", _check_message, each)
        self._run(cls, "experience", _check_experience, data)
        dt = time.thread_time() - t0
        if dt > self.slowest.get(cls, (0.0, 0))[0]:
            self.slowest[cls] = (dt, len(data))

    def to_dict(self) -> dict:
        by_decoder: dict = {}
        for (decoder, outcome), n in sorted(self.outcomes.items()):
            by_decoder.setdefault(decoder, {})[outcome] = n
        return {"inputs": self.inputs, "classes": dict(sorted(self.classes.items())), "crashes": self.crash_count,
                "crash_samples": self.crashes, "outcomes": by_decoder,
                "slowest_ms": {c: {"ms": round(s * 1e3, 3), "bytes": n} for c, (s, n) in sorted(self.slowest.items())}}


def fuzz_decoders(count: int, seed: int, progress=None) -> dict:
    """count inputs of the seeded stream through every decoder; progress(k) per k done. The tally, rate, peak RSS."""
    seal = Seal("fuzz", secrets.token_bytes(32), sender=0)
    inputs = HostileInputs(np.random.default_rng([seed, 0]), seal)
    tally = Tally()
    t0 = time.perf_counter()
    done = 0
    while done < count:
        block = min(1000, count - done)
        for _ in range(block):
            tally.feed(*inputs.draw(), seal)
        done += block
        if progress is not None:
            progress(block)
    seconds = time.perf_counter() - t0
    return {**tally.to_dict(), "seconds": round(seconds, 2), "per_s": round(count / seconds, 1) if seconds else None,
            "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}


@dataclass(frozen=True, slots=True)
class LiveRun:
    """The live run a hostile peer publishes into."""

    scenario: str
    """Its scenario (a file or a shipped name)."""
    modules: int
    episodes: int
    steps: int
    condition: str
    rate: float
    """Messages per second the hostile peer publishes at most."""
    out: Path
    """The run's directory."""


def _logged_tracebacks(directory: Path) -> list[str]:
    return sorted(p.name for p in (directory / "logs").glob("*.log") if "Traceback" in p.read_text(errors="replace"))


def _against_clean(result, scenario, live: LiveRun, seed: int) -> dict:
    """A finished live run beside the clean run of its seed: crashes, equality, rejects."""
    from coordinator.engine.local import run_local
    from coordinator.results import read_metrics, run_dir

    clean = run_local(scenario, live.condition, seed=seed)
    rd = run_dir(live.out, 0)
    dx_equal = bool(np.array_equal(read_metrics(rd / "metrics.csv")["dx"], clean.dx))
    theta_diff = float(np.abs(np.load(rd / "theta.npy") - clean.theta).max())
    rejected = Counter()
    for reasons in result.timing["rejected"].values():
        rejected.update(reasons)
    tracebacks = _logged_tracebacks(rd)
    exits = result.faults.get("module_exits", {})
    return {"crashes": len(tracebacks) + len(exits), "tracebacks": tracebacks, "exits": exits,
            "equal_to_clean_run": dx_equal and theta_diff <= 1e-9, "dx_equal": dx_equal, "theta_max_diff": theta_diff,
            "rejected": dict(rejected.most_common()), "rejected_by_process": result.timing["rejected"]}


def fuzz_live(count: int, live: LiveRun, seed: int) -> dict:
    """A real zenoh run with a HostilePeer publishing count messages into it, against the clean run."""
    from coordinator.processes.launcher import LaunchError, LaunchOptions, launch_run
    from coordinator.rigs.hostile_peer import HostilePeer
    from protocol.transport_zenoh import free_loopback_endpoint
    from scenarios.loader import load, replace, resized

    scenario = resized(load(live.scenario), live.modules)
    scenario = replace(scenario, "episode", episodes=live.episodes, steps=live.steps)
    endpoint = free_loopback_endpoint()
    peer = HostilePeer(endpoint, live.modules, count, live.rate, seed)
    failure = None
    t0 = time.perf_counter()
    try:
        result = launch_run(scenario, live.condition, seed=seed, run=0, out=Path(live.out),
                            options=LaunchOptions(connect=(endpoint,), start_timeout=60.0))
    except LaunchError as exc:
        result, failure = None, str(exc).splitlines()[0]
    finally:
        peer.close()
    seconds = time.perf_counter() - t0
    report = {"published": sum(peer.sent.values()), "published_by_kind": dict(peer.sent), "captured": len(peer.captured),
              "run_id_found": peer.run_id is not None and result is not None and peer.run_id == result.run_id,
              "seconds": round(seconds, 2), "peer_error": peer.error, "failure": failure,
              "children_peak_rss_mib": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1)}
    if result is None:
        return {**report, "crashes": 1, "equal_to_clean_run": False}
    return {**report, **_against_clean(result, scenario, live, seed)}


def fuzz(messages: int, live_share: float, seed: int, live: LiveRun, progress=None) -> dict:
    """messages hostile inputs, the share live_share into the live run and the rest through every decoder;
    the report (with "pass") is also written to live.out/fuzz.json."""
    live_count = round(messages * live_share)
    report = {"messages": messages, "seed": seed, "decoders": fuzz_decoders(messages - live_count, seed, progress)}
    if live_count:
        report["live"] = fuzz_live(live_count, live, seed)
    report["pass"] = report["decoders"]["crashes"] == 0 and (
        live_count == 0 or (report["live"]["crashes"] == 0 and report["live"]["equal_to_clean_run"]))
    (Path(live.out) / "fuzz.json").write_text(json.dumps(report, indent=2) + "\n")
    return report
