"""The zenoh adapter's receiving side, on real zenoh sessions over loopback.

``ZenohTransport.recv`` pulls the subscription in the caller's thread and
leans on an alarm thread for its timeouts, on a side queue for liveliness
changes and ``post``: these tests hold it to what the runtime's loops rely
on (timeouts that end, wakes that end a wait, order kept, nothing after
close).
"""

import threading
import time

import pytest

from protocol.transport_zenoh import (
    Delivery, Presence, TransportClosed, Wakeup, ZenohOptions, ZenohTransport, free_loopback_endpoint, wake_key)

INBOX = "dgaps/t1/coord/in"
TOKENS = "dgaps/t1/live/mod/*"


@pytest.fixture
def pair():
    """A receiver listening on a free loopback port (watching module tokens) and a sender connected to it."""
    endpoint = free_loopback_endpoint()
    with ZenohTransport(ZenohOptions(listen=(endpoint,)), INBOX, watch=TOKENS) as receiver:
        with ZenohTransport(ZenohOptions(connect=(endpoint,)), "dgaps/t1/mod/**/0/**",
                            token="dgaps/t1/live/mod/0") as sender:
            assert sender.wait_matching(INBOX, 10.0)
            yield receiver, sender


def test_wake_key_is_a_key_of_the_subscription():
    assert wake_key("dgaps/r/mod/**/3/**") == "dgaps/r/mod/wake/3/wake"
    assert wake_key("dgaps/r/coord/in") == "dgaps/r/coord/in"


@pytest.mark.slow
def test_recv_times_out_then_delivers_in_order_and_skips_empty_payloads(pair):
    receiver, sender = pair
    got = [e for e in iter(lambda: receiver.recv(0.5), None) if not isinstance(e, Presence)]
    assert got == []  # only the sender's token appeared
    t = time.monotonic()
    assert receiver.recv(0.2) is None
    assert 0.19 <= time.monotonic() - t < 2.0
    sender.send(INBOX, b"")  # an empty payload is a wake, never a message
    for k in range(50):
        sender.send(INBOX, b"m%d" % k)
    events = []
    while len(events) < 50:
        event = receiver.recv(5.0)
        assert event is not None, f"only {len(events)} of 50 messages arrived"
        events.append(event)
    assert events == [Delivery(INBOX, b"m%d" % k) for k in range(50)]
    assert receiver.recv(0.05) is None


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
def test_a_token_that_goes_is_seen_while_waiting():
    endpoint = free_loopback_endpoint()
    with ZenohTransport(ZenohOptions(listen=(endpoint,)), INBOX, watch=TOKENS) as receiver:
        sender = ZenohTransport(ZenohOptions(connect=(endpoint,)), "dgaps/t1/mod/**/0/**", token="dgaps/t1/live/mod/0")
        try:
            assert receiver.recv(10.0) == Presence("dgaps/t1/live/mod/0", True)
        finally:
            sender.close()
        assert receiver.recv(10.0) == Presence("dgaps/t1/live/mod/0", False)


@pytest.mark.slow
def test_recv_after_close_says_closed_every_time():
    t = ZenohTransport(ZenohOptions(listen=(free_loopback_endpoint(),)), INBOX)
    t.close()
    for _ in range(2):
        with pytest.raises(TransportClosed):
            t.recv(0.1)


@pytest.mark.slow
def test_a_reopened_session_hears_and_is_heard_again_and_sees_the_tokens_that_are_there(pair):
    receiver, sender = pair
    assert receiver.recv(10.0) == Presence("dgaps/t1/live/mod/0", True)
    receiver.reopen()
    seen = [receiver.recv(10.0)]  # the old watch may say the token went as its session closed
    while seen[-1] != Presence("dgaps/t1/live/mod/0", True):
        assert seen[-1] == Presence("dgaps/t1/live/mod/0", False), seen
        seen.append(receiver.recv(10.0))
    assert sender.wait_matching(INBOX, 10.0)
    sender.send(INBOX, b"after")
    assert receiver.recv(10.0) == Delivery(INBOX, b"after")
    receiver.send("dgaps/t1/mod/0/ctl", b"back")
    assert sender.recv(10.0) == Delivery("dgaps/t1/mod/0/ctl", b"back")
