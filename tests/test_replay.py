"""Replays: a captured genuine sealed message published again is refused and counted, also across a restart.

The sans-IO window of ``protocol.envelope`` first, then real runs on
loopback with a peer that captures the run's genuine envelopes and
publishes them again later, verbatim: nothing is learned from them, every
process counts them, and after a module restart the old incarnation's
messages are refused while the new process rejoins.
"""

import threading
from collections import Counter

import pytest

from coordinator.checks import assert_same_run, run_of_dir
from coordinator.engine.local import run_local
from coordinator.results import read_metrics
from coordinator.processes.launcher import LaunchOptions, launch_run
from protocol.envelope import WINDOW, Seal, stamp_of
from protocol.errors import ProtocolError
from protocol.transport_zenoh import Delivery, ZenohOptions, ZenohTransport, free_loopback_endpoint

pytestmark = pytest.mark.timeout(240)

KEY = "dgaps/r/coord/in"
N = 6


def reason(receiver: Seal, data: bytes, key: str = KEY) -> str:
    try:
        receiver.open(data, key)
    except ProtocolError as exc:
        return exc.reason
    return "accepted"


def test_a_replayed_envelope_is_refused_and_reordering_within_the_window_is_not():
    sender, receiver = Seal("r", b"k" * 32, sender=3), Seal("r", b"k" * 32, sender=-1)
    sealed = [sender.seal(k.to_bytes(2, "big"), KEY) for k in range(WINDOW + 20)]
    assert [reason(receiver, sealed[k]) for k in (0, 3, 1, 2, 5, 4)] == ["accepted"] * 6  # reordered
    assert [reason(receiver, sealed[k]) for k in (0, 3, 4)] == ["replayed"] * 3
    assert reason(receiver, sealed[WINDOW + 10]) == "accepted"
    assert reason(receiver, sealed[11]) == "accepted"  # never seen, still inside the window
    assert reason(receiver, sealed[6]) == "replayed"  # never seen, but older than the window
    # Each sender has its own window.
    other = Seal("r", b"k" * 32, sender=4)
    assert reason(receiver, other.seal(b"x", KEY)) == "accepted"
    assert reason(receiver, sealed[WINDOW + 11]) == "accepted"


def test_a_restarted_process_supersedes_its_old_incarnation():
    old = Seal("r", b"k" * 32, sender=2, incarnation=1_000)
    receiver = Seal("r", b"k" * 32, sender=-1)
    early = [old.seal(bytes([k]), KEY) for k in range(50)]
    for data in early[:40]:
        assert reason(receiver, data) == "accepted"
    new = Seal("r", b"k" * 32, sender=2, incarnation=2_000)  # the same module, restarted: its numbers start again
    assert reason(receiver, new.seal(b"hello", KEY)) == "accepted"
    assert reason(receiver, new.seal(b"more", KEY)) == "accepted"
    assert reason(receiver, early[45]) == "old incarnation"  # never seen, but from the dead process
    assert reason(receiver, early[3]) == "old incarnation"
    assert Seal("r", b"k", sender=0).incarnation > 10**15  # by default: microseconds since the epoch


class Replayer:
    """A peer on the run's network that captures sealed envelopes and publishes them again on request."""

    def __init__(self, endpoint: str, limit: int = 3000):
        self.me = ZenohTransport(ZenohOptions(listen=(endpoint,)), "dgaps/**")
        self.captured: list[tuple[str, bytes, tuple]] = []
        self.sent: set[int] = set()  # hashes of what it published: its own puts come back to it
        self.limit = limit
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._listen, daemon=True)
        self.thread.start()

    def _listen(self) -> None:
        while not self.stop.is_set():
            event = self.me.recv(0.1)
            stamp = stamp_of(event.payload) if isinstance(event, Delivery) else None
            if stamp is not None and len(self.captured) < self.limit and hash(event.payload) not in self.sent:
                with self.lock:
                    self.captured.append((event.key, event.payload, stamp))

    def incarnations(self, sender: int) -> dict[int, int]:
        """incarnation -> messages captured of it, of sender."""
        with self.lock:
            return Counter(s[1] for _, _, s in self.captured if s[0] == sender)

    def replay(self, keep=lambda stamp: True) -> int:
        with self.lock:
            chosen = [(k, d) for k, d, s in self.captured if keep(s)]
        for key, data in chosen:
            self.sent.add(hash(data))
            self.me.send(key, data)
        return len(chosen)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        self.me.close()


def _replay_while_running(peer: Replayer, stop: threading.Event, choose, done: list) -> None:
    """Replay what choose() picks of what was captured so far, again and again, until the run ends."""
    while not stop.wait(0.05):
        keep = choose()
        if keep is not None:
            done.append(peer.replay(keep))


@pytest.mark.slow
def test_replayed_genuine_messages_change_nothing_and_are_counted(tmp_path, small, assert_gone):
    scenario = small(12, max_rounds=8)
    endpoint = free_loopback_endpoint()
    peer, stop, done = Replayer(endpoint), threading.Event(), []
    t = threading.Thread(target=_replay_while_running, args=(peer, stop, lambda: lambda s: True, done))
    t.start()
    try:
        result = launch_run(scenario, "agree-end", seed=4, run=0, out=tmp_path,
                            options=LaunchOptions(connect=(endpoint,), start_timeout=60.0))
    finally:
        stop.set()
        t.join(30)
        peer.close()
    assert sum(done) > 500
    # nothing learned from replays: dx, moves; theta exactly (rounds: a late round's end is real time's)
    assert_same_run(run_of_dir(tmp_path / "run-0"), run_local(scenario, "agree-end", seed=4), ignore=("rounds",))
    for who, reasons in result.timing["rejected"].items():
        assert reasons.get("replayed", 0) > 0, (who, reasons)
    assert_gone(result.pids, str(tmp_path))


@pytest.mark.slow
def test_after_a_restart_the_old_incarnations_messages_are_refused_and_the_new_one_rejoins(tmp_path, small, assert_gone):
    victim = 2
    scenario = small(30, max_rounds=8, events=[
        {"kind": "kill", "module": victim, "episode": 2, "step": 3, "duration": 2}])
    endpoint = free_loopback_endpoint()
    peer, stop, done = Replayer(endpoint), threading.Event(), []

    def old_incarnation():
        """Once the restarted process has said a few things (so the coordinator heard it): the killed one's messages."""
        seen = peer.incarnations(victim)
        if len(seen) < 2 or seen[max(seen)] < 5:
            return None
        return lambda stamp: stamp[0] == victim and stamp[1] == min(seen)

    t = threading.Thread(target=_replay_while_running, args=(peer, stop, old_incarnation, done))
    t.start()
    try:
        result = launch_run(scenario, "dgaps", seed=3, run=0, out=tmp_path,
                            options=LaunchOptions(connect=(endpoint,), checkpoint_every=1, reply_timeout=2.0,
                                                  start_timeout=60.0))
    finally:
        stop.set()
        t.join(30)
        peer.close()
    assert len(peer.incarnations(victim)) == 2 and sum(done) > 20
    rejoined = [ev for ev in result.faults["events"] if ev["event"] == "rejoined"]
    assert [(ev["module"], ev["episode"]) for ev in rejoined] == [(victim, 4)]
    assert result.faults["lost_at_end"] == []
    assert read_metrics(tmp_path / "run-0" / "metrics.csv")["episode"].tolist() == list(range(30))
    assert result.timing["rejected"]["coordinator"].get("old incarnation", 0) > 0
    assert_gone(result.pids, str(tmp_path))
