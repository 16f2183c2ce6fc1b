"""Golden vectors: one encoded, sealed example of every message kind, with its fields as JSON (tests/golden/).

A module written in another language checks itself against these files:
each holds the kind's fields, the message's bytes (``body``), the envelope's
inputs (run id, run key, zenoh key, sender, incarnation, sequence) and the
sealed bytes (``sealed``). An experience field is its payload's bytes (hex)
with its scheme and the nonzero counts as [observation, action, count];
a parameter field its payload's bytes with the nonzero values likewise.
The test holds this codec to every file, both ways. After a deliberate
change of the wire form (and of ``PROTOCOL_VERSION``):
``python -m tests.test_golden`` writes them again.
"""

import json
from pathlib import Path

import numpy as np

from module_node.exchange import PARAMETER_ROUND
from protocol import experience as E
from protocol import messages as m
from protocol import parameters as P
from protocol.envelope import PROTOCOL_VERSION, Seal
from protocol.keys import Keys

GOLDEN = Path(__file__).parent / "golden"
RUN_ID = "0123456789abcdef"
RUN_KEY = bytes(range(32))
INCARNATION = 1_700_000_000_000_000
"""The sender's incarnation in every vector (microseconds since the epoch); each vector is its first message."""


def _table() -> np.ndarray:
    t = np.zeros(E.TABLE_SHAPE)
    t[3, 1], t[3, 4], t[17, 0], t[200, 8] = 2.0, 1.0, 0.5, 3.25
    return t


HISTORY = np.array([[3, 1], [3, 4], [17, 0], [3, 1], [200, 8]])
KEYS = Keys(RUN_ID)
EXAMPLES = [  # (message, zenoh key, sender): one of every kind
    (m.Hello(module=2, pid=4242, episodes_done=0), KEYS.coordinator_inbox, 2),
    (m.EpisodeStart(episode=3, alpha=0.01, beta=1.5, steps=50), KEYS.broadcast, m.COORDINATOR_ID),
    (m.Observe(episode=3, step=7, module=2, observation=129), KEYS.module_control(2), m.COORDINATOR_ID),
    (m.ObserveAll(episode=3, step=7, observations=[5, -1, 255, 0]), KEYS.broadcast, m.COORDINATOR_ID),
    (m.Act(episode=3, step=7, module=2, action=4), KEYS.coordinator_inbox, 2),
    (m.Neighbours(episode=3, module=2, neighbours=[1, 5], round=12), KEYS.module_control(2), m.COORDINATOR_ID),
    (m.EpisodeEnd(episode=3, module=2, reward=-0.25, mean_reward=0.125), KEYS.module_control(2), m.COORDINATOR_ID),
    (m.RoundTick(episode=3, round=12), KEYS.broadcast, m.COORDINATOR_ID),
    (m.RewardShare(episode=3, round=12, sender=2, value=0.375), KEYS.module_exchange(1, 5), 2),
    (m.ExperienceShare(episode=3, round=12, sender=2, reward=0.375, experience=E.Payload.of(_table(), "rle")),
     KEYS.module_exchange(1, 5), 2),
    (m.Flood(episode=3, sender=2, origin=7, reward=1.0, experience=E.Payload.of(_table(), "sparse")),
     KEYS.module_exchange(1, 5), 2),
    (m.Gossip(episode=3, seq=9, sender=2, s_reward=0.5, weight=0.25, experience=E.Payload.of(_table() / 4, "rle")),
     KEYS.module_exchange(5), 2),
    (m.SharedUpdate(episode=3, alpha=0.01, beta=1.5, reward=0.5, experience=E.Payload.of(_table(), "sparse")),
     KEYS.module_control(2), m.COORDINATOR_ID),
    (m.RoundDone(episode=3, round=12, module=2, converged=True, value=0.375), KEYS.coordinator_inbox, 2),
    (m.UpdateDone(episode=3, module=2), KEYS.coordinator_inbox, 2),
    (m.Bye(module=2, reason="theta saved after 4 episodes"), KEYS.coordinator_inbox, 2),
    (m.Shutdown(reason="run complete"), KEYS.broadcast, m.COORDINATOR_ID),
    (m.Placement(episode=3, step=50, module=2, faces=[5, -1, 1, -1], parity=[1, 0], displacement=0),
     KEYS.module_control(2), m.COORDINATOR_ID),
    (m.HostHello(host="b", modules=[0, 1, 2], pid=4243), KEYS.hosts_inbox, m.host_agent_id([0, 1, 2])),
    (m.HostRun(host="b", flags=["--seed", "0"]), KEYS.host_control("b"), m.LAUNCHER_ID),
    (m.HostOrder(host="b", index=4, action="restart", module=1, from_checkpoint="latest"), KEYS.host_control("b"),
     m.LAUNCHER_ID),
    (m.HostAck(host="b", index=4, done=True, done_at=1700000000.5, reason=""), KEYS.hosts_inbox,
     m.host_agent_id([0, 1, 2])),
    (m.ModuleExit(host="b", module=1, status=-9), KEYS.hosts_inbox, m.host_agent_id([0, 1, 2])),
    (m.ParameterShare(episode=3, round=PARAMETER_ROUND, sender=2, parameters=P.Parameters.read(P.encode(_table() - 1.5 * (_table() > 2)))),
     KEYS.module_exchange(1, 5), 2),
    (m.HostKeys(host="b", keys={i: bytes(range(i, i + 32)) for i in (0, 1, 2)}), KEYS.hosts_inbox,
     m.host_agent_id([0, 1, 2])),
    (m.RunKeys(host="b", keys={i: bytes(range(i + 1, i + 33)) for i in (-1, 0, 1, 2, 3)}), KEYS.host_control("b"),
     m.LAUNCHER_ID),
]
# Central's upload: a history, the cheapest experience to code.
UPLOAD = (m.ExperienceShare(episode=3, round=0, sender=2, reward=-0.25, experience=E.Payload.of(HISTORY, "history")),
          KEYS.coordinator_inbox, 2)


def _field(value):
    if isinstance(value, E.Payload):
        nz = np.argwhere(value.counts)
        return {"payload": value.data.hex(), "scheme": E.scheme_of(value.data),
                "counts": [[int(o), int(a), float(value.counts[o, a])] for o, a in nz]}
    if isinstance(value, P.Parameters):
        nz = np.argwhere(value.theta)
        return {"payload": value.data.hex(), "theta": [[int(o), int(a), float(value.theta[o, a])] for o, a in nz]}
    if isinstance(value, dict):  # HostKeys', RunKeys' sender -> public key
        return {"public_keys": {str(sender): key.hex() for sender, key in value.items()}}
    return value


def _payload(value: dict):
    """An experience, parameter or public keys field of a vector, from its hex."""
    if "public_keys" in value:
        return {int(sender): bytes.fromhex(key) for sender, key in value["public_keys"].items()}
    data = bytes.fromhex(value["payload"])
    return E.Payload.read(data) if "scheme" in value else P.Parameters.read(data)


def vector(msg, key: str, sender: int) -> dict:
    """The golden vector of msg, sealed by sender (its first message) on key."""
    seal = Seal(RUN_ID, RUN_KEY, sender=sender, incarnation=INCARNATION)
    body = m.encode(msg)
    return {"kind": msg.kind, "tag": m.TAG[type(msg)], "protocol_version": PROTOCOL_VERSION,
            "fields": {name: _field(getattr(msg, name)) for name in msg.__struct_fields__},
            "body": body.hex(),
            "envelope": {"run_id": RUN_ID, "run_key": RUN_KEY.hex(), "zenoh_key": key, "sender": sender,
                         "incarnation": INCARNATION, "sequence": 0},
            "sealed": seal.seal(body, key).hex()}


def _files():
    return [(f"{msg.kind}.json", (msg, key, sender)) for msg, key, sender in EXAMPLES] + [("experience_share-upload.json", UPLOAD)]


def _message_of(doc: dict):
    """The message a vector's fields describe (experience payloads from their hex)."""
    cls = m.KINDS[doc["kind"]]
    values = [_payload(v) if isinstance(v, dict) else v for v in doc["fields"].values()]
    return cls(*values)


def test_every_kind_has_a_vector_and_no_vector_is_stray():
    assert [msg.kind for msg, _, _ in EXAMPLES] == list(m.KINDS)
    assert sorted(p.name for p in GOLDEN.glob("*.json")) == sorted(name for name, _ in _files())


def test_the_codec_gives_every_vector_and_takes_it_back():
    for name, (msg, key, sender) in _files():
        doc = json.loads((GOLDEN / name).read_text())
        assert vector(msg, key, sender) == doc, name  # encode and seal: the same bytes
        body, sealed = bytes.fromhex(doc["body"]), bytes.fromhex(doc["sealed"])
        described = _message_of(doc)
        assert list(doc["fields"]) == list(type(described).__struct_fields__), name
        assert m.decode(body) == described == msg, name
        env = doc["envelope"]
        receiver = Seal(env["run_id"], bytes.fromhex(env["run_key"]), sender=-1)
        assert m.open_message(receiver, sealed, env["zenoh_key"]) == described, name
        assert sealed[0] == doc["protocol_version"] and sealed.endswith(body), name
        for field, value in doc["fields"].items():
            if isinstance(value, dict) and "payload" in value:  # an experience or a theta: the values listed are the payload's
                table = np.zeros(E.TABLE_SHAPE)
                for o, a, c in value.get("counts", value.get("theta")):
                    table[o, a] = c
                data = bytes.fromhex(value["payload"])
                got = E.decode(data) if "scheme" in value else P.decode(data)
                assert np.array_equal(got, table), (name, field)


def write_vectors() -> None:
    GOLDEN.mkdir(exist_ok=True)
    for name, example in _files():
        (GOLDEN / name).write_text(json.dumps(vector(*example), indent=1) + "\n")


if __name__ == "__main__":
    write_vectors()
