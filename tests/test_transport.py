"""The zenoh adapter's receiving side, on real zenoh sessions over loopback.

``ZenohTransport.recv`` pulls the subscription in the caller's thread and
leans on an alarm thread for its timeouts, on a side queue for liveliness
changes and ``post``: these tests hold it to what the runtime's loops rely
on (timeouts that end, wakes that end a wait, order kept, nothing after
close), and a MessageTransport to the check at the boundary (a body naming
another sender than its envelope: refused and counted).
"""

import threading
import time
from types import SimpleNamespace

import pytest

from protocol import messages as m
from protocol import wire_count
from protocol.envelope import HEADER, Seal
from protocol.transport_zenoh import (
    MAX_PUBLISHERS, Delivery, Inbound, MessageTransport, Presence, TransportClosed, Wakeup, ZenohOptions,
    ZenohTransport, free_loopback_endpoint, wake_key)


@pytest.fixture
def keys(run_id):
    """The coordinator's inbox, the module tokens it watches, module 0's subscription, token and control key."""
    run = f"dgaps/{run_id}"
    return SimpleNamespace(inbox=f"{run}/coord/in", tokens=f"{run}/live/mod/*", module=f"{run}/mod/**/0/**",
                           token=f"{run}/live/mod/0", ctl=f"{run}/mod/0/ctl")


@pytest.fixture
def pair(keys):
    """A receiver listening on a free loopback port (watching module tokens) and a sender connected to it."""
    endpoint = free_loopback_endpoint()
    with ZenohTransport(ZenohOptions(listen=(endpoint,)), keys.inbox, watch=keys.tokens) as receiver:
        with ZenohTransport(ZenohOptions(connect=(endpoint,)), keys.module, token=keys.token) as sender:
            assert sender.wait_matching(keys.inbox, 10.0)
            yield receiver, sender


def test_wake_key_is_a_key_of_the_subscription():
    assert wake_key("dgaps/r/mod/**/3/**") == "dgaps/r/mod/wake/3/wake"
    assert wake_key("dgaps/r/coord/in") == "dgaps/r/coord/in"


@pytest.mark.slow
def test_recv_times_out_then_delivers_in_order_and_skips_empty_payloads(pair, keys):
    receiver, sender = pair
    got = [e for e in iter(lambda: receiver.recv(0.5), None) if not isinstance(e, Presence)]
    assert got == []  # only the sender's token appeared
    t = time.monotonic()
    assert receiver.recv(0.2) is None
    assert 0.19 <= time.monotonic() - t < 2.0
    sender.send(keys.inbox, b"")  # an empty payload is a wake, never a message
    for k in range(50):
        sender.send(keys.inbox, b"m%d" % k)
    events = []
    while len(events) < 50:
        event = receiver.recv(5.0)
        assert event is not None, f"only {len(events)} of 50 messages arrived"
        events.append(event)
    assert events == [Delivery(keys.inbox, b"m%d" % k) for k in range(50)]
    assert receiver.recv(0.05) is None


@pytest.mark.slow
def test_keys_past_the_declared_publishers_go_through_the_session_in_order(pair, keys, run_id):
    """A module's exchange keys name its neighbours of the moment: a long run meets ever more of them, and
    the publishers declared for them stop at MAX_PUBLISHERS while every message still arrives, in order."""
    _, sender = pair
    receiver = sender  # the module's subscription takes every key naming module 0
    while receiver.recv(0.3) is not None:
        pass  # tokens
    sent = []
    for k in range(MAX_PUBLISHERS + 40):
        key = f"dgaps/{run_id}/mod/0/{k + 1}/x"
        sender.send(key, b"m%d" % k)
        sent.append(Delivery(key, b"m%d" % k))
    got = []
    while len(got) < len(sent):
        event = receiver.recv(5.0)
        assert event is not None, f"only {len(got)} of {len(sent)} messages arrived"
        if isinstance(event, Delivery):
            got.append(event)
    assert got == sent
    assert len(sender._publishers) <= MAX_PUBLISHERS + 1  # the inbox's, declared to match whatever the count


@pytest.mark.slow
def test_post_from_another_thread_ends_a_wait_without_timeout(pair):
    receiver, _ = pair
    while receiver.recv(0.3) is not None:
        pass  # the sender's token
    threading.Timer(0.2, receiver.post, args=("continued",)).start()
    t = time.monotonic()
    assert receiver.recv(None) == Wakeup("continued")
    assert time.monotonic() - t < 5.0


@pytest.mark.slow
def test_a_token_that_goes_is_seen_while_waiting(keys):
    endpoint = free_loopback_endpoint()
    with ZenohTransport(ZenohOptions(listen=(endpoint,)), keys.inbox, watch=keys.tokens) as receiver:
        sender = ZenohTransport(ZenohOptions(connect=(endpoint,)), keys.module, token=keys.token)
        try:
            assert receiver.recv(10.0) == Presence(keys.token, True)
        finally:
            sender.close()
        assert receiver.recv(10.0) == Presence(keys.token, False)


@pytest.mark.slow
def test_recv_after_close_says_closed_every_time(keys):
    t = ZenohTransport(ZenohOptions(listen=(free_loopback_endpoint(),)), keys.inbox)
    t.close()
    for _ in range(2):
        with pytest.raises(TransportClosed):
            t.recv(0.1)


@pytest.mark.slow
def test_a_reopened_session_hears_and_is_heard_again_and_sees_the_tokens_that_are_there(pair, keys):
    receiver, sender = pair
    assert receiver.recv(10.0) == Presence(keys.token, True)
    receiver.reopen()
    seen = [receiver.recv(10.0)]  # the old watch may say the token went as its session closed
    while seen[-1] != Presence(keys.token, True):
        assert seen[-1] == Presence(keys.token, False), seen
        seen.append(receiver.recv(10.0))
    assert sender.wait_matching(keys.inbox, 10.0)
    sender.send(keys.inbox, b"after")
    assert receiver.recv(10.0) == Delivery(keys.inbox, b"after")
    receiver.send(keys.ctl, b"back")
    assert sender.recv(10.0) == Delivery(keys.ctl, b"back")


@pytest.mark.slow
def test_a_forged_body_sender_is_refused_and_counted(keys, run_id):
    """A process of the run (it holds the key) whose body names another sender: refused, counted, never returned."""
    endpoint = free_loopback_endpoint()
    key = b"k" * 32
    with MessageTransport(ZenohOptions(listen=(endpoint,)), keys.inbox,
                          seal=Seal(run_id, key, sender=m.COORDINATOR_ID)) as coordinator:
        with ZenohTransport(ZenohOptions(connect=(endpoint,)), keys.module) as module_0:
            assert module_0.wait_matching(keys.inbox, 10.0)
            seal = Seal(run_id, key, sender=0)
            forged = m.Act(episode=0, step=0, module=3, action=1)  # module 0 answering for module 3
            module_0.send(keys.inbox, seal.seal(m.encode(forged), keys.inbox))
            honest = m.Act(episode=0, step=0, module=0, action=1)
            module_0.send(keys.inbox, seal.seal(m.encode(honest), keys.inbox))
            assert coordinator.recv(10.0) == Inbound(keys.inbox, honest)  # the forged one was dropped before it
    assert coordinator.rejected == {"sender mismatch": 1}
    rows = {(d, k): (n, p, s) for d, _, k, n, p, s in coordinator.wire.rows()}
    sealed = HEADER + len(m.encode(forged))
    assert rows == {("received", wire_count.REJECTED): (1, 0, sealed), ("received", "act"): (1, sealed - HEADER, sealed)}
