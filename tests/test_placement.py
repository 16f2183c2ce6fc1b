"""protocol.messages.Placement: round trip, and every malformed one rejected with the field named; run ids and keys."""

import msgspec
import pytest

from protocol import messages as m
from protocol.errors import MisuseError, ProtocolError
from protocol.keys import Keys, check_run_id, new_run_id

GOOD = m.Placement(episode=3, step=50, module=2, faces=[5, -1, 1, -1], parity=[1, 0], displacement=0)


def raw(**changes):
    """GOOD's wire array with fields changed (``...``: left out; ``extra``: one more element; ``tag``: another)."""
    d = {"tag": m.TAG[m.Placement], "episode": 3, "step": 50, "module": 2, "faces": [5, -1, 1, -1],
         "parity": [1, 0], "displacement": 0}
    d.update(changes)
    return msgspec.msgpack.encode([v for v in d.values() if v is not ...])


def test_round_trip():
    assert m.decode(m.encode(GOOD)) == GOOD


@pytest.mark.parametrize("changes, where", [
    ({"faces": [5, -1, 1]}, "faces"),
    ({"faces": [5, 5, -1, -1]}, "faces"),
    ({"faces": [2, -1, -1, -1]}, "faces"),
    ({"faces": [-2, -1, -1, -1]}, "faces[0]"),
    ({"parity": [2, 0]}, "parity[0]"),
    ({"displacement": 2}, "displacement"),
    ({"displacement": True}, "displacement"),
    ({"episode": -1}, "episode"),
    ({"step": 1.5}, "step"),
    ({"extra": 1}, "Placement: 7 fields, expected 6"),
    ({"module": ...}, "Placement: 5 fields, expected 6"),
    ({"tag": 99}, "unknown kind 99"),
])
def test_bad_messages_are_rejected_naming_the_problem(changes, where):
    with pytest.raises(ProtocolError, match=where.replace("[", r"\[").replace("]", r"\]")):
        m.decode(raw(**changes))


def test_another_kind_is_not_a_placement():
    act = m.encode(m.Act(episode=0, step=0, module=2, action=1))
    with pytest.raises(ProtocolError, match="expected placement"):
        m.expect(m.decode(act), m.Placement)


def test_garbage_and_misuse():
    with pytest.raises(ProtocolError):
        m.decode(b"\xc1\x00")
    with pytest.raises(ProtocolError):
        m.decode(raw(faces=[7] * 2000))
    with pytest.raises(MisuseError):
        m.encode(m.Placement(episode=0, step=0, module=0, faces=[0, -1, -1, -1], parity=[0, 0], displacement=0))


def test_run_ids_and_keys():
    a, b = new_run_id(), new_run_id()
    assert a != b and check_run_id(a) == a
    with pytest.raises(ValueError, match="run id"):
        check_run_id("a/b")
    k = Keys(a)
    assert k.module_subscription(3) == f"dgaps/{a}/mod/**/3/**"
    assert k.module_exchange(12, 3, 7) == f"dgaps/{a}/mod/3/7/12/x" and k.module_exchange(3) == f"dgaps/{a}/mod/3/x"
    assert k.module_of_token(k.module_token(12)) == 12
    assert k.module_of_token(k.coordinator_token) is None
    assert k.module_of_token(Keys(b).module_token(12)) is None
