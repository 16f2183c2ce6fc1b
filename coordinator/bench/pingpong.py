"""One side of the adapter's round trip through ``protocol.transport_zenoh``, run as a process of its own.

Core object: ``pingpong``; run it as ``python -m coordinator.bench.pingpong
ping|pong ENDPOINT COUNT [router]``. ``ping`` listens at ENDPOINT (or, with
``router``, both sides connect to a router there, as ``dgaps bench hosts``
measures a host link), times COUNT round trips of a 64-byte payload after
100 untimed ones and prints their median and p99 in microseconds; ``pong``
echoes until ``ping`` says stop.
"""

import sys
import time

PING_KEY = "dgaps/bench/{role}"
PAYLOAD = bytes(64)
WARMUP = 100
"""Untimed round trips before the timed ones."""
WAIT_S = 30.0
"""Seconds each side waits for the other before it gives up (exit status 1)."""
PING_TIMEOUT = 120.0
"""Seconds a benchmark waits for the ping side's result (the whole ping-pong)."""


def pingpong(role: str, endpoint: str, count: int, through_router: bool = False) -> int:
    """One side: 'ping' listens (or, through_router, both connect to a router at endpoint), times count round
    trips and prints median and p99 (us)."""
    from protocol.transport_zenoh import Delivery, ZenohOptions, ZenohTransport

    me, other = ("ping", "pong") if role == "ping" else ("pong", "ping")
    listening = role == "ping" and not through_router
    options = ZenohOptions(listen=(endpoint,)) if listening else ZenohOptions(connect=(endpoint,))
    t = ZenohTransport(options, PING_KEY.format(role=me))
    key = PING_KEY.format(role=other)
    try:
        if role == "pong":
            while True:
                event = t.recv(WAIT_S)
                if event is None:
                    return 1
                if isinstance(event, Delivery):
                    if event.payload == b"stop":
                        return 0
                    t.send(key, event.payload)
        # Wait for the other side: ask until it answers.
        deadline = time.monotonic() + WAIT_S
        while not isinstance(t.recv(0.05), Delivery):
            if time.monotonic() > deadline:
                return 1
            t.send(key, PAYLOAD)
        while t.recv(0.2) is not None:
            pass
        times = []
        for _ in range(count + WARMUP):
            t0 = time.perf_counter()
            t.send(key, PAYLOAD)
            while not isinstance(t.recv(5.0), Delivery):
                pass
            times.append(time.perf_counter() - t0)
        t.send(key, b"stop")
        times = sorted(times[WARMUP:])
        print(f"{times[len(times) // 2] * 1e6:.1f} {times[int(len(times) * 0.99)] * 1e6:.1f}", flush=True)
        return 0
    finally:
        t.close()


def command(role: str, endpoint: str, count: int, through_router: bool = False) -> list[str]:
    """The command line that runs one side in a process of its own."""
    return [sys.executable, "-m", "coordinator.bench.pingpong", role, endpoint, str(count),
            *(["router"] if through_router else [])]


if __name__ == "__main__":
    sys.exit(pingpong(sys.argv[1], sys.argv[2], int(sys.argv[3]), through_router=sys.argv[4:] == ["router"]))
