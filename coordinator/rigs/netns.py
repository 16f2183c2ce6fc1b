"""Hosts on one machine: Linux network namespaces on a bridge, for tests and benchmarks of runs over several hosts.

Core objects: ``Testbed`` (a context manager: ``start`` a process on a host,
``cut`` / ``heal`` a host's link to the bridge, with a ``LinkShape`` every
host link rate-limited and lossy both ways (``coordinator.rigs.link_shaping``),
``counters`` what a link carried and dropped, ``unshape`` removes every qdisc
and filter, ``close`` removes them and every namespace, link and process it
made), ``NetHost`` (one namespace: its name,
address and link), ``Lines`` (a process's stdout, line by line, with waits)
and ``unavailable`` (why a testbed cannot be made here, or None).

Layout: the first host's namespace holds the bridge (with the host's own
address on it); every other host is a namespace joined to the bridge by a
veth pair whose bridge end lives in the first namespace. Nothing is created
in the machine's own namespace, so deleting the namespaces deletes every
link, and the testbed cannot touch the machine's real interfaces or routes.
Addresses come from 198.18.0.0/15 (set aside for benchmark networks, RFC
2544), a random /24 per testbed; namespace and link names carry a random
suffix, so two testbeds at once do not collide. Needs root (``ip netns``).
"""

import os
import secrets
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import dataclass

from coordinator.rigs.link_shaping import Counters, LinkShape, clear_commands, in_namespace, read_counters, shape_commands
from protocol.constants import STOP_TIMEOUT

BRIDGE = "br0"


def unavailable() -> str | None:
    """Why network namespaces cannot be made here (not root, no ip command), or None."""
    if os.geteuid() != 0:
        return "creating network namespaces needs root (ip netns add); run as root to test several hosts"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    return None


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {done.stderr.strip()}")


@dataclass(frozen=True, slots=True)
class NetHost:
    """One host of the testbed: a network namespace."""

    label: str
    """Its short name (e.g. 'a')."""
    netns: str
    """The namespace's name."""
    address: str
    """Its IPv4 address on the bridge."""
    link: str
    """The bridge end of its veth pair, in the first host's namespace ('' for the first host)."""


class Lines:
    """The stdout of a process, line by line, read by a thread of its own."""

    def __init__(self, stream):
        self.seen: list[str] = []
        """Every line so far."""
        self.ended = False
        self._changed = threading.Condition()
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream) -> None:
        try:
            for line in stream:
                with self._changed:
                    self.seen.append(line.rstrip("\n"))
                    self._changed.notify_all()
        except (OSError, ValueError):
            pass  # closed under us
        with self._changed:
            self.ended = True
            self._changed.notify_all()

    def wait_for(self, predicate, timeout: float) -> str:
        """The first line for which predicate holds (seen before or coming); TimeoutError after timeout."""
        deadline = time.monotonic() + timeout
        with self._changed:
            k = 0
            while True:
                for line in self.seen[k:]:
                    if predicate(line):
                        return line
                k = len(self.seen)
                remaining = deadline - time.monotonic()
                if self.ended or remaining <= 0:
                    why = "the stream ended" if self.ended else f"none in {timeout:g} s"
                    raise TimeoutError(f"no such line: {why}; last lines: {self.seen[-5:]}")
                self._changed.wait(remaining)


class Testbed:
    """Hosts ``labels`` (the first holds the bridge) as network namespaces on one bridge.

    shape: every host link (each veth pair, both of its ends) rate-limited and lossy; None: as fast as the kernel."""

    def __init__(self, labels=("a", "b", "c"), shape: LinkShape | None = None):
        self.shape = shape
        self._shaped: list[tuple[str, str]] = []
        """(namespace, device) of every shaped device, until unshaped."""
        self.suffix = secrets.token_hex(3)
        net = secrets.randbelow(512)
        prefix = f"198.{18 + net // 256}.{net % 256}"
        self.hosts = {
            label: NetHost(label=label, netns=f"dgaps-{self.suffix}-{label}", address=f"{prefix}.{k + 1}",
                           link="" if k == 0 else f"dg{self.suffix}{label}")
            for k, label in enumerate(labels)
        }
        self.procs: list[subprocess.Popen] = []
        self._made: list[str] = []

    @property
    def first(self) -> NetHost:
        return next(iter(self.hosts.values()))

    def __enter__(self):
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc):
        self.close()

    def _build(self) -> None:
        a = self.first
        for h in self.hosts.values():
            _ip("netns", "add", h.netns)
            self._made.append(h.netns)
            _ip("-n", h.netns, "link", "set", "lo", "up")
        _ip("-n", a.netns, "link", "add", BRIDGE, "type", "bridge")
        _ip("-n", a.netns, "addr", "add", f"{a.address}/24", "dev", BRIDGE)
        _ip("-n", a.netns, "link", "set", BRIDGE, "up")
        for h in list(self.hosts.values())[1:]:
            _ip("link", "add", h.link, "netns", a.netns, "type", "veth", "peer", "name", "eth0", "netns", h.netns)
            if self.shape is not None:  # before the bridge takes the port in, so it sees the port's one-segment GSO
                for ns, dev in ((a.netns, h.link), (h.netns, "eth0")):
                    self._shaped.append((ns, dev))
                    for argv in shape_commands(dev, self.shape):
                        _ip("netns", "exec", ns, *argv)
            _ip("-n", a.netns, "link", "set", h.link, "master", BRIDGE, "up")
            _ip("-n", h.netns, "addr", "add", f"{h.address}/24", "dev", "eth0")
            _ip("-n", h.netns, "link", "set", "eth0", "up")

    def start(self, label: str, argv: list[str], env: dict | None = None, log=subprocess.DEVNULL) -> subprocess.Popen:
        """Start argv on host label (stdout a text pipe, stderr to log); stopped by close()."""
        proc = subprocess.Popen(["ip", "netns", "exec", self.hosts[label].netns, *argv], stdin=subprocess.DEVNULL,
                                stdout=subprocess.PIPE, stderr=log, text=True, env=env, start_new_session=True)
        self.procs.append(proc)
        return proc

    def cut(self, label: str) -> None:
        """Take host label off the bridge (its link down), as a pulled cable."""
        _ip("-n", self.first.netns, "link", "set", self.hosts[label].link, "down")

    def heal(self, label: str) -> None:
        """Put host label back on the bridge."""
        _ip("-n", self.first.netns, "link", "set", self.hosts[label].link, "up")

    def counters(self, label: str) -> tuple[Counters, Counters]:
        """Host label's shaped link, so far: (host to bridge, bridge to host)."""
        h = self.hosts[label]
        return (read_counters(in_namespace(h.netns), "eth0"), read_counters(in_namespace(self.first.netns), h.link))

    def qdiscs(self) -> list[str]:
        """Every qdisc of every host's devices other than the kernel's own (noqueue), as 'namespace: tc line'."""
        found = []
        for h in self.hosts.values():
            done = subprocess.run(["ip", "netns", "exec", h.netns, "tc", "qdisc", "show"], capture_output=True,
                                  text=True, timeout=30)
            found += [f"{h.netns}: {line}" for line in done.stdout.splitlines() if line and " noqueue " not in line]
        return found

    def unshape(self) -> None:
        """Remove every qdisc, class and filter the shape added (the links are as fast as the kernel again)."""
        while self._shaped:
            ns, dev = self._shaped.pop()
            for argv in clear_commands(dev):
                _ip("netns", "exec", ns, *argv)

    @staticmethod
    def stop(proc: subprocess.Popen, timeout: float = STOP_TIMEOUT) -> int | None:
        """Terminate proc, wait up to timeout, kill it; its exit status."""
        if proc.poll() is None:
            try:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout)
        if proc.stdout is not None:
            proc.stdout.close()
        return proc.returncode

    def leftovers(self, label: str) -> list[int]:
        """Pids still running in host label's namespace."""
        done = subprocess.run(["ip", "netns", "pids", self.hosts[label].netns], capture_output=True, text=True,
                              timeout=30)
        return [int(p) for p in done.stdout.split()]

    def close(self) -> None:
        """Stop every process started here and any left in the namespaces, then delete the namespaces."""
        for proc in self.procs:
            self.stop(proc)
        for ns in self._made:
            done = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True, timeout=30)
            for pid in done.stdout.split():  # children of ours (a host agent's modules): in our namespace only
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except ProcessLookupError:
                    pass
        errors = []
        try:
            self.unshape()
        except RuntimeError as exc:
            errors.append(str(exc))
        for ns in reversed(self._made):
            try:
                _ip("netns", "del", ns)
            except RuntimeError as exc:
                errors.append(str(exc))
        self._made.clear()
        if errors:
            raise RuntimeError("; ".join(errors))
