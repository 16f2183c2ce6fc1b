"""A zenoh router of the project's own: a session in router mode, for a host of a run over several hosts.

Core objects: ``Router`` (one router session: ``endpoints``, ``zid``,
``close``) and ``resolved_endpoint`` (an endpoint with port 0 given a port
that was free a moment ago, so that the router can say where it listens).

A router is what the hosts of a run meet through (docs/how-to/several-hosts.md): one
per host; the coordinator, the host agents and the module processes of a
host connect to their own host's router, and the routers connect to each
other. It is an ordinary zenoh session (``protocol.transport_zenoh.zenoh_config``
with the mode set to router), so no ``zenohd`` binary is needed; plugins
(REST, storages) are not available this way. Multicast scouting is always
off: a router meets only the endpoints it is given. Like the transport,
this file (with ``protocol.transport_zenoh``) is where zenoh is imported.
"""

import socket

import zenoh

from protocol.transport_zenoh import ZenohOptions, zenoh_config

def resolved_endpoint(endpoint: str) -> str:
    """endpoint itself, or for tcp/HOST:0 tcp/HOST:PORT with a port of HOST that was free a moment ago."""
    proto, _, address = endpoint.partition("/")
    host, sep, port = address.rpartition(":")
    if proto != "tcp" or not sep or port != "0":
        return endpoint
    family = socket.AF_INET6 if host.startswith("[") else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host.strip("[]"), 0))
        except OSError as exc:
            raise ValueError(f"cannot listen on {endpoint}: {exc.strerror}") from None
        return f"tcp/{host}:{s.getsockname()[1]}"


class Router:
    """One zenoh router session: listens on ``listen``, connects to ``connect`` (other hosts' routers)."""

    def __init__(self, listen: tuple[str, ...], connect: tuple[str, ...] = (),
                 config_file: str | None = None):
        self.endpoints = tuple(resolved_endpoint(e) for e in listen)
        """The endpoints it listens on (ports resolved)."""
        conf = zenoh_config(ZenohOptions(config_file=config_file, connect=tuple(connect), listen=self.endpoints))
        conf.insert_json5("mode", '"router"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        try:
            self._session = zenoh.open(conf)
        except zenoh.ZError as exc:
            raise ConnectionError(f"cannot open a zenoh router on {', '.join(self.endpoints)}: {exc}") from None
        self.zid = str(self._session.zid())
        """The router's zenoh id."""

    def routers(self) -> list[str]:
        """The zenoh ids of the other routers it has a session with now."""
        return sorted(str(z) for z in self._session.info.routers_zid())

    def close(self) -> None:
        self._session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
