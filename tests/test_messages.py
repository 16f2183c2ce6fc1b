"""Message layer: round-trips of every kind, the checks decode applies, and
fuzzing (random bytes, mutated bytes, mutated msgpack maps) that only
ProtocolError escapes decode."""

import dataclasses
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import experience as E
from protocol import messages as M
from protocol import parameters as P
from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError
from protocol.mutation import mutate
from tests.mutations import MUTATIONS

FAST = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# --------------------------------------------------------------------------
# Strategies: one per message kind

nonneg = st.integers(0, 2**63 - 1)
small = st.integers(0, 10**6)
module = st.integers(0, M.MAX_MODULES - 1)
sender = st.integers(-1, M.MAX_MODULES - 1)
real = st.floats(allow_nan=False, allow_infinity=False) | st.integers(-(2**53), 2**53)  # ints are exact as floats
nonneg_real = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
text = st.text(max_size=40)
host = st.from_regex(M.HOST_NAME, fullmatch=True)


@st.composite
def experiences(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    t = draw(st.integers(0, 60))
    h = np.stack([rng.integers(0, 256, t), rng.integers(0, 9, t)], 1)
    scheme = draw(st.sampled_from(E.SCHEMES))
    if scheme in ("history", "sorted"):
        return E.encode(h, scheme)
    return E.encode(E.counts_from_history(h) / draw(st.sampled_from([1, 2, 3, 7.5])), scheme)


@st.composite
def parameter_tables(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    theta = np.zeros((256, 9))
    rows = rng.choice(256, draw(st.integers(0, 40)), replace=False)
    theta[rows] = rng.normal(size=(len(rows), 9))
    return P.encode(theta)


STRATEGIES = {
    M.Hello: st.builds(M.Hello, module=module, pid=st.integers(1, 2**31), episodes_done=nonneg),
    M.EpisodeStart: st.builds(M.EpisodeStart, episode=nonneg, alpha=nonneg_real, beta=nonneg_real, steps=st.integers(1, 10**4)),
    M.Observe: st.builds(M.Observe, episode=nonneg, step=small, module=module, observation=st.integers(0, 255)),
    M.ObserveAll: st.builds(M.ObserveAll, episode=nonneg, step=small, observations=st.lists(st.integers(-1, 255), min_size=1, max_size=40)),
    M.Act: st.builds(M.Act, episode=nonneg, step=small, module=module, action=st.integers(0, 8)),
    M.Neighbours: st.builds(M.Neighbours, episode=nonneg, module=module, neighbours=st.lists(module, max_size=6, unique=True), round=small),
    M.EpisodeEnd: st.builds(M.EpisodeEnd, episode=nonneg, module=module, reward=real, mean_reward=real),
    M.RoundTick: st.builds(M.RoundTick, episode=nonneg, round=small),
    M.RewardShare: st.builds(M.RewardShare, episode=nonneg, round=small, sender=sender, value=real),
    M.ExperienceShare: st.builds(M.ExperienceShare, episode=nonneg, round=small, sender=sender, reward=real, experience=experiences()),
    M.ParameterShare: st.builds(M.ParameterShare, episode=nonneg, round=st.integers(0, 2**63 - 1), sender=sender,
                                parameters=parameter_tables()),
    M.Flood: st.builds(M.Flood, episode=nonneg, sender=sender, origin=module, reward=real, experience=experiences()),
    M.Gossip: st.builds(M.Gossip, episode=nonneg, seq=small, sender=sender, s_reward=real, weight=nonneg_real, experience=experiences()),
    M.SharedUpdate: st.builds(M.SharedUpdate, episode=nonneg, alpha=nonneg_real, beta=nonneg_real, reward=real,
                              experience=experiences()),
    M.RoundDone: st.builds(M.RoundDone, episode=nonneg, round=small, module=module, converged=st.booleans(), value=real),
    M.UpdateDone: st.builds(M.UpdateDone, episode=nonneg, module=module),
    M.Bye: st.builds(M.Bye, module=module, reason=text),
    M.Shutdown: st.builds(M.Shutdown, reason=text),
    M.Placement: st.builds(
        lambda episode, step, me, others, parity, d: M.Placement(
            episode=episode, step=step, module=me, faces=[M.NO_FACE if j == me else j for j in others],
            parity=parity, displacement=d),
        nonneg, small, module, st.lists(module, min_size=4, max_size=4, unique=True),
        st.lists(st.integers(0, 1), min_size=2, max_size=2), st.integers(-1, 1)),
    M.HostHello: st.builds(M.HostHello, host=host, modules=st.lists(module, max_size=6, unique=True), pid=st.integers(1, 2**31)),
    M.HostRun: st.builds(M.HostRun, host=host, flags=st.lists(text, max_size=8)),
    M.HostOrder: st.builds(M.HostOrder, host=host, index=small, action=st.sampled_from(M.HOST_ACTIONS), module=module,
                           from_checkpoint=text),
    M.HostAck: st.builds(M.HostAck, host=host, index=small, done=st.booleans(), done_at=nonneg_real, reason=text),
    M.ModuleExit: st.builds(M.ModuleExit, host=host, module=module, status=st.integers(-255, 255)),
}
messages = st.one_of(*STRATEGIES.values())


def test_every_kind_has_a_strategy():
    assert set(STRATEGIES) == set(M.KINDS.values())
    assert len(M.KINDS) == 24


def wire(msg) -> dict:
    return msgpack.unpackb(M.encode(msg), raw=False)


# --------------------------------------------------------------------------
# Round trips


@FAST
@given(messages)
def test_round_trip(msg):
    data = M.encode(msg)
    back = M.decode(data)
    assert type(back) is type(msg)
    assert back == msg
    assert M.encode(back) == data
    w = msgpack.unpackb(data, raw=False)
    assert w["kind"] == msg.kind and w["version"] == M.PROTOCOL_VERSION
    assert list(w) == ["kind", "version", *(f.name for f in dataclasses.fields(msg))]


def test_wire_form_example():
    assert wire(M.Act(3, 7, 2, 4)) == {"kind": "act", "version": 1, "episode": 3, "step": 7, "module": 2, "action": 4}
    w = wire(M.ObserveAll(0, 1, (5, -1, 255)))
    assert w["observations"] == [5, -1, 255]


def test_int_accepted_for_float_and_numpy_values_normalised():
    msg = M.RoundDone(episode=np.int64(2), round=0, module=1, converged=np.bool_(True), value=3)
    back = M.decode(M.encode(msg))
    assert back == M.RoundDone(2, 0, 1, True, 3.0)
    assert type(back.value) is float and type(back.episode) is int and type(back.converged) is bool
    obs = M.decode(M.encode(M.ObserveAll(0, 0, np.array([1, 2, -1]))))
    assert obs.observations == [1, 2, -1]


def test_expect():
    act = M.Act(0, 0, 0, 0)
    assert M.expect(act, M.Act) is act
    with pytest.raises(ProtocolError, match="expected observe, got act"):
        M.expect(act, M.Observe)
    with pytest.raises(MisuseError):
        M.expect(act, int)


# --------------------------------------------------------------------------
# Misuse: encoding our own invalid message


@pytest.mark.parametrize(
    "msg, problem",
    [
        (M.Act(0, 0, 0, 9), "Act.action: 9 outside 0..8"),
        (M.Act(-1, 0, 0, 0), "Act.episode: -1 outside"),
        (M.Act(0, 0, 0, True), "Act.action: expected int, got bool"),
        (M.Act(2**63, 0, 0, 0), "Act.episode"),
        (M.Observe(0, 0, 0, 256), "Observe.observation: 256 outside 0..255"),
        (M.EpisodeEnd(0, 0, math.nan, 0.0), "EpisodeEnd.reward: nan is not finite"),
        (M.EpisodeEnd(0, 0, 10**400, 0.0), "EpisodeEnd.reward: int too large"),
        (M.EpisodeStart(0, -0.1, 1.0, 50), "EpisodeStart.alpha: -0.1 below 0.0"),
        (M.EpisodeStart(0, 0.1, 1.0, 0), "EpisodeStart.steps: 0 outside 1.."),
        (M.Gossip(0, 0, 0, 0.0, -1.0, E.encode(np.zeros((256, 9)), "rle")), "Gossip.weight"),
        (M.Flood(0, 0, 0, 0.0, b"\x15\x00"), "Flood.experience: rle: truncated"),
        (M.Flood(0, 0, 0, 0.0, "x"), "Flood.experience: expected bytes"),
        (M.ObserveAll(0, 0, []), "ObserveAll.observations: length 0"),
        (M.ObserveAll(0, 0, [0, 300]), r"ObserveAll.observations\[1\]: 300 outside -1..255"),
        (M.Neighbours(0, 0, [1, 1], 0), "Neighbours.neighbours: duplicate"),
        (M.RoundDone(0, 0, 0, 1, 0.0), "RoundDone.converged: expected bool, got int"),
        (M.Bye(0, "\ud800"), "Bye.reason: not encodable"),
        (M.Shutdown("x" * 5000), "Shutdown.reason: 5000 bytes"),
    ],
)
def test_encode_rejects_invalid_fields(msg, problem):
    with pytest.raises(MisuseError, match=problem):
        M.encode(msg)


def test_encode_and_decode_misuse():
    with pytest.raises(MisuseError):
        M.encode({"kind": "act"})
    with pytest.raises(MisuseError):
        M.decode("not bytes")


# --------------------------------------------------------------------------
# Decode: every kind of bad input, with the problem named

ACT = {"kind": "act", "version": 1, "episode": 0, "step": 0, "module": 0, "action": 1}


def with_(**changes):
    return {**ACT, **changes}


def without(key):
    return {k: v for k, v in ACT.items() if k != key}


@pytest.mark.parametrize(
    "obj, problem",
    [
        ([1, 2], "not a map: list"),
        (7, "not a map: int"),
        ({"version": 1}, "missing or non-string 'kind'"),
        (with_(kind=3), "missing or non-string 'kind'"),
        (with_(kind="teleport"), "unknown kind 'teleport'"),
        (with_(version=2), "Act: version 2, expected 1"),
        (with_(version=True), "Act: version True"),
        (without("version"), "Act: version None"),
        (without("action"), "Act: missing field 'action'"),
        (with_(extra=1), "Act: unexpected field 'extra'"),
        ({**ACT, b"action2": 1}, "Act: unexpected field b'action2'"),
        (with_(action=9), "Act.action: 9 outside 0..8"),
        (with_(action=-1), "Act.action: -1 outside 0..8"),
        (with_(action=1.0), "Act.action: expected int, got float"),
        (with_(action=False), "Act.action: expected int, got bool"),
        (with_(action=None), "Act.action: expected int, got NoneType"),
        (with_(action="1"), "Act.action: expected int, got str"),
        (with_(step=-5), "Act.step: -5 outside"),
        (with_(episode=2**64 - 1), "Act.episode: 18446744073709551615 outside"),
        (with_(module=M.MAX_MODULES), "Act.module"),
        ({"kind": "episode_end", "version": 1, "episode": 0, "module": 0, "reward": math.inf, "mean_reward": 0.0}, "EpisodeEnd.reward: inf is not finite"),
        ({"kind": "episode_end", "version": 1, "episode": 0, "module": 0, "reward": True, "mean_reward": 0.0}, "EpisodeEnd.reward: expected float, got bool"),
        ({"kind": "round_done", "version": 1, "episode": 0, "round": 0, "module": 0, "converged": 1, "value": 0.0}, "RoundDone.converged: expected bool"),
        ({"kind": "observe_all", "version": 1, "episode": 0, "step": 0, "observations": {"a": 1}}, "ObserveAll.observations: expected list of int, got dict"),
        ({"kind": "observe_all", "version": 1, "episode": 0, "step": 0, "observations": [1, [2]]}, r"observations\[1\]: expected int, got list"),
        ({"kind": "neighbours", "version": 1, "episode": 0, "module": 0, "neighbours": [-1], "round": 0}, r"Neighbours.neighbours\[0\]: -1 outside"),
        ({"kind": "flood", "version": 1, "episode": 0, "sender": 0, "origin": 0, "reward": 0.0, "experience": "text"}, "Flood.experience: expected bytes, got str"),
        ({"kind": "flood", "version": 1, "episode": 0, "sender": 0, "origin": 0, "reward": 0.0, "experience": b"\x99"}, "Flood.experience: experience: unknown scheme"),
        ({"kind": "flood", "version": 1, "episode": 0, "sender": -2, "origin": 0, "reward": 0.0, "experience": b"\x15\x00\x00"}, "Flood.sender: -2 outside -1.."),
        ({"kind": "bye", "version": 1, "module": 0, "reason": b"bytes"}, "Bye.reason: expected str, got bytes"),
    ],
)
def test_decode_rejects(obj, problem):
    with pytest.raises(ProtocolError, match=problem):
        M.decode(msgpack.packb(obj, use_bin_type=True))


@pytest.mark.parametrize(
    "data, problem",
    [
        (b"", "not msgpack"),
        (b"\xc1", "not msgpack: FormatError"),
        (msgpack.packb(ACT) + b"\x00", "not msgpack: ExtraData"),
        (msgpack.packb(ACT)[:-1], "not msgpack"),
        (b"\x91" * 100_000, "not msgpack: StackError"),
        (b"\xdd\xff\xff\xff\xff", "exceeds max_array_len"),
        (b"\xdf\xff\xff\xff\xff", "exceeds max_map_len"),
        (b"\xc6\xff\xff\xff\xff", "not msgpack"),
        (b"\xdb\xff\xff\xff\xff", "not msgpack"),
        (b"\xd6\xff\x00\x00\x00\x00", "max_ext_len"),
        (b"\x81\x91\x00\x00", "not msgpack"),  # a list as a map key
        (b"\x81\xa2\xff\xfe\x00", "UnicodeDecodeError"),
        (b"\x00" * (MAX_PAYLOAD + 1), "exceeds MAX_PAYLOAD"),
    ],
)
def test_decode_rejects_bad_bytes(data, problem):
    with pytest.raises(ProtocolError, match=problem):
        M.decode(data)


def test_oversized_message_is_misuse():
    # A history payload of exactly MAX_PAYLOAD bytes is valid on its own,
    # but not inside a message's envelope.
    t = 699_048
    payload = E.encode(np.zeros((t, 2), dtype=np.int64), "history")
    assert len(payload) == MAX_PAYLOAD
    with pytest.raises(MisuseError, match="exceeds MAX_PAYLOAD"):
        M.encode(M.Flood(0, 0, 0, 0.0, payload))


# --------------------------------------------------------------------------
# Fuzzing: only ProtocolError escapes, and whatever decodes re-encodes


def check_decode(data: bytes) -> None:
    try:
        msg = M.decode(data)
    except ProtocolError:
        return
    assert M.decode(M.encode(msg)) == msg


@FUZZ
@given(st.binary(max_size=200))
def test_fuzz_random_bytes(data):
    check_decode(data)


@FUZZ
@given(messages, MUTATIONS)
def test_fuzz_mutated_bytes(msg, mutations):
    check_decode(mutate(M.encode(msg), mutations))


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=10)
    | st.binary(max_size=10)
    | st.sampled_from([b"\x15\x00\x00", b"\x13\x00", -1, 0, 8, 9, 255, 256, 2**63, "act", 1.5]),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=5), children, max_size=3),
    max_leaves=10,
)


def mutated_fields(msg, data) -> dict:
    w = wire(msg)
    keys = list(w)
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["replace", "delete", "add", "kind"]))
        if op == "replace" and keys:
            w[data.draw(st.sampled_from(keys))] = data.draw(msgpack_values)
        elif op == "delete" and w:
            del w[data.draw(st.sampled_from(list(w)))]
        elif op == "add":
            w[data.draw(st.text(max_size=8))] = data.draw(msgpack_values)
        elif op == "kind":
            w["kind"] = data.draw(st.sampled_from(list(M.KINDS)))
    return w


@FUZZ
@given(messages, st.data())
def test_fuzz_mutated_fields(msg, data):
    check_decode(msgpack.packb(mutated_fields(msg, data), use_bin_type=True))


def outcome(call, arg):
    try:
        return call(arg)
    except (ProtocolError, MisuseError) as exc:
        return type(exc), str(exc)


@FUZZ
@given(messages, st.data())
def test_fast_checks_agree_with_the_full_ones(msg, data):
    """decode and encode with the fast checks give what the full checks alone give, message or error."""
    wire_bytes = msgpack.packb(mutated_fields(msg, data) if data.draw(st.booleans()) else wire(msg), use_bin_type=True)
    kept = dict(M._FAST)
    fast = outcome(M.decode, wire_bytes), outcome(M.encode, msg)
    M._FAST.clear()
    try:
        full = outcome(M.decode, wire_bytes), outcome(M.encode, msg)
    finally:
        M._FAST.update(kept)
    assert fast == full


def test_the_frequent_kinds_have_fast_checks():
    assert {M.ExperienceShare, M.RewardShare, M.RoundDone, M.Act, M.ObserveAll, M.RoundTick} <= set(M._FAST)
    assert M.Placement not in M._FAST  # its invariant spans fields
