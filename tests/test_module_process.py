"""The module process's parts, driven one at a time over a transport that records what it is given (no zenoh)."""

from collections import Counter, deque
from pathlib import Path

import pytest

from module_node import checkpoint
from module_node.config import ModuleConfig, ModuleSettings
from module_node.node import Outgoing
from module_node.process import ModuleFailed, ModuleProcess, load_module
from protocol import messages as m
from protocol.keys import Keys, new_run_id
from protocol.transport_zenoh import Inbound, Presence, ZenohOptions
from protocol.wire_count import WireCount
from scenarios.loader import Agreement


class Transport:
    """What ModuleProcess uses of a MessageTransport: sends kept in order (as the receiver decodes them), events
    handed out from a queue."""

    lease = 10.0

    def __init__(self, impairment=None):
        self.impairment = impairment
        self.rejected: Counter[str] = Counter()
        self.wire = WireCount()
        self.sent: list[tuple[str, m.Message, bool]] = []
        self.events: deque = deque()
        self.closed = False
        self.reopened = 0

    def send(self, key: str, msg: m.Message, *, impaired: bool = False) -> None:
        self.sent.append((key, m.decode(m.encode(msg)), impaired))

    def recv(self, timeout):
        return self.events.popleft() if self.events else None

    def wait_matching(self, key: str, timeout: float) -> bool:
        return True

    def alive(self, key: str, timeout: float) -> bool:
        return False

    def reopen(self) -> None:
        self.reopened += 1

    def close(self) -> None:
        self.closed = True


class Launcher:
    def gone(self) -> bool:
        return False


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def process(tmp_path: Path, condition="dgaps", impairment=None, **settings):
    cfg = ModuleConfig(settings=ModuleSettings(seed=5, condition=condition, **settings), run_id=new_run_id(),
                       module=1, run_dir=tmp_path, zenoh=ZenohOptions())
    clock = Clock()
    proc = ModuleProcess(cfg, load_module(cfg), Transport(impairment), started=clock.now, launcher=Launcher(),
                         clock=clock)
    return proc, clock


def deliver(proc: ModuleProcess, *messages: m.Message) -> None:
    for msg in messages:
        proc.deliver(Inbound(proc.keys.module_subscription(1), m.decode(m.encode(msg))))


def one_episode(proc: ModuleProcess, episode: int = 0) -> None:
    deliver(proc, m.EpisodeStart(episode=episode, alpha=0.1, beta=1.0, steps=2),
            m.ObserveAll(episode=episode, step=0, observations=[0, 9]),
            m.ObserveAll(episode=episode, step=1, observations=[0, 9]),
            m.EpisodeEnd(episode=episode, module=1, reward=2.0, mean_reward=0.5))


def test_until_the_coordinator_answers_a_module_says_hello_every_interval_and_gives_up_at_the_start_timeout(tmp_path):
    proc, clock = process(tmp_path, hello_interval=0.5, start_timeout=3.0)
    proc.join()
    assert [msg for _, msg, _ in proc.transport.sent] == [m.Hello(module=1, pid=proc.hello_message().message.pid,
                                                                  episodes_done=0)]
    assert proc.hello_or_idle(clock.now + 0.2) == pytest.approx(0.3)  # not due: wait for it
    assert proc.hello_or_idle(clock.now + 0.5) == pytest.approx(0.5) and len(proc.transport.sent) == 2
    proc.check_alive(clock.now + 2.9)
    with pytest.raises(ModuleFailed, match="no answer from the coordinator in 3 s"):
        proc.check_alive(clock.now + 3.1)


def test_a_registered_module_waits_for_the_coordinator_up_to_the_idle_timeout(tmp_path):
    proc, clock = process(tmp_path, idle_timeout=30.0)
    proc.join()
    deliver(proc, m.Neighbours(episode=0, module=1, neighbours=[0, 2], round=0))
    assert proc.node.registered
    assert proc.hello_or_idle(clock.now + 10.0) == pytest.approx(20.0)
    with pytest.raises(ModuleFailed, match="nothing from the coordinator for 30 s"):
        proc.hello_or_idle(clock.now + 30.5)


def test_bad_messages_are_counted_by_reason_and_change_nothing(tmp_path):
    proc, _ = process(tmp_path)
    proc.transport.rejected["malformed message"] += 1  # refused by the transport: never delivered
    deliver(proc, m.UpdateDone(episode=0, module=3), m.EpisodeEnd(episode=4, module=1, reward=1.0, mean_reward=1.0))
    assert proc.rejected == Counter({"unexpected": 1, "early": 1})
    assert proc.transport.sent == [] and proc.node.episodes_done == 0
    assert proc.counters()["rejected"] == {"early": 1, "malformed message": 1, "unexpected": 1}


def test_an_episode_whose_count_is_due_is_on_disk_before_its_update_done_goes_out(tmp_path):
    proc, _ = process(tmp_path, checkpoint_every=2)
    on_disk = []
    record = proc.transport.send

    def send(key, msg, *, impaired=False):
        if isinstance(msg, m.UpdateDone):
            ckpt = checkpoint.load(tmp_path, 1)
            on_disk.append(None if ckpt is None else ckpt.episodes_done)
        record(key, msg, impaired=impaired)

    proc.transport.send = send
    for episode in range(3):
        one_episode(proc, episode)
    assert on_disk == [None, 2, 2]  # saved at 2 (a multiple of checkpoint_every) before its UpdateDone
    assert proc.saved_at == 2
    assert proc.fail(ModuleFailed("the launcher went away")) == 1
    assert checkpoint.load(tmp_path, 1).episodes_done == 3  # what it learned since the last checkpoint is kept


def test_after_a_shutdown_theta_is_saved_and_the_module_says_bye(tmp_path):
    proc, _ = process(tmp_path)
    one_episode(proc)
    deliver(proc, m.Shutdown(reason="over"))
    assert proc.node.stopped == "over"
    assert proc.finish() == 0
    key, bye, _ = proc.transport.sent[-1]
    assert key == proc.keys.coordinator_inbox
    assert bye == m.Bye(module=1, reason="theta saved after 1 episodes")
    assert checkpoint.load(tmp_path, 1).episodes_done == 1
    proc.close()
    assert proc.transport.closed and (tmp_path / "wire").is_dir()


class Active:
    """An impairment that is on (the transport keeps only an active one)."""

    dropped = duplicated = reordered = 0


@pytest.mark.parametrize("impaired", [False, True])
def test_one_message_to_several_neighbours_is_one_put_unless_the_links_are_impaired(tmp_path, impaired):
    proc, _ = process(tmp_path, impairment=Active() if impaired else None)
    share = m.RewardShare(episode=0, round=0, sender=1, value=0.5)
    done = m.RoundDone(episode=0, round=0, module=1, converged=False, value=0.5)
    other = m.RewardShare(episode=0, round=1, sender=1, value=0.25)
    proc.send([Outgoing(0, share), Outgoing(2, share), Outgoing(-1, done), Outgoing(2, other)])
    keys = Keys(proc.cfg.run_id)
    shares = [(keys.module_exchange(0), share, True), (keys.module_exchange(2), share, True)] if impaired else [
        (keys.module_exchange(0, 2), share, True)]
    assert proc.transport.sent == [*shares, (keys.coordinator_inbox, done, False),
                                   (keys.module_exchange(2), other, True)]


def test_when_the_coordinators_token_goes_and_comes_back_the_module_says_hello_again(tmp_path):
    proc, clock = process(tmp_path, return_timeout=10.0)
    proc.join()
    deliver(proc, m.Neighbours(episode=0, module=1, neighbours=[0], round=0))
    sent = len(proc.transport.sent)
    proc.presence(Presence(proc.keys.module_token(0), alive=False))  # another module's token: nothing
    assert proc.rejoin.gone_at is None
    proc.presence(Presence(proc.keys.coordinator_token, alive=False))
    assert proc.rejoin.gone_at == clock.now and not proc.rejoin.quiet
    clock.now += 4.0
    proc.presence(Presence(proc.keys.coordinator_token, alive=True))
    assert proc.rejoin.gone_at is None and proc.last_heard == clock.now
    assert [msg.kind for _, msg, _ in proc.transport.sent[sent:]] == ["hello"]


def test_a_module_asks_for_the_coordinators_token_opens_a_new_session_and_gives_up_when_it_stays_away(tmp_path):
    proc, clock = process(tmp_path, return_timeout=10.0)
    proc.join()
    proc.presence(Presence(proc.keys.coordinator_token, alive=False))
    proc.follow_rejoin(clock.now + 9.0)  # asked, not found for longer than REOPEN_AFTER: a new session
    assert proc.transport.reopened == 1
    with pytest.raises(ModuleFailed, match="its token did not come back in 10 s"):
        proc.follow_rejoin(clock.now + 10.5)


def test_a_module_starts_from_its_checkpoint_with_its_counters(tmp_path):
    proc, _ = process(tmp_path, checkpoint_every=1)
    one_episode(proc)
    proc.refuse("stale", "k", ValueError("old"))
    proc.save()
    cfg = ModuleConfig(settings=proc.settings, run_id=proc.cfg.run_id, module=1, run_dir=tmp_path,
                       zenoh=ZenohOptions(), from_checkpoint=-1)
    again = load_module(cfg)
    assert again.node.episodes_done == 1 and again.node.learned == [[0, 0]]
    assert again.counted["rejected"] == {"stale": 1}
    assert again.origin["episodes_done"] == 1
    missing = ModuleConfig(settings=proc.settings, run_id=proc.cfg.run_id, module=1, run_dir=tmp_path,
                           zenoh=ZenohOptions(), from_checkpoint=7)
    with pytest.raises(ModuleFailed, match="no checkpoint of module 1 covering 7 episodes"):
        load_module(missing)


def test_the_settings_gossip_interval_is_the_gossip_cores(tmp_path):
    proc, _ = process(tmp_path, condition="gossip", agreement=Agreement(gossip_rounds=3), gossip_interval=0.25)
    assert proc.node.core.interval == 0.25
