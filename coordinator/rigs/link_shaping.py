"""Real links between namespace hosts: a rate limit and random packet loss, with tc's own qdiscs and nothing else.

Core objects: ``LinkShape`` (a rate in bit/s and a loss probability),
``parse_rate`` ("12mbit" -> 12 000 000), ``drop_program`` (the classic BPF
filter that picks the packets to drop), ``shape_commands`` / ``clear_commands``
(the tc command lines for one device) and ``read_counters`` (what a shaped
device sent and dropped, from ``tc -s -j qdisc show``).

This kernel has tc's HTB and TBF qdiscs and its bpf classifier, but no
netem and no gact action (so no ``action drop random``), and nftables'
userspace is not installed. A device is shaped with HTB alone: its root
sends every packet to class 1:10, limited to the rate, with a queue of
``QUEUE_S`` of traffic at that rate (a short buffer, as a real bus has;
packets that overflow it are dropped and counted apart); a classic BPF
filter reads the kernel's random number (the ``SKF_AD_RANDOM`` ancillary
load) and sends a packet to class 1:20 instead with the loss probability,
whose TBF leaf has a one-byte bucket and so drops every packet it gets.
Offloads would let TCP hand the qdisc 64 KB super-packets and one drop
would take 40 segments, so a shaped device gets ``gso_max_segs 1``: every
packet it queues is one segment on the wire.
"""

import json
import re
import subprocess
from dataclasses import dataclass

KEEP, DROP = 0x10010, 0x10020
"""HTB class ids 1:10 (the link) and 1:20 (the drop), as the filter returns them."""
SKF_AD_RANDOM = 0xFFFFF000 + 56
"""Classic BPF's ancillary load of a random 32-bit number (SKF_AD_OFF + SKF_AD_RANDOM, linux/filter.h)."""
QUEUE_S = 0.2
"""Seconds of traffic at the link's rate its queue holds."""
MIN_QUEUE_BYTES = 3028
"""The shortest queue: two full Ethernet frames."""
UNLIMITED = 10_000_000_000
"""The rate of a link that only drops: 10 Gbit/s, more than a veth moves here."""
RATE = re.compile(r"^(\d+(?:\.\d+)?)(bit|kbit|mbit|gbit)$")
UNITS = {"bit": 1, "kbit": 1_000, "mbit": 1_000_000, "gbit": 1_000_000_000}


@dataclass(frozen=True, slots=True)
class LinkShape:
    """What a link is allowed: a rate (None: unlimited) and the probability that a packet is lost."""

    rate_bit: int | None = None
    loss: float = 0.0

    def __post_init__(self):
        if self.rate_bit is not None and self.rate_bit < 8_000:
            raise ValueError(f"a link's rate must be at least 8kbit, got {self.rate_bit} bit/s")
        if not 0 <= self.loss < 1:
            raise ValueError(f"a link's loss must be in [0, 1), got {self.loss:g}")

    @property
    def label(self) -> str:
        rate = "unlimited" if self.rate_bit is None else rate_text(self.rate_bit)
        return f"{rate}, {self.loss:.0%} loss"


def rate_text(bits: int) -> str:
    """12000000 -> '12 Mbit/s', 250000 -> '250 kbit/s'."""
    for unit, scale in (("Gbit/s", 1e9), ("Mbit/s", 1e6), ("kbit/s", 1e3)):
        if bits >= scale:
            return f"{bits / scale:g} {unit}"
    return f"{bits} bit/s"


def parse_rate(text: str) -> int:
    """'12mbit', '250kbit', '1mbit' (tc's units, powers of ten) -> bit/s; ValueError naming the text otherwise."""
    m = RATE.match(text.strip().lower())
    if m is None:
        raise ValueError(f"a rate is a number and one of {', '.join(UNITS)} (e.g. 12mbit, 250kbit), got {text!r}")
    return round(float(m.group(1)) * UNITS[m.group(2)])


def drop_program(loss: float) -> str:
    """tc's 'bpf bytecode' text: class 1:20 with probability loss, else 1:10."""
    threshold = min(round((1 - loss) * 2**32), 2**32 - 1)
    # A = random; if A >= threshold: return DROP, else return KEEP
    return f"4,32 0 0 {SKF_AD_RANDOM},53 0 1 {threshold},6 0 0 {DROP},6 0 0 {KEEP}"


def shape_commands(dev: str, shape: LinkShape) -> list[list[str]]:
    """The ip and tc commands (argv, run inside the device's namespace) that shape dev."""
    rate = shape.rate_bit or UNLIMITED
    queue = max(MIN_QUEUE_BYTES, round(rate * QUEUE_S / 8)) if shape.rate_bit else 1_000_000
    cmds = [["ip", "link", "set", "dev", dev, "gso_max_segs", "1"],
            ["tc", "qdisc", "add", "dev", dev, "root", "handle", "1:", "htb", "default", "10"],
            ["tc", "class", "add", "dev", dev, "parent", "1:", "classid", "1:10", "htb", "rate", f"{rate}bit",
             "ceil", f"{rate}bit"],
            ["tc", "qdisc", "add", "dev", dev, "parent", "1:10", "handle", "10:", "bfifo", "limit", str(queue)]]
    if shape.loss > 0:
        cmds += [["tc", "class", "add", "dev", dev, "parent", "1:", "classid", "1:20", "htb", "rate", f"{rate}bit"],
                 ["tc", "qdisc", "add", "dev", dev, "parent", "1:20", "handle", "20:", "tbf", "rate", f"{rate}bit",
                  "burst", "1", "limit", "1"],
                 ["tc", "filter", "add", "dev", dev, "parent", "1:", "prio", "1", "bpf", "bytecode",
                  drop_program(shape.loss)]]
    return cmds


def clear_commands(dev: str) -> list[list[str]]:
    """The command that removes every qdisc, class and filter shape_commands added to dev."""
    return [["tc", "qdisc", "del", "dev", dev, "root"]]


@dataclass(frozen=True, slots=True)
class Counters:
    """What one shaped device's qdiscs counted."""

    sent_bytes: int
    """Bytes that went out on the link."""
    sent_packets: int
    lost: int
    """Packets the loss filter dropped."""
    overflowed: int
    """Packets dropped because the link's queue was full."""


def read_counters(run, dev: str) -> Counters:
    """dev's counters; run(argv) -> CompletedProcess runs a command in dev's namespace."""
    done = run(["tc", "-s", "-j", "qdisc", "show", "dev", dev])
    by_handle = {q["handle"]: q for q in json.loads(done.stdout or "[]")}
    if "1:" not in by_handle:
        raise RuntimeError(f"{dev} is not shaped (no htb root qdisc 1:)")
    link = by_handle.get("10:", {})
    return Counters(sent_bytes=link.get("bytes", 0), sent_packets=link.get("packets", 0),
                    lost=by_handle.get("20:", {}).get("drops", 0), overflowed=link.get("drops", 0))


def in_namespace(netns: str):
    """run(argv) for read_counters: argv inside netns, output captured, an error raised on failure."""
    def run(argv: list[str]) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", netns, *argv], capture_output=True, text=True, timeout=30,
                              check=True)
    return run
