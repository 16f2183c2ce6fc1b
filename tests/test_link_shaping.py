"""Real links between namespace hosts: the tc commands, and a shaped testbed that limits, drops and cleans up."""

import shutil
import subprocess
import sys

import pytest

from coordinator.rigs import netns
from coordinator.rigs.link_shaping import DROP, KEEP, SKF_AD_RANDOM, LinkShape, drop_program, parse_rate, shape_commands

UDP_SINK = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind((sys.argv[1], 9999)); s.settimeout(2.0)
# Room for every packet: a sink the load keeps from running must not drop what the link delivered.
s.setsockopt(socket.SOL_SOCKET, 33, 16 << 20)  # SO_RCVBUFFORCE (root), which the socket module does not name
print("ready", flush=True)
got = 0
try:
    while True:
        s.recv(2000); got += 1
except socket.timeout:
    print(got, flush=True)
"""
UDP_SOURCE = """
import socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for _ in range(int(sys.argv[2])):
    s.sendto(b"x" * 100, (sys.argv[1], 9999)); time.sleep(0.0005)
"""
TCP_SINK = """
import socket, sys
s = socket.socket(); s.bind((sys.argv[1], 9998)); s.listen(1); print("ready", flush=True)
c, _ = s.accept(); n = 0
while (chunk := c.recv(65536)):
    n += len(chunk)
print(n, flush=True)
"""
TCP_SOURCE = """
import socket, sys, time
c = socket.create_connection((sys.argv[1], 9998)); t0 = time.perf_counter()
c.sendall(b"x" * int(sys.argv[2])); c.shutdown(socket.SHUT_WR); c.recv(1)
print(time.perf_counter() - t0, flush=True)
"""


def test_the_drop_filter_sends_a_packet_to_the_dropping_class_with_the_loss_probability():
    ops = [line.split() for line in drop_program(0.2).split(",")[1:]]
    assert drop_program(0.2).startswith("4,")
    assert ops[0] == ["32", "0", "0", str(SKF_AD_RANDOM)]  # A = a random 32-bit number
    assert ops[1] == ["53", "0", "1", str(round(0.8 * 2**32))]  # A >= 80 % of the range: the next line, else skip it
    assert ops[2:] == [["6", "0", "0", str(DROP)], ["6", "0", "0", str(KEEP)]]


def test_rates_are_tc_units_and_bad_shapes_are_refused():
    assert parse_rate("12mbit") == 12_000_000 and parse_rate("250kbit") == 250_000 and parse_rate("1.5Mbit") == 1_500_000
    for bad in ("12", "12mbps", "fast", ""):
        with pytest.raises(ValueError, match="a rate is a number"):
            parse_rate(bad)
    with pytest.raises(ValueError, match="loss must be in"):
        LinkShape(loss=1.0)
    with pytest.raises(ValueError, match="at least 8kbit"):
        LinkShape(rate_bit=100)
    assert LinkShape(250_000, 0.05).label == "250 kbit/s, 5% loss" and LinkShape().label == "unlimited, 0% loss"


def test_a_rate_only_link_has_no_drop_class_and_a_lossy_one_has_its_filter():
    plain = [" ".join(c) for c in shape_commands("eth0", LinkShape(1_000_000))]
    lossy = [" ".join(c) for c in shape_commands("eth0", LinkShape(loss=0.01))]
    assert any("gso_max_segs 1" in c for c in plain) and not any("bpf" in c or "1:20" in c for c in plain)
    assert any("rate 1000000bit" in c for c in plain) and any("bfifo limit 25000" in c for c in plain)
    assert any(c.endswith(drop_program(0.01)) for c in lossy)


def _need_shaping() -> None:
    why = netns.unavailable() or (None if shutil.which("tc") else "the tc command (iproute2) is not installed")
    if why is not None:
        pytest.fail(f"cannot test shaped links here: {why}")


def _namespaces() -> str:
    return subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=30).stdout


@pytest.mark.slow
def test_a_shaped_link_drops_its_share_limits_its_rate_and_every_qdisc_goes_afterwards():
    _need_shaping()
    with netns.Testbed(("a", "b"), shape=LinkShape(1_000_000, 0.2)) as net:
        assert len(net.qdiscs()) == 6  # htb, its queue and the dropping tbf, on both ends of b's link
        a = net.hosts["a"].address
        sink = net.start("a", [sys.executable, "-c", UDP_SINK, a])
        lines = netns.Lines(sink.stdout)
        lines.wait_for(lambda line: line == "ready", 30.0)
        net.start("b", [sys.executable, "-c", UDP_SOURCE, a, "2000"]).wait(60)
        got = int(lines.wait_for(str.isdigit, 30.0))
        out, back = net.counters("b")
        # Every datagram the sink missed, the link dropped; it carries a few packets of its own too (ARP, neighbour
        # discovery), which it may drop as well.
        assert got <= out.sent_packets and 0 <= out.lost + out.overflowed - (2000 - got) <= 10
        assert 0.15 < out.lost / 2000 < 0.25  # 20 % +- 5 (the binomial's sd is 0.9 %)
        tcp = net.start("a", [sys.executable, "-c", TCP_SINK, a])
        tcp_lines = netns.Lines(tcp.stdout)
        tcp_lines.wait_for(lambda line: line == "ready", 30.0)
        size = 125_000  # a second at 1 Mbit/s
        source = net.start("b", [sys.executable, "-c", TCP_SOURCE, a, str(size)])
        assert int(tcp_lines.wait_for(str.isdigit, 120.0)) == size  # TCP resends what was lost: all of it arrives
        # A rate limit is a lower bound on the time, which no load can undercut.
        assert float(netns.Lines(source.stdout).wait_for(lambda line: "." in line, 120.0)) > 0.8
        net.unshape()
        assert net.qdiscs() == []
        names = [h.netns for h in net.hosts.values()]
    assert not any(name in _namespaces() for name in names)


@pytest.mark.slow
def test_closing_a_shaped_testbed_unshapes_it_and_removes_its_namespaces():
    _need_shaping()
    with netns.Testbed(("a", "b", "c"), shape=LinkShape(250_000, 0.05)) as net:
        assert len(net.qdiscs()) == 12
        names = [h.netns for h in net.hosts.values()]
    assert not any(name in _namespaces() for name in names)
