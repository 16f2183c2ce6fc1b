"""messages.experience_of: a received experience payload is decoded once, and
the shared table cannot be changed by whoever uses it."""

import numpy as np
import pytest

from protocol import experience as E
from protocol import messages as M
from protocol.errors import MisuseError, ProtocolError


def table(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.zeros((256, 9))
    t.flat[rng.choice(2304, 40, replace=False)] = rng.random(40) * 7 / 3
    return t


@pytest.fixture
def decodes(monkeypatch):
    """Count the experience decodes the message layer makes."""
    calls = []
    real = E.decode

    def counting(data):
        calls.append(bytes(data))
        return real(data)

    monkeypatch.setattr(M.experience, "decode", counting)
    return calls


def test_a_received_payload_is_decoded_once(decodes):
    counts = table(1)
    wire = M.encode(M.ExperienceShare(episode=0, round=3, sender=2, reward=0.5, experience=E.encode(counts, "rle")))
    M._decoded.clear()  # as a receiving process that has not seen these bytes
    decodes.clear()
    msg = M.decode(wire)
    got = M.experience_of(msg)
    assert len(decodes) == 1
    assert got.tobytes() == counts.tobytes()
    assert M.experience_of(M.decode(wire)) is got and len(decodes) == 1


def test_the_table_is_read_only():
    msg = M.decode(M.encode(M.Flood(episode=0, sender=1, origin=1, reward=0.0, experience=E.encode(table(2), "rle"))))
    with pytest.raises(ValueError):
        M.experience_of(msg)[0, 0] = 1.0


def test_unchecked_payloads_are_decoded_and_checked_now(decodes):
    payload = E.encode(table(3), "sparse")
    M._decoded.clear()
    msg = M.Gossip(episode=0, seq=0, sender=1, s_reward=0.0, weight=1.0, experience=payload)
    assert M.experience_of(msg).tobytes() == table(3).tobytes() and len(decodes) == 1
    with pytest.raises(ProtocolError, match="rle: truncated"):
        M.experience_of(M.Flood(episode=0, sender=1, origin=1, reward=0.0, experience=b"\x15\x00"))
    with pytest.raises(MisuseError, match="carries no experience"):
        M.experience_of(M.RewardShare(episode=0, round=0, sender=1, value=0.0))


def test_the_cache_is_bounded_and_a_miss_decodes_again(decodes):
    payloads = [E.encode(table(100 + i), "rle") for i in range(M.DECODED_KEPT + 5)]
    msgs = [M.decode(M.encode(M.Flood(episode=0, sender=1, origin=1, reward=0.0, experience=p))) for p in payloads]
    assert len(M._decoded) == M.DECODED_KEPT
    decodes.clear()
    assert M.experience_of(msgs[0]).tobytes() == table(100).tobytes()  # evicted: decoded again
    assert M.experience_of(msgs[-1]).tobytes() == table(100 + M.DECODED_KEPT + 4).tobytes()  # kept
    assert len(decodes) == 1


def test_our_own_payload_is_never_decoded(decodes):
    counts = table(4)
    counts[0, 0] = -0.0  # the codec's zeros are +0.0: the kept table must be the decoded one
    M._decoded.clear()
    payload = M.encode_experience(counts, "rle")
    wire = M.encode(M.ExperienceShare(episode=0, round=1, sender=3, reward=0.25, experience=payload))
    got = M.experience_of(M.decode(wire))
    assert not decodes
    assert got.tobytes() == E.decode(payload).tobytes()
    with pytest.raises(MisuseError, match="counts must be"):
        M.encode_experience(np.zeros((3, 2)), "rle")
