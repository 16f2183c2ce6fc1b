"""protocol.envelope: what each header byte holds; and messages.open_message, the message check at the boundary."""

import pytest

from protocol import messages as m
from protocol.envelope import HEADER, PROTOCOL_VERSION, Seal, run_mark, stamp_of
from protocol.errors import ProtocolError

KEY = "dgaps/r1/coord/in"


def reason(receiver: Seal, data: bytes) -> str:
    try:
        m.open_message(receiver, data, KEY)
    except ProtocolError as exc:
        return exc.reason
    return "accepted"


def test_the_header_is_version_run_mark_stamp_and_tag():
    seal = Seal("r1", b"k" * 32, sender=-1, incarnation=7)
    body = m.encode(m.Shutdown(reason="x"))
    data = seal.seal(body, KEY)
    assert HEADER == 41 and len(data) == HEADER + len(body) and data.endswith(body)
    assert data[0] == PROTOCOL_VERSION and data[1:5] == run_mark("r1") != run_mark("r2")
    assert data[5:9] == (-1).to_bytes(4, "big", signed=True)
    assert data[9:17] == (7).to_bytes(8, "big") and data[17:25] == bytes(8)  # incarnation, sequence 0
    assert stamp_of(data) == (-1, 7, 0) and stamp_of(seal.seal(body, KEY)) == (-1, 7, 1)
    assert stamp_of(body) is None
    assert len(Seal("r1", b"k" * 32, sender=2).seal(m.encode(m.Act(3, 7, 2, 4)), KEY)) == 47  # an Act on the wire


def test_open_message_checks_the_body_and_who_it_says_it_is_from():
    module_2, coordinator = Seal("r1", b"k" * 32, sender=2), Seal("r1", b"k" * 32, sender=-1)
    act = m.Act(episode=0, step=0, module=2, action=1)
    assert m.open_message(coordinator, module_2.seal(m.encode(act), KEY), KEY) == act
    assert reason(coordinator, module_2.seal(m.encode(m.Act(0, 0, 3, 1)), KEY)) == "sender mismatch"
    assert reason(coordinator, module_2.seal(m.encode(m.Observe(0, 0, 2, 1)), KEY)) == "sender mismatch"
    assert reason(coordinator, module_2.seal(b"\x95\x05\x00\x00\x02\x09", KEY)) == "malformed message"
    assert reason(coordinator, module_2.seal(b"\xc1", KEY)) == "malformed message"
    assert reason(coordinator, Seal("r2", b"k" * 32, sender=2).seal(m.encode(act), KEY)) == "foreign run"
    with pytest.raises(ProtocolError, match="Act.module is 3, its envelope's sender 2"):
        m.open_message(coordinator, module_2.seal(m.encode(m.Act(0, 0, 3, 1)), KEY), KEY)
