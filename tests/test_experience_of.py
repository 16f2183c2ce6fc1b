"""An experience field is decoded once, by the receiver's decoder, and its counts travel with the message:
a sender never decodes its own, nothing is kept process-wide, and the table cannot be changed by its users."""

import numpy as np
import pytest

from protocol import experience as E
from protocol import messages as M
from protocol.errors import MisuseError, ProtocolError
from protocol.experience import Payload


def table(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.zeros((256, 9))
    t.flat[rng.choice(2304, 40, replace=False)] = rng.random(40) * 7 / 3
    return t


@pytest.fixture
def decodes(monkeypatch):
    """Count the experience decodes (every path to the kernels goes through experience._decode)."""
    calls = []
    real = E._decode

    def counting(data, scheme):
        calls.append(bytes(data))
        return real(data, scheme)

    monkeypatch.setattr(E, "_decode", counting)
    return calls


def test_a_received_payload_is_decoded_once_and_its_counts_travel_with_the_message(decodes):
    counts = table(1)
    wire = M.encode(M.ExperienceShare(episode=0, round=3, sender=2, reward=0.5, experience=Payload.of(counts, "rle")))
    decodes.clear()
    msg = M.decode(wire)
    assert len(decodes) == 1
    got = M.experience_of(msg)
    assert got is msg.experience.counts and len(decodes) == 1
    assert got.tobytes() == counts.tobytes()
    again = M.decode(wire)  # the same bytes again: decoded again (nothing is kept beside the message)
    assert len(decodes) == 2 and M.experience_of(again) is not got


def test_the_table_is_read_only():
    msg = M.decode(M.encode(M.Flood(episode=0, sender=1, origin=1, reward=0.0, experience=Payload.of(table(2), "rle"))))
    with pytest.raises(ValueError):
        M.experience_of(msg)[0, 0] = 1.0
    with pytest.raises(ValueError):
        Payload.of(table(2), "rle").counts[0, 0] = 1.0


def test_plain_bytes_built_in_memory_are_decoded_and_checked_when_asked(decodes):
    payload = E.encode(table(3), "sparse")
    msg = M.Gossip(episode=0, seq=0, sender=1, s_reward=0.0, weight=1.0, experience=payload)
    assert M.experience_of(msg).tobytes() == table(3).tobytes() and len(decodes) == 1
    with pytest.raises(ProtocolError, match="rle: truncated"):
        M.experience_of(M.Flood(episode=0, sender=1, origin=1, reward=0.0, experience=b"\x15\x00"))
    with pytest.raises(MisuseError, match="carries no experience"):
        M.experience_of(M.RewardShare(episode=0, round=0, sender=1, value=0.0))


def test_our_own_payload_is_never_decoded_and_holds_the_table_a_receiver_decodes(decodes, sends_checked):
    sends_checked(False)  # as in a run: what a sender itself costs
    counts = table(4)
    counts[0, 0] = -0.0  # the codec's zeros are +0.0: the kept table must be the decoded one
    own = Payload.of(counts, "rle")
    history = np.array([[3, 1], [3, 1], [200, 8]])
    upload = Payload.of(history, "history")
    wire = M.encode(M.ExperienceShare(episode=0, round=1, sender=3, reward=0.25, experience=own))
    assert not decodes
    got = M.experience_of(M.decode(wire))
    assert got.tobytes() == own.counts.tobytes() == E.decode(own.data).tobytes()
    assert upload.counts.tobytes() == E.decode(upload.data).tobytes() == E.counts_from_history(history).tobytes()
    with pytest.raises(MisuseError, match="counts must be"):
        Payload.of(np.zeros((3, 3)), "rle")


def test_a_payload_equals_its_bytes_and_shows_its_scheme():
    own = Payload.of(table(5), "sparse")
    assert own == own.data and own == Payload.read(own.data) and own != Payload.of(table(6), "sparse")
    assert hash(own) == hash(own.data) and len(own) == len(own.data)
    assert repr(own) == f"Payload({len(own.data)} bytes, sparse)"
