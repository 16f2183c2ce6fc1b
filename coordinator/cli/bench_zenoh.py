"""``dgaps bench-zenoh``: what the zenoh runtime costs, in one table.

Core objects: ``add_arguments``, ``main`` and ``pingpong`` (one side of the
floor measurement; ``python -m coordinator.cli.bench_zenoh ping|pong ENDPOINT
COUNT [router]``, ``router``: both sides connect to a router there, as
``dgaps bench-hosts`` measures a host link).

It prints: the zenoh round trip between two processes through the same
adapter the runtime uses (the floor), then the coordinator's time per step
and per episode (medians, from ``timing.json``) for each robot size and both
schedules under ``dgaps``, and one ``agree-rc`` run (T = 50), with the
step time in round trips of the floor. Numbers, not assertions: the machine
is shared, so compare rows of one run. The launcher is imported when the
command runs.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from coordinator.cli.errors import UserError
from scenarios.loader import load, replace, resized

PING_KEY = "dgaps/bench/{role}"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?", default="locomotion-15", help="scenario (default: locomotion-15)")
    p.add_argument("--modules", type=int, action="append", metavar="N", help="robot sizes; repeatable (default: 6 15 30)")
    p.add_argument("--episodes", type=int, default=20, metavar="E", help="episodes per size and schedule (default: 20)")
    p.add_argument("--agree-episodes", type=int, default=5, metavar="E", help="episodes of the agree-rc run (default: 5; 0 skips it)")
    p.add_argument("--pings", type=int, default=2000, metavar="K", help="ping-pong round trips timed (default: 2000)")


def pingpong(role: str, endpoint: str, count: int, through_router: bool = False) -> int:
    """One side of the floor: 'ping' listens (or, through_router, both connect to a router at endpoint),
    times count round trips and prints median and p99 (us)."""
    from protocol.transport_zenoh import Delivery, ZenohOptions, ZenohTransport

    me, other = ("ping", "pong") if role == "ping" else ("pong", "ping")
    listening = role == "ping" and not through_router
    options = ZenohOptions(listen=(endpoint,)) if listening else ZenohOptions(connect=(endpoint,))
    t = ZenohTransport(options, PING_KEY.format(role=me))
    key = PING_KEY.format(role=other)
    payload = bytes(64)
    try:
        if role == "pong":
            while True:
                event = t.recv(30.0)
                if event is None:
                    return 1
                if isinstance(event, Delivery):
                    if event.payload == b"stop":
                        return 0
                    t.send(key, event.payload)
        # Wait for the other side: ask until it answers.
        deadline = time.monotonic() + 30
        while not isinstance(t.recv(0.05), Delivery):
            if time.monotonic() > deadline:
                return 1
            t.send(key, payload)
        while t.recv(0.2) is not None:
            pass
        times = []
        for _ in range(count + 100):
            t0 = time.perf_counter()
            t.send(key, payload)
            while not isinstance(t.recv(5.0), Delivery):
                pass
            times.append(time.perf_counter() - t0)
        t.send(key, b"stop")
        times = sorted(times[100:])
        print(f"{times[len(times) // 2] * 1e6:.1f} {times[int(len(times) * 0.99)] * 1e6:.1f}", flush=True)
        return 0
    finally:
        t.close()


def _floor(pings: int) -> tuple[float, float]:
    from protocol.transport_zenoh import SMALL_RUNTIME, free_loopback_endpoint

    endpoint = free_loopback_endpoint()
    env = {**SMALL_RUNTIME, **os.environ}
    me = [sys.executable, "-m", "coordinator.cli.bench_zenoh"]
    ping = subprocess.Popen([*me, "ping", endpoint, str(pings)], stdout=subprocess.PIPE, text=True, env=env)
    pong = None
    try:
        time.sleep(0.3)
        pong = subprocess.Popen([*me, "pong", endpoint, "0"], env=env)
        out, _ = ping.communicate(timeout=120)
        median, p99 = (float(v) for v in out.split())
        return median, p99
    finally:
        for p in (ping, pong):
            if p is not None and p.poll() is None:
                p.kill()
            if p is not None:
                p.wait(10)


def main(args) -> int:
    from coordinator.results import read_metrics
    from coordinator.runtime.launcher import LaunchOptions, launch_run

    sizes = args.modules or [6, 15, 30]
    for n in sizes:
        if n < 1:
            raise UserError(f"--modules must be at least 1, got {n}")
    if args.episodes < 1 or args.agree_episodes < 0 or args.pings < 1:
        raise UserError("--episodes and --pings must be at least 1, --agree-episodes at least 0")
    base = load(args.scenario)
    median, p99 = _floor(args.pings)
    print(f"zenoh round trip between two processes (the floor): median {median:.0f} us, p99 {p99:.0f} us")
    print(f"{'N':>3} {'condition':<10} {'schedule':<12} {'step ms':>8} {'RTTs':>6} {'episode ms':>11} "
          f"{'reasks/step':>12} {'rounds':>7} {'start s':>8}")
    sync_step = {}
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-") as tmp:
        runs = [(n, "dgaps", sched, args.episodes) for n in sizes for sched in ("synchronous", "sequential")]
        if args.agree_episodes:
            runs.append((15, "agree-rc", base.episode.schedule, args.agree_episodes))
        for k, (n, condition, schedule, episodes) in enumerate(runs):
            s = resized(base, n)
            s = replace(s, "episode", episodes=episodes, schedule=schedule, steps=50)
            res = launch_run(s, condition, seed=0, run=0, out=Path(tmp) / str(k), options=LaunchOptions())
            tm = res.timing
            rounds = read_metrics(Path(tmp) / str(k) / "run-0" / "metrics.csv")["rounds"]
            step = tm["step_ms_median"]
            if condition == "dgaps" and schedule == "synchronous":
                sync_step[n] = step
            ratio = ""
            if condition == "dgaps" and schedule == "sequential" and n in sync_step:
                ratio = f"  ({step / sync_step[n]:.2f} x synchronous)"
            print(f"{n:>3} {condition:<10} {schedule:<12} {step:8.2f} {step * 1e3 / median:6.1f} "
                  f"{tm['episode_ms_median']:11.1f} {tm['reasks_per_step']:12.2f} {statistics.median(rounds):7.0f} "
                  f"{tm['startup_s']:8.2f}{ratio}", flush=True)
    print("step ms: coordinator's median time per step; RTTs: the same in floor round trips; "
          "episode ms: median, T = 50 steps plus the episode's end; start s: until every module said Hello")
    return 0


if __name__ == "__main__":
    role, endpoint, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
    sys.exit(pingpong(role, endpoint, count, through_router=sys.argv[4:] == ["router"]))
