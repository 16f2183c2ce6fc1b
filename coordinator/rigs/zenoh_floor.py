"""The floor of the zenoh runtime: its message patterns in plain zenoh-python, no dgaps code.

Core objects: ``hub`` (the coordinator's stand-in: spawns the peers, times
the patterns, prints one JSON line), ``peer`` (a module's stand-in: echoes
and exchanges), ``session`` (the zenoh session both open) and ``main``
(``python coordinator/rigs/zenoh_floor.py hub|peer ...``; ``dgaps bench zenoh``
starts the hub, the hub starts the peers).

This file, ``protocol.transport_zenoh`` and ``protocol.router`` are the
only files of the project that import zenoh. It imports nothing of dgaps (it runs as a
script, by path), so it repeats on purpose what it needs of the runtime's
session config: peer mode, multicast scouting off, no shared memory, the hub listening on the
loopback endpoint given (a free port), every peer connecting to it and
listening on a loopback port of its own, express publishers, reliable with
congestion control BLOCK, one FIFO subscription per process on the same key
layout (``floor/<run id>/p/<i>/*`` taking a peer's control key, its
exchange key and the broadcast ``floor/<run id>/p/*/all``). Each process
pulls its subscription in its main thread (``recv``), the least a Python
program can do per message.

Patterns timed, each with the bytes the runtime really sends (the hub's
arguments):

- **start-up**: from spawning the first peer until every peer's hello is in
  (a peer says hello once it sees the hub's subscription, again every
  ``HELLO_EVERY`` s until answered);
- **step** (synchronous): one broadcast, one reply from every peer;
- **sequential step**: the same, then ``reasks`` times one message to one
  peer and its reply, one after the other (the sequential schedule's
  re-asks of a module whose view an earlier move changed);
- **exchange round**: every peer puts its share on each face neighbour's key
  (one put per neighbour, as the runtime's exchange cores do), and starts
  round r + 1 when every neighbour's round-r share is in; no coordinator in
  the loop. Timed from the hub's start broadcast to the last peer's done,
  divided by the rounds.

With ``--peer-work-us W`` every peer's main thread first does W
microseconds of Python work (``_work``: dictionary and list operations over
a few thousand objects) for each message it takes in, standing for what the
runtime's Python does per message (open, decode, the node, seal): how much
of zenoh's own threads' CPU grows with the main threads' work, with nothing
else changed (docs/how-to/benchmarks.md).

Each timed pattern also gives the CPU it cost (``*_cpu_ms``: user + sys of
the hub and every peer, from /proc, per step or round; ``*_threads_ms`` the
same by thread: the hub's and the peers' main threads and zenoh's), since
with more processes than cores every pattern is CPU-bound (``dgaps bench
cpu``, ``dgaps bench profile``).

Every wait is bounded: the hub and each peer run a watchdog that ends the
process after ``--deadline`` seconds (a peer also when its parent is gone),
and the hub stops every peer it started (stop message, then terminate,
then kill, each with a timeout).
"""

import argparse
import json
import os
import secrets
import statistics
import struct
import subprocess
import sys
import threading
import time

import zenoh

HELLO_EVERY = 0.5
"""Seconds between a peer's hellos until the hub answers."""
HELLO_POLL = 0.005
"""Seconds between a waiting peer's looks for the answer (N peers polling faster slow each other's start)."""
STOP_WAIT = 5.0
"""Seconds the hub waits for its peers to exit at each stage of stopping them."""
WARMUP = 20
"""Untimed steps (and one untimed exchange) before each timed pattern."""
_HEAD = struct.Struct("<cii")  # opcode, sender or step, round
ZENOH_POOLS = ("app", "tx", "rx", "net", "acc")
"""zenoh's thread pools, which name its threads (``rx-0``, ...)."""
_TABLE = [{"key": k, "row": [k] * 8} for k in range(4096)]  # what --peer-work-us walks over


def session(listen: str | None, connect: str | None) -> zenoh.Session:
    """A peer-mode session, multicast scouting off, on exactly the loopback endpoints given."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/shared_memory/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen or "tcp/127.0.0.1:0"]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(conf)


def _publisher(s: zenoh.Session, key: str) -> zenoh.Publisher:
    return s.declare_publisher(key, express=True, congestion_control=zenoh.CongestionControl.BLOCK)


def _message(op: bytes, a: int, b: int, size: int) -> bytes:
    head = _HEAD.pack(op, a, b)
    return head + bytes(max(0, size - len(head)))


def _read(payload) -> tuple[bytes, int, int]:
    return _HEAD.unpack_from(payload.to_bytes()[:_HEAD.size])


def _work(seconds: float) -> None:
    """Python work for ``seconds`` of this thread's CPU: dictionary and list operations across _TABLE."""
    end = time.thread_time() + seconds
    k = 0
    while time.thread_time() < end:
        for entry in _TABLE[k:k + 32]:
            entry["seen"] = entry.get("seen", 0) + len(entry["row"])
        k = (k + 1031) % len(_TABLE)


def _watchdog(deadline: float, parent: int | None, on_expiry) -> None:
    def run():
        end = time.monotonic() + deadline
        while time.monotonic() < end and (parent is None or os.getppid() == parent):
            time.sleep(0.5)
        on_expiry()
        os._exit(3)

    threading.Thread(target=run, daemon=True, name="floor-watchdog").start()


def _cpu(pids) -> dict[str, float]:
    """CPU seconds the live threads of the processes pids have run so far (/proc/PID/task/*/schedstat, ns),
    by thread: "hub main", "peer zenoh rx", ... (the first pid is the hub's; zenoh names its threads)."""
    total: dict[str, float] = {}
    for k, pid in enumerate(pids):
        for task in os.listdir(f"/proc/{pid}/task"):
            try:
                with open(f"/proc/{pid}/task/{task}/schedstat") as f:
                    ns = int(f.read().split()[0])
                with open(f"/proc/{pid}/task/{task}/comm") as f:
                    name = f.read().strip()
            except FileNotFoundError:
                continue  # a thread that ended meanwhile
            pool = name.split("-")[0]
            thread = "main" if int(task) == pid else f"zenoh {pool}" if pool in ZENOH_POOLS else "other"
            key = f"{'peer' if k else 'hub'} {thread}"
            total[key] = total.get(key, 0.0) + ns / 1e9
    return total


def _wait_matching(pubs, timeout: float) -> None:
    end = time.monotonic() + timeout
    while not all(p.matching_status.matching for p in pubs):
        if time.monotonic() > end:
            raise TimeoutError("no subscriber matched in time")
        time.sleep(0.002)


# -- a module's stand-in -------------------------------------------------------------
def peer(args) -> int:
    _watchdog(args.deadline, os.getppid(), lambda: None)
    me, prefix = args.id, f"floor/{args.run_id}"
    neighbours = [int(j) for j in args.neighbours.split(",") if j]
    work = args.work_us / 1e6
    with session(None, args.connect) as s:
        sub = s.declare_subscriber(f"{prefix}/p/{me}/*", zenoh.handlers.FifoChannel(4096))
        hub = _publisher(s, f"{prefix}/hub")
        out = [_publisher(s, f"{prefix}/p/{j}/x") for j in neighbours]
        _wait_matching([hub], args.deadline)
        hello = _message(b"H", me, 0, 0)
        hub.put(hello)
        answered, next_hello = False, time.monotonic() + HELLO_EVERY
        reply = _message(b"A", me, 0, args.reply_bytes)
        early: dict[int, int] = {}  # round -> shares in before this peer got there
        while True:
            if not answered:
                sample = sub.try_recv()
                if sample is None:
                    if time.monotonic() >= next_hello:
                        hub.put(hello)
                        next_hello = time.monotonic() + HELLO_EVERY
                    time.sleep(HELLO_POLL)
                    continue
            else:
                sample = sub.recv()
            op, a, b = _read(sample.payload)
            if work and op in (b"S", b"Q", b"Y"):
                _work(work)
            if op == b"N" and not answered:
                answered = True
                _wait_matching(out, args.deadline)
                hub.put(_message(b"R", me, 0, 0))
            elif op in (b"S", b"Q"):
                hub.put(reply)
            elif op == b"X":
                first, rounds = a, b
                for r in range(first, first + rounds):
                    share = _message(b"Y", me, r, args.share_bytes)
                    for p in out:
                        p.put(share)
                    while early.get(r, 0) < len(neighbours):
                        op2, _, r2 = _read(sub.recv().payload)
                        if work:
                            _work(work)
                        if op2 == b"Y":
                            early[r2] = early.get(r2, 0) + 1
                    early.pop(r, None)
                hub.put(_message(b"D", me, 0, 0))
            elif op == b"Y":
                early[b] = early.get(b, 0) + 1  # a neighbour's share before this peer's start broadcast
            elif op == b"Z":
                return 0


# -- the coordinator's stand-in --------------------------------------------------------
def _collect(sub, want: int, op: bytes) -> None:
    got = 0
    while got < want:
        if _read(sub.recv().payload)[0] == op:
            got += 1


def hub(args) -> int:
    graph = [g for g in args.graph.split(";")]
    n = len(graph)
    run_id = secrets.token_hex(6)
    prefix = f"floor/{run_id}"
    procs: list[subprocess.Popen] = []

    def stop_peers():
        for p in procs:
            if p.poll() is None:
                p.terminate()
        end = time.monotonic() + STOP_WAIT
        for p in procs:
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(STOP_WAIT)

    _watchdog(args.deadline, None, stop_peers)
    result = {"modules": n}
    try:
        with session(args.listen, None) as s:
            sub = s.declare_subscriber(f"{prefix}/hub", zenoh.handlers.FifoChannel(4096))
            everyone = _publisher(s, f"{prefix}/p/*/all")
            ctl = [_publisher(s, f"{prefix}/p/{i}/ctl") for i in range(n)]
            t0 = time.perf_counter()
            for i in range(n):
                procs.append(subprocess.Popen(
                    [sys.executable, os.path.abspath(__file__), "peer", "--id", str(i), "--run-id", run_id,
                     "--connect", args.listen, "--neighbours", graph[i], "--reply-bytes", str(args.reply_bytes),
                     "--share-bytes", str(args.share_bytes), "--deadline", str(args.deadline),
                     "--work-us", str(args.peer_work_us)]))
            seen: set[int] = set()
            ready: set[int] = set()
            while len(ready) < n:
                op, i, _ = _read(sub.recv().payload)
                if op == b"H":
                    # Every hello is answered: a peer repeats it until an answer reaches it.
                    ctl[i].put(_message(b"N", i, 0, 0))
                    seen.add(i)
                    if len(seen) == n and "startup_s" not in result:
                        result["startup_s"] = time.perf_counter() - t0
                elif op == b"R":
                    ready.add(i)

            def step(k: int, reasks: int) -> float:
                t = time.perf_counter()
                everyone.put(_message(b"S", k, 0, args.step_bytes))
                _collect(sub, n, b"A")
                for j in range(reasks):
                    ctl[(k * 7 + j) % n].put(_message(b"Q", k, j, args.reask_bytes))
                    _collect(sub, 1, b"A")
                return (time.perf_counter() - t) * 1e3

            pids = [os.getpid(), *(p.pid for p in procs)]

            def timed(name: str, times: int, run) -> None:
                cpu = _cpu(pids)
                result[name] = run()
                after = _cpu(pids)
                threads = {k: (v - cpu.get(k, 0.0)) * 1e3 / times for k, v in after.items()}
                result[f"{name[:-3]}_cpu_ms"] = sum(threads.values())
                result[f"{name[:-3]}_threads_ms"] = threads

            for k in range(WARMUP):
                step(k, 0)
            timed("step_ms", args.steps, lambda: [step(k, 0) for k in range(args.steps)])
            # The runtime's re-asks vary per step: spread their mean evenly (round(R (k+1)) - round(R k)).
            timed("sequential_ms", args.steps, lambda: [step(k, round(args.reasks * (k + 1)) - round(args.reasks * k))
                                                        for k in range(args.steps)])
            result["sequential_reasks"] = round(args.reasks * args.steps) / args.steps
            first = 0

            def exchange(rounds: int) -> float:
                nonlocal first
                t = time.perf_counter()
                everyone.put(_message(b"X", first, rounds, 0))
                _collect(sub, n, b"D")
                first += rounds
                return (time.perf_counter() - t) * 1e3 / rounds

            exchange(3)
            timed("round_ms", args.rounds * args.exchanges, lambda: [exchange(args.rounds) for _ in range(args.exchanges)])
            everyone.put(_message(b"Z", 0, 0, 0))
            end = time.monotonic() + STOP_WAIT
            for p in procs:
                try:
                    p.wait(max(0.0, end - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
    finally:
        stop_peers()
    result.update({k: statistics.median(result[k]) for k in ("step_ms", "round_ms")})
    result["sequential_ms"] = statistics.mean(result["sequential_ms"])
    print(json.dumps(result), flush=True)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python coordinator/rigs/zenoh_floor.py", description=__doc__.split("\n")[0])
    roles = p.add_subparsers(dest="role", required=True)
    h = roles.add_parser("hub", help="spawn the peers, time every pattern, print one JSON line")
    h.add_argument("--listen", required=True, help="the hub's loopback endpoint, e.g. tcp/127.0.0.1:7447")
    h.add_argument("--graph", required=True, help="every peer's face neighbours: '1,2;0;0' (peer i: the i-th group)")
    h.add_argument("--steps", type=int, default=200, help="timed steps of each step pattern")
    h.add_argument("--step-bytes", type=int, default=130, help="bytes of the step's broadcast")
    h.add_argument("--reask-bytes", type=int, default=115, help="bytes of one re-ask")
    h.add_argument("--reasks", type=float, default=0.0, help="re-asks per sequential step (mean)")
    h.add_argument("--rounds", type=int, default=50, help="exchange rounds per timed exchange")
    h.add_argument("--exchanges", type=int, default=3, help="timed exchanges")
    h.add_argument("--peer-work-us", type=float, default=0.0,
                   help="microseconds of Python work a peer does for each message it takes in (default: 0)")
    pp = roles.add_parser("peer", help="one module's stand-in (the hub starts these)")
    for role in (h, pp):
        role.add_argument("--reply-bytes", type=int, default=105, help="bytes of a peer's reply")
        role.add_argument("--share-bytes", type=int, default=2000, help="bytes of a peer's exchange share")
        role.add_argument("--deadline", type=float, default=300.0, help="seconds before the process gives up")
    pp.add_argument("--id", type=int, required=True)
    pp.add_argument("--run-id", required=True)
    pp.add_argument("--connect", required=True)
    pp.add_argument("--neighbours", required=True, help="face neighbours' ids, comma separated ('' for none)")
    pp.add_argument("--work-us", type=float, default=0.0, help="microseconds of Python work per message taken in")
    args = p.parse_args(argv)
    if (args.peer_work_us if args.role == "hub" else args.work_us) < 0:
        p.error("the microseconds of work per message must be non-negative")
    return hub(args) if args.role == "hub" else peer(args)


if __name__ == "__main__":
    sys.exit(main())
