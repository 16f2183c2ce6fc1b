"""Per-process identity (``protocol.identity``, ``dgaps run --sign``): no process can speak for another.

Every process of a run holds the run key, so the envelope's tag alone lets any module seal a message in
another module's name. Signed, a message is taken only if its signature is that of the sender its stamp
claims. Here: the keys and their files, the envelope's check (before the freshness window, so a forger
cannot move another sender's window), and a real run over zenoh in which a peer holding module 0's keys
sends shares in module 1's name: taken in without signing (only the shared run key stood in their way:
the exchange cores find them stale), rejected and counted as impersonated with it.
"""

import itertools
import os
import threading

import pytest

from coordinator.checks import assert_same_run, run_of_dir
from coordinator.engine.local import run_local
from protocol import messages as m
from protocol.envelope import Seal, stamp_of
from protocol.errors import ProtocolError
from protocol.identity import (IDENTITY_DIR, Identity, identity_from, new_keys, public_of, read_identity,
                               write_keys)
from protocol.transport_zenoh import Delivery, ZenohOptions, ZenohTransport, free_loopback_endpoint

N, EPISODES, FORGED = 6, 10, 12
KEY = "dgaps/r/mod/2/x"


def _identities(senders=(-1, 0, 1, 2)):
    private = new_keys(senders)
    public = public_of(private)
    return {s: Identity(private[s], public) for s in senders}, private


def test_a_signature_is_its_senders_only():
    ids, _ = _identities()
    sig = ids[0].sign(b"share")
    assert ids[2].verify(0, b"share", sig)
    assert not ids[2].verify(1, b"share", sig)  # module 0's signature does not make it module 1's
    assert not ids[2].verify(0, b"sharE", sig)
    assert not ids[2].verify(7, b"share", sig)  # a sender with no public key
    assert not ids[2].verify(0, b"share", sig[:-1])


def test_the_key_files_are_the_owners_and_say_every_public_key(tmp_path):
    d = tmp_path / IDENTITY_DIR
    write_keys(d, new_keys([-1, 0, 1]))
    assert {p.name for p in d.iterdir()} == {"-1.key", "0.key", "1.key", "public.json"}
    assert all(os.stat(d / f"{s}.key").st_mode & 0o777 == 0o600 for s in (-1, 0, 1))
    me, listener = read_identity(d, 0), read_identity(d, None)
    assert listener.verify(0, b"x", me.sign(b"x")) and listener.senders == {-1, 0, 1}
    with pytest.raises(ValueError, match="only verifies"):
        listener.sign(b"x")
    assert identity_from(None, 0) is None
    os.chmod(d / "1.key", 0o644)
    with pytest.raises(ValueError, match="may be read or written by others"):
        read_identity(d, 1)
    os.chmod(d / "1.key", 0o600)
    (d / "1.key").write_text((d / "0.key").read_text())  # another sender's key under 1's name
    with pytest.raises(ValueError, match="is not the key public.json gives sender 1"):
        read_identity(d, 1)
    with pytest.raises(FileExistsError):
        write_keys(d, new_keys([0]))


def test_a_signed_envelope_from_another_sender_is_impersonated_and_moves_no_window():
    ids, private = _identities()
    key = os.urandom(32)
    receiver = Seal("r", key, sender=2, identity=ids[2])
    real = Seal("r", key, sender=1, identity=ids[1], incarnation=10)
    assert receiver.open(real.seal(b"first", KEY), KEY) == b"first"
    # Module 0, holding the run key and its own private key, seals as module 1, a later incarnation.
    forger = Seal("r", key, sender=1, identity=ids[0], incarnation=11)
    with pytest.raises(ProtocolError) as caught:
        receiver.open(forger.seal(b"forged", KEY), KEY)
    assert caught.value.reason == "impersonated"
    assert receiver.open(real.seal(b"second", KEY), KEY) == b"second"  # module 1's window untouched
    # Without identities the same forgery opens, and module 1's own next message is then an old incarnation's.
    plain = Seal("r", key, sender=2)
    plain.open(Seal("r", key, sender=1, incarnation=10).seal(b"first", KEY), KEY)
    assert plain.open(Seal("r", key, sender=1, incarnation=11).seal(b"forged", KEY), KEY) == b"forged"
    with pytest.raises(ProtocolError) as caught:
        plain.open(Seal("r", key, sender=1, incarnation=10).seal(b"second", KEY), KEY)
    assert caught.value.reason == "old incarnation"


def test_an_unsigned_envelope_is_refused_by_a_signed_receiver():
    ids, _ = _identities()
    key = os.urandom(32)
    with pytest.raises(ProtocolError) as caught:
        Seal("r", key, sender=2, identity=ids[2]).open(Seal("r", key, sender=1).seal(b"x" * 80, KEY), KEY)
    assert caught.value.reason == "forged"  # its body read 64 bytes on: the tag does not match


class Impostor:
    """A peer with the run key (and, in a signed run, module 0's keys) that speaks as module 1.

    It follows the run until its modules play episode 2, then sends FORGED reward shares of episode 0 in
    module 1's name to every other module, stamped with module 1's incarnation and sequence numbers just
    ahead of its own, so that only the signature can tell them from module 1's."""

    def __init__(self, endpoint: str, run_key: bytes, identity_dir):
        self.key, self.identity_dir = run_key, identity_dir
        self.stop, self.sent, self.error = threading.Event(), 0, None
        self.run_id = None
        self._me = ZenohTransport(ZenohOptions(listen=(endpoint,)), "dgaps/**")
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        try:
            ear, one, episode = None, None, -1
            while not self.stop.is_set() and (one is None or episode < 2):
                event = self._me.recv(0.1)
                if not isinstance(event, Delivery):
                    continue
                if ear is None:
                    self.run_id = event.key.split("/")[1]
                    ear = Seal(self.run_id, self.key, sender=99, identity=identity_from(self.identity_dir, None))
                stamp = stamp_of(event.payload)
                if stamp is not None and stamp[0] == 1:
                    one = stamp[1], max(stamp[2], one[1] if one else 0)
                msg = m.decode(ear.open(event.payload, event.key))
                if isinstance(msg, m.Observe | m.ObserveAll):
                    episode = max(episode, msg.episode)
            if self.stop.is_set():
                return
            me = None if self.identity_dir is None else read_identity(self.identity_dir, 0)
            forger = Seal(self.run_id, self.key, sender=1, incarnation=one[0], identity=me)
            forger._seq = itertools.count(one[1] + 1000)  # ahead of module 1's own: fresh, in its window
            for k in range(FORGED):
                target = [j for j in range(N) if j != 1][k % (N - 1)]
                key = f"dgaps/{self.run_id}/mod/{target}/x"
                body = m.encode(m.RewardShare(episode=0, round=0, sender=1, value=1e6))
                self._me.send(key, forger.seal(body, key))
                self.sent += 1
            while not self.stop.is_set():
                self._me.recv(0.1)
        except Exception as exc:  # reported by the test, after the run is stopped
            self.error = f"{type(exc).__name__}: {exc}"

    def close(self):
        self.stop.set()
        self._thread.join(30)
        self._me.close()


@pytest.mark.slow
@pytest.mark.parametrize("sign", [True, False])
def test_a_module_speaking_for_another_is_rejected_only_when_signed(tmp_path, small, assert_gone, sign):
    from coordinator.processes.launcher import LaunchOptions, launch_run

    scenario = small(EPISODES, max_rounds=8)
    endpoint, run_key = free_loopback_endpoint(), os.urandom(32)
    impostor = Impostor(endpoint, run_key, tmp_path / "run-0" / IDENTITY_DIR if sign else None)
    try:
        result = launch_run(scenario, "agree-end", seed=4, run=0, out=tmp_path,
                            options=LaunchOptions(connect=(endpoint,), start_timeout=60.0, run_key=run_key.hex(),
                                                  sign=sign))
    finally:
        impostor.close()
    assert impostor.error is None and impostor.run_id == result.run_id and impostor.sent == FORGED
    rejected = result.timing["rejected"]
    modules = [rejected.get(f"module-{j}", {}) for j in range(N) if j != 1]
    impersonated = sum(r.get("impersonated", 0) for r in modules)
    stale = sum(r.get("stale episode", 0) for r in modules)
    assert sum(r.get("forged", 0) for r in modules) == 0
    if sign:
        assert (impersonated, stale) == (FORGED, 0)
    else:
        assert (impersonated, stale) == (0, FORGED)  # taken in: only the exchange cores' own checks caught them
    assert_same_run(run_of_dir(tmp_path / "run-0"), run_local(scenario, "agree-end", seed=4), ignore=("rounds",))
    assert_gone(result.pids, str(tmp_path))
