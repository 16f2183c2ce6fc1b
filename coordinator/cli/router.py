"""``dgaps router``: a zenoh router for one host of a run over several hosts (docs/how-to/several-hosts.md).

Core objects: ``add_arguments`` and ``main``. It opens a
``protocol.router.Router``, prints ``listening ENDPOINT`` for every endpoint
and ``router ZID``, then ``routers Z1 Z2 ...`` whenever the set of other
routers it has a session with changes (how a script sees that the hosts
found each other), until SIGTERM or Ctrl-C: then it closes the session,
prints ``stopped`` and exits 0.
"""

import threading

from coordinator.errors import UserError

DEFAULT_LISTEN = "tcp/0.0.0.0:7447"
"""Where a router listens when told nothing: zenoh's own port, every interface (as zenohd)."""
WATCH_INTERVAL = 0.25
"""Seconds between looks at the routers it is connected to."""


def add_arguments(p) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on, e.g. tcp/198.18.0.1:7447 (port 0: a free one); "
                        f"repeatable (default: {DEFAULT_LISTEN})")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="another host's router to connect to (retried until it answers); repeatable")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="zenoh JSON5 config file to start from (mode and multicast scouting are overridden)")


def main(args) -> int:
    from protocol.router import Router  # zenoh: only when a router is started

    try:
        router = Router(tuple(args.listen or (DEFAULT_LISTEN,)), tuple(args.connect), args.zenoh_config)
    except (ValueError, ConnectionError) as exc:
        raise UserError(str(exc)) from None
    stop = threading.Event()
    try:
        for e in router.endpoints:
            print(f"listening {e}", flush=True)
        print(f"router {router.zid}", flush=True)
        seen: list[str] = []
        while not stop.wait(WATCH_INTERVAL):
            now = router.routers()
            if now != seen:
                print("routers " + " ".join(now), flush=True)
                seen = now
    except KeyboardInterrupt:  # Ctrl-C, or SIGTERM (coordinator.cli.main turns it into this)
        pass
    finally:
        router.close()
    print("stopped", flush=True)
    return 0

