"""The hosts file of a run over several hosts: which modules run where, and where the coordinator meets them.

Core objects: ``HostsPlan`` (the validated file: ``connect``, ``hosts``,
``host_of``, ``check``), ``Host`` (one host agent's name and modules),
``load_hosts`` (TOML file -> HostsPlan, ValueError with one line naming the
key at fault) and ``parse_ids`` (``"0-2,5"`` -> (0, 1, 2, 5), also what
``dgaps host --modules`` takes).

Format (docs/how-to/several-hosts.md)::

    [coordinator]
    connect = ["tcp/127.0.0.1:7447"]   # the router on the coordinator's host

    [[hosts]]
    name = "b"                         # dgaps host --name b ...
    modules = "0-2"                    # or a list: [0, 1, 2]

Modules on no ``[[hosts]]`` entry run on the coordinator's host, started by
``dgaps run`` itself as in a run on one machine, connected to the same
router as the coordinator.
"""

import tomllib
from dataclasses import dataclass
from pathlib import Path

from protocol.messages import HOST_NAME, MAX_MODULES


@dataclass(frozen=True, slots=True)
class Host:
    """One host agent of the run."""

    name: str
    """Its name (``dgaps host --name``): lower-case letters, digits, - and _."""
    modules: tuple[int, ...]
    """The modules it starts, watches and stops."""


@dataclass(frozen=True, slots=True)
class HostsPlan:
    """Which modules run where, and how the coordinator joins the hosts' network."""

    connect: tuple[str, ...]
    """zenoh endpoints the coordinator, the launcher and the coordinator host's own modules connect to."""
    hosts: tuple[Host, ...]
    """The host agents, each with its modules."""

    def host_of(self, module: int) -> str | None:
        """The name of the host that runs module, or None: the coordinator's host."""
        for h in self.hosts:
            if module in h.modules:
                return h.name
        return None

    def check(self, modules: int) -> None:
        """ValueError unless every module named exists in a robot of `modules`."""
        for h in self.hosts:
            bad = [i for i in h.modules if i >= modules]
            if bad:
                raise ValueError(f"hosts file: host {h.name!r} has module {bad[0]}, the robot has modules "
                                 f"0..{modules - 1}")


def parse_ids(text: str) -> tuple[int, ...]:
    """Module ids from '0-2,5' (ranges inclusive), in the order given; ValueError naming the bad part."""
    out: list[int] = []
    for part in str(text).split(","):
        lo, sep, hi = part.strip().partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise ValueError(f"module ids {text!r}: {part.strip()!r} is not N or N-M")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a or b >= MAX_MODULES:
            raise ValueError(f"module ids {text!r}: {part.strip()!r} is not an increasing range below {MAX_MODULES}")
        out.extend(range(a, b + 1))
    if len(set(out)) != len(out):
        raise ValueError(f"module ids {text!r} name a module twice")
    return tuple(out)


def _ids(value, where: str) -> tuple[int, ...]:
    if isinstance(value, str):
        try:
            return parse_ids(value)
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
    if (not isinstance(value, list) or not value
            or not all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < MAX_MODULES for i in value)):
        raise ValueError(f"{where}: expected a list of module ids or a text like \"0-2,5\"")
    if len(set(value)) != len(value):
        raise ValueError(f"{where}: names a module twice")
    return tuple(value)


def _endpoints(value, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(e, str) and "/" in e for e in value):
        raise ValueError(f"{where}: expected zenoh endpoints like \"tcp/127.0.0.1:7447\"")
    return tuple(value)


def load_hosts(path: Path) -> HostsPlan:
    """The hosts file at path, validated; ValueError with one line naming the file and the key at fault."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ValueError(f"hosts file {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"hosts file {path}: not TOML: {exc}") from None
    where = f"hosts file {path}"
    extra = sorted(set(data) - {"coordinator", "hosts"})
    if extra:
        raise ValueError(f"{where}: unknown key {extra[0]!r} (expected [coordinator] and [[hosts]])")
    coord = data.get("coordinator")
    if not isinstance(coord, dict) or "connect" not in coord:
        raise ValueError(f"{where}: [coordinator] with connect = [ENDPOINT, ...] is required")
    if set(coord) != {"connect"}:
        raise ValueError(f"{where}: coordinator.{sorted(set(coord) - {'connect'})[0]}: unknown key")
    connect = _endpoints(coord["connect"], f"{where}: coordinator.connect")
    entries = data.get("hosts")
    if not isinstance(entries, list) or not entries:
        raise ValueError(f"{where}: at least one [[hosts]] entry (name, modules) is required")
    hosts, seen = [], {}
    for k, entry in enumerate(entries):
        at = f"{where}: hosts[{k}]"
        if not isinstance(entry, dict) or set(entry) != {"name", "modules"}:
            raise ValueError(f"{at}: expected exactly the keys name and modules")
        name = entry["name"]
        if not isinstance(name, str) or not HOST_NAME.fullmatch(name):
            raise ValueError(f"{at}.name: {name!r} must be 1-32 of [0-9a-z_-], starting with a letter or digit")
        if any(h.name == name for h in hosts):
            raise ValueError(f"{at}.name: host {name!r} is named twice")
        modules = _ids(entry["modules"], f"{at}.modules")
        for i in modules:
            if i in seen:
                raise ValueError(f"{at}.modules: module {i} is on host {seen[i]!r} already")
            seen[i] = name
        hosts.append(Host(name, modules))
    return HostsPlan(connect=connect, hosts=tuple(hosts))
