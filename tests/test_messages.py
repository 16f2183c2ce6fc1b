"""Message layer: round-trips of every kind, the checks decode applies (each naming the problem), the
send-side check, who may send each kind, and fuzzing (random bytes, mutated bytes, mutated msgpack
arrays) that only ProtocolError escapes decode."""

import math

import msgspec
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
real = st.floats(allow_nan=False, allow_infinity=False)  # (an int is taken too: test_int_accepted_for_float...)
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
        return E.Payload.of(h, scheme)
    return E.Payload.of(E.counts_from_history(h) / draw(st.sampled_from([1, 2, 3, 7.5])), scheme)


@st.composite
def thetas(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    theta = np.zeros(E.TABLE_SHAPE)
    rows = rng.choice(256, draw(st.integers(0, 20)), replace=False)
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
    M.ParameterShare: st.builds(M.ParameterShare, episode=nonneg, round=small, sender=sender, parameters=thetas()),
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
    M.HostKeys: st.builds(M.HostKeys, host=host, keys=st.dictionaries(module, st.binary(min_size=32, max_size=32),
                                                                      min_size=1, max_size=4)),
    M.RunKeys: st.builds(M.RunKeys, host=host, keys=st.dictionaries(st.integers(-1, 20), st.binary(min_size=32,
                                                                                                   max_size=32),
                                                                    min_size=1, max_size=4)),
}
messages = st.one_of(*STRATEGIES.values())


def test_every_kind_has_a_strategy_and_a_tag_of_its_own():
    assert set(STRATEGIES) == set(M.KINDS.values())
    assert len(M.KINDS) == 26
    assert sorted(M.TAG.values()) == list(range(1, 27))  # one msgpack byte each
    assert [cls.kind for cls in M.KINDS.values()] == list(M.KINDS)


def wire(msg) -> list:
    return msgspec.msgpack.decode(M.encode(msg))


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
    w = msgspec.msgpack.decode(data)
    fields = [getattr(msg, f) for f in msg.__struct_fields__]
    assert w == [M.TAG[type(msg)], *(f.data if isinstance(f, E.Payload) else f for f in fields)]


def test_wire_form_example():
    assert M.encode(M.Act(3, 7, 2, 4)) == bytes([0x95, M.TAG[M.Act], 3, 7, 2, 4])  # 6 bytes
    assert wire(M.ObserveAll(0, 1, [5, -1, 255])) == [M.TAG[M.ObserveAll], 0, 1, [5, -1, 255]]


def test_int_accepted_for_float_and_numpy_values_written_as_plain_ones():
    msg = M.RoundDone(episode=np.int64(2), round=0, module=1, converged=np.bool_(True), value=3)
    back = M.decode(M.encode(msg))
    assert back == M.RoundDone(2, 0, 1, True, 3.0)
    assert type(back.value) is float and type(back.episode) is int and type(back.converged) is bool
    assert M.encode(back) == M.encode(M.RoundDone(2, 0, 1, True, 3.0))  # as the float it is received as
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
# Misuse: encoding our own invalid message (the send-side check)


@pytest.mark.parametrize(
    "make, problem",
    [
        (lambda: M.Act(0, 0, 0, 9), "Act.action: expected int <= 8, got 9"),
        (lambda: M.Act(-1, 0, 0, 0), "Act.episode: expected int >= 0, got -1"),
        (lambda: M.Act(0, 0, 0, True), "Act.action: expected int, got bool"),
        (lambda: M.Act(2**63, 0, 0, 0), "Act.episode: expected int <= 9223372036854775807"),
        (lambda: M.Observe(0, 0, 0, 256), "Observe.observation: expected int <= 255, got 256"),
        (lambda: M.EpisodeEnd(0, 0, math.nan, 0.0), "EpisodeEnd.reward: expected a finite float, got nan"),
        (lambda: M.EpisodeEnd(0, 0, 10**400, 0.0), "EpisodeEnd: cannot encode"),
        (lambda: M.EpisodeStart(0, -0.1, 1.0, 50), "EpisodeStart.alpha: expected float >= 0.0, got -0.1"),
        (lambda: M.EpisodeStart(0, 0.1, 1.0, 0), "EpisodeStart.steps: expected int >= 1, got 0"),
        (lambda: M.Gossip(0, 0, 0, 0.0, -1.0, E.encode(np.zeros((256, 9)), "rle")), "Gossip.weight"),
        (lambda: M.Flood(0, 0, 0, 0.0, b"\x15\x00"), "Flood.experience: rle: truncated"),
        (lambda: M.Flood(0, 0, 0, 0.0, "x"), "Flood.experience: expected bytes, got str"),
        (lambda: M.ObserveAll(0, 0, []), "ObserveAll.observations: expected array of length >= 1"),
        (lambda: M.ObserveAll(0, 0, [0, 300]), r"ObserveAll.observations\[1\]: expected int <= 255, got 300"),
        (lambda: M.RoundDone(0, 0, 0, 1, 0.0), "RoundDone.converged: expected bool, got int"),
        (lambda: M.Bye(0, "\ud800"), "Bye: cannot encode"),
        (lambda: M.Shutdown("x" * 5000), "Shutdown.reason: expected str of length <= 4096"),
        (lambda: M.HostOrder("h", 0, "jump", 0, ""), "HostOrder.action: invalid enum value 'jump'"),
        (lambda: {"kind": "act"}, "not a protocol message: dict"),
    ],
)
def test_the_send_side_check_names_the_problem(sends_checked, make, problem):
    sends_checked(True)
    with pytest.raises(MisuseError, match=problem):
        M.encode(make())


def test_checks_across_fields_refuse_at_construction():
    with pytest.raises(MisuseError, match="Neighbours.neighbours: duplicate ids"):
        M.Neighbours(0, 0, [1, 1], 0)
    with pytest.raises(MisuseError, match="names the module itself"):
        M.Placement(0, 0, 0, [0, -1, -1, -1], [0, 0], 0)


def test_without_the_check_a_send_costs_no_decode_and_writes_what_it_is_given(monkeypatch, sends_checked):
    sends_checked(False)
    monkeypatch.setattr(M, "decode", lambda data: pytest.fail("decoded our own message"))
    assert M.encode(M.Act(0, 0, 0, 9)) == bytes([0x95, M.TAG[M.Act], 0, 0, 0, 9])


@FAST
@given(messages)
def test_the_check_changes_no_valid_message(msg):
    assert M.checking_sends()  # the suite's
    checked = M.encode(msg)
    M.check_sends(False)
    try:
        assert M.encode(msg) == checked
    finally:
        M.check_sends(True)


def test_misuse_of_decode():
    with pytest.raises(MisuseError):
        M.decode("not bytes")


# --------------------------------------------------------------------------
# Decode: every kind of bad input, with the problem named

ACT = [M.TAG[M.Act], 0, 0, 0, 1]


def with_(i, value):
    return [value if k == i else v for k, v in enumerate(ACT)]


@pytest.mark.parametrize(
    "obj, problem",
    [
        ({"kind": "act"}, "not a message: expected a non-empty array, got map"),
        (7, "not a message: expected a non-empty array, got int"),
        ([], "not a message: expected a non-empty array, got an empty array"),
        (with_(0, "act"), "unknown kind 'act'"),
        (with_(0, 99), "unknown kind 99"),
        (ACT[:-1], "Act: 3 fields, expected 4"),
        (ACT + [1], "Act: 5 fields, expected 4"),
        (with_(4, 9), "Act.action: expected int <= 8, got 9"),
        (with_(4, -1), "Act.action: expected int >= 0, got -1"),
        (with_(4, 1.0), "Act.action: expected int, got float"),
        (with_(4, False), "Act.action: expected int, got bool"),
        (with_(4, None), "Act.action: expected int, got None"),
        (with_(4, "1"), "Act.action: expected int, got str"),
        (with_(2, -5), "Act.step: expected int >= 0, got -5"),
        (with_(1, 2**64 - 1), "Act.episode: expected int <= 9223372036854775807, got 18446744073709551615"),
        (with_(3, M.MAX_MODULES), "Act.module: expected int <= 65535"),
        ([M.TAG[M.EpisodeEnd], 0, 0, math.inf, 0.0], "EpisodeEnd.reward: expected a finite float, got inf"),
        ([M.TAG[M.EpisodeEnd], 0, 0, True, 0.0], "EpisodeEnd.reward: expected float, got bool"),
        ([M.TAG[M.RoundDone], 0, 0, 0, 1, 0.0], "RoundDone.converged: expected bool, got int"),
        ([M.TAG[M.ObserveAll], 0, 0, {"a": 1}], "ObserveAll.observations: expected array, got object"),
        ([M.TAG[M.ObserveAll], 0, 0, [1, [2]]], r"ObserveAll.observations\[1\]: expected int, got array"),
        ([M.TAG[M.Neighbours], 0, 0, [-1], 0], r"Neighbours.neighbours\[0\]: expected int >= 0, got -1"),
        ([M.TAG[M.Neighbours], 0, 0, [1, 1], 0], "Neighbours.neighbours: duplicate ids"),
        ([M.TAG[M.Flood], 0, 0, 0, 0.0, "text"], "Flood.experience: expected bytes, got str"),
        ([M.TAG[M.Flood], 0, 0, 0, 0.0, b"\x99"], "Flood.experience: experience: unknown scheme"),
        ([M.TAG[M.Flood], 0, -2, 0, 0.0, b"\x15\x00\x00"], "Flood.sender: expected int >= -1, got -2"),
        ([M.TAG[M.Bye], 0, b"bytes"], "Bye.reason: expected str, got bytes"),
        ([M.TAG[M.HostOrder], "H", 0, "kill", 0, ""], "HostOrder.host: expected str matching regex"),
    ],
)
def test_decode_rejects(obj, problem):
    with pytest.raises(ProtocolError, match=problem):
        M.decode(msgspec.msgpack.encode(obj))


@pytest.mark.parametrize(
    "data, problem",
    [
        (b"", "not msgpack: Input data was truncated"),
        (b"\xc1", "not msgpack: MessagePack data is malformed: invalid opcode"),
        (msgspec.msgpack.encode(ACT) + b"\x00", "not msgpack: MessagePack data is malformed: trailing characters"),
        (msgspec.msgpack.encode(ACT)[:-1], "not msgpack: Input data was truncated"),
        (b"\x91" * 100_000, "not a message|nested too deeply"),
        (b"\xdd\xff\xff\xff\xff", "not msgpack: Input data was truncated"),
        (b"\xdf\xff\xff\xff\xff", "not a message: Expected array, got object"),
        (b"\xc6\xff\xff\xff\xff", "not msgpack"),
        (b"\xd6\xff\x00\x00\x00\x00", "not a message: expected a non-empty array"),
        (b"\x81\x91\x00\x00", "not a message"),  # a list as a map key
        (bytes([0x93, M.TAG[M.Bye], 0, 0xa2, 0xff, 0xfe]), "not msgpack: Invalid UTF-8"),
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
# Who may send a kind: the body against its envelope's sender


def test_a_body_must_name_the_sender_its_envelope_names():
    assert M.sender_error(M.Act(0, 0, 3, 1), 3) is None
    assert M.sender_error(M.Act(0, 0, 3, 1), 2) == "Act.module is 3, its envelope's sender 2"
    assert M.sender_error(M.RewardShare(0, 0, 4, 0.5), 4) is None
    assert M.sender_error(M.ExperienceShare(0, 0, M.COORDINATOR_ID, 0.5, b"\x15\x00\x00"), M.COORDINATOR_ID) is None
    assert M.sender_error(M.Observe(0, 0, 3, 1), 2) == "Observe comes from the coordinator, not from sender 2"
    assert M.sender_error(M.Shutdown("x"), M.LAUNCHER_ID) is None and M.sender_error(M.Shutdown("x"), 0) is not None
    assert M.sender_error(M.HostRun("h", []), M.LAUNCHER_ID) is None
    assert M.sender_error(M.HostRun("h", []), M.COORDINATOR_ID) is not None
    assert M.sender_error(M.HostHello("h", [4, 5], 9), M.host_agent_id([4, 5])) is None
    assert M.sender_error(M.HostHello("h", [4, 5], 9), M.host_agent_id([6])) is not None
    assert M.sender_error(M.ModuleExit("h", 4, 0), M.host_agent_id([4])) is None
    assert M.sender_error(M.ModuleExit("h", 4, 0), 4) is not None
    assert M.sender_error(M.HostKeys("h", {4: b"k" * 32, 5: b"k" * 32}), M.host_agent_id([4, 5])) is None
    assert M.sender_error(M.HostKeys("h", {4: b"k" * 32}), M.host_agent_id([3])) is not None
    assert M.sender_error(M.RunKeys("h", {-1: b"k" * 32}), M.LAUNCHER_ID) is None
    assert M.sender_error(M.RunKeys("h", {-1: b"k" * 32}), M.COORDINATOR_ID) is not None
    for cls in M.KINDS.values():
        assert cls.sent_by in ("coordinator", "launcher", "coordinator or launcher", "host agent") or \
            cls.sent_by in cls.__struct_fields__, cls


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


def mutated_fields(msg, data) -> list:
    w = wire(msg)
    for _ in range(data.draw(st.integers(1, 3))):
        op = data.draw(st.sampled_from(["replace", "delete", "add", "tag"]))
        if op == "replace" and len(w) > 1:
            w[data.draw(st.integers(1, len(w) - 1))] = data.draw(msgpack_values)
        elif op == "delete" and w:
            del w[data.draw(st.integers(0, len(w) - 1))]
        elif op == "add":
            w.append(data.draw(msgpack_values))
        elif op == "tag" and w:
            w[0] = data.draw(st.sampled_from(list(M.TAG.values())) | st.integers(-5, 300))
    return w


@FUZZ
@given(messages, st.data())
def test_fuzz_mutated_fields(msg, data):
    check_decode(msgspec.msgpack.encode(mutated_fields(msg, data)))
