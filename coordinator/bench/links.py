"""``dgaps bench links``: runs over several hosts whose links are rate-limited and lossy, scheme by scheme, in one table.

Core objects: ``bench_links`` (every link setting x scheme, a row each as
it finishes, and the verdict), ``SETTINGS`` (the link settings measured
unless others are asked for), ``SCHEMES`` and ``verdict``.

Needs root. For each link setting it builds the namespace testbed of
``dgaps bench hosts`` (``coordinator.rigs.hosts_testbed``: the coordinator
on host a, the modules split over hosts b and c, a zenoh router on each)
with every host link shaped both ways (``coordinator.rigs.link_shaping``:
a rate limit with a 0.2 s queue, and packets lost at random), and runs each
scheme for a few episodes of T = 50 with the product's time-outs. A row:
the coordinator's mean step, episode and exchange-round times
(``timing.json``), the bytes both links carried per episode (tc's own
counters, read when the first episode is in the journal and again after
the run, so start-up is left out), the packets the loss filter dropped and those
a full queue dropped, and whether the run is the engine's run (TCP resends
what is lost, so it should be; a round closed by its time-out is not). A
run that fails (its modules lost by silence on a link too slow for it) is
a row saying so, and the table goes on.
Gossip is asynchronous in real time, so only its first episode is the
engine's anywhere; flood-id's rounds are real time, so its rounds are left
out of the comparison.

The verdict, for one rate (default 1 Mbit/s): a scheme fits a link of that
rate when its run there is the engine's and its episodes take at most
``FIT_SLOWDOWN`` times as long as on the unshaped links, and a bus of that
rate shared by every module would carry its bytes per episode in less
than the unshaped episode's time.
"""

import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from coordinator.bench.host_links import RUN_TIMEOUT, STEPS
from coordinator.core.journal import JOURNAL_FILE
from coordinator.errors import UserError
from coordinator.rigs.link_shaping import LinkShape, parse_rate

SETTINGS = (LinkShape(), LinkShape(12_000_000), LinkShape(1_000_000), LinkShape(250_000), LinkShape(loss=0.01),
            LinkShape(loss=0.05), LinkShape(loss=0.20))
"""The link settings of the table, the unshaped first."""
SCHEMES = ("central", "agree-end", "agree-rc", "flood-id", "gossip")
"""The conditions run at every setting: the coordinator's sum, reward and experience agreement, flooding, gossip."""
FIT_SLOWDOWN = 1.5
"""A scheme fits a rate when its episodes there take at most this many times the unshaped episode's time."""
VERDICT_RATE = 1_000_000
POLL_S = 0.02
"""Seconds between looks at the journal for the first episode."""


def settings_of(rates, losses) -> list[LinkShape]:
    """The unshaped links, each rate in tc's units (no loss) and each loss (no rate limit); SETTINGS if none given.

    UserError naming a bad rate or loss."""
    try:
        shaped = [LinkShape(parse_rate(r)) for r in rates] + [LinkShape(loss=p) for p in losses]
    except ValueError as exc:
        raise UserError(f"--rate, --loss: {exc}") from None
    return [LinkShape(), *shaped] if shaped else list(SETTINGS)


def _same(run_dir: Path, local, condition: str) -> str:
    """'yes', 'first episode' (gossip) or 'no: ...': the zenoh run in run_dir against the engine's."""
    import numpy as np

    from coordinator.checks import assert_same_run, run_of_dir

    mine = run_of_dir(run_dir)
    if condition == "gossip":
        ok = np.array_equal(mine.actions[0], local.actions[0]) and mine.dx[0] == local.dx[0]
        return "first episode" if ok else "no: the first episode differs"
    try:
        assert_same_run(mine, local, theta_tol=1e-9, agreed_tol=1e-9,
                        ignore=("rounds",) if condition == "flood-id" else ())
    except AssertionError as exc:
        return f"no: {str(exc).splitlines()[0]}"
    return "yes"


def _first_episode(journal: Path, run, deadline: float) -> None:
    """Wait until the journal holds an episode (or the run ended, or the deadline passed)."""
    while run.poll() is None and time.perf_counter() < deadline:
        try:
            if journal.read_text().count("\n") >= 2:  # the header and a row
                return
        except OSError:
            pass  # not written yet
        time.sleep(POLL_S)


def _run(testbed, name: str, modules: int, condition: str, episodes: int, out: Path, shape: LinkShape) -> dict:
    """One run over the testbed: its row."""
    from coordinator.engine.local import run_local
    from scenarios.loader import load, replace, resized

    t0 = time.perf_counter()
    run = testbed.launch(out, [name, "--modules", str(modules), "--condition", condition, "--episodes",
                               str(episodes), "--set", f"episode.steps={STEPS}", "--record-actions"])
    _first_episode(out / "run-0" / JOURNAL_FILE, run.run, t0 + RUN_TIMEOUT)
    before = {h: testbed.net.counters(h) for h in testbed.placement}
    if run.finish(RUN_TIMEOUT) != 0:  # a link too slow for a scheme is a finding, not the end of the table
        log = (out / "run-0" / "logs" / "coordinator.log").read_text(errors="replace").strip().splitlines()
        return {"link": shape.label, "rate_bit": shape.rate_bit, "loss": shape.loss, "condition": condition,
                "failed": log[-1] if log else "(no log)", "wall_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    after = {h: testbed.net.counters(h) for h in testbed.placement}
    moved = {f: sum(getattr(c1, f) - getattr(c0, f) for h in after for c0, c1 in zip(before[h], after[h]))
             for f in ("sent_bytes", "sent_packets", "lost", "overflowed")}
    tm = json.loads((out / "run-0" / "timing.json").read_text())
    from coordinator.results import read_metrics

    rounds = float(read_metrics(out / "run-0" / "metrics.csv")["rounds"].mean())
    step, episode = tm["step_ms_mean"], tm["episode_ms_mean"]
    scenario = replace(resized(load(name), modules), "episode", episodes=episodes, steps=STEPS)
    local = run_local(scenario, condition, seed=0, record_actions=True)
    return {"link": shape.label, "rate_bit": shape.rate_bit, "loss": shape.loss, "condition": condition,
            "step_ms": step, "episode_ms": episode, "rounds": rounds,
            "round_ms": (episode - STEPS * step) / rounds if rounds else None,
            "bytes_per_episode": moved["sent_bytes"] / (episodes - 1), "packets": moved["sent_packets"],
            "lost": moved["lost"], "overflowed": moved["overflowed"], "same_run": _same(out / "run-0", local, condition),
            "wall_s": wall}


HEAD = (f"{'link':<24} {'scheme':<9} {'step ms':>8} {'episode ms':>10} {'rounds':>6} {'round ms':>8} "
        f"{'kB/episode':>10} {'packets':>8} {'lost':>6} {'overflow':>8} {'wall s':>6}  same run as the engine")


def row_line(r: dict) -> str:
    if "failed" in r:
        return f"{r['link']:<24} {r['condition']:<9} {'':>72} {r['wall_s']:6.0f}  failed: {r['failed'][-90:]}"
    round_ms = "-" if r["round_ms"] is None else f"{r['round_ms']:.1f}"
    return (f"{r['link']:<24} {r['condition']:<9} {r['step_ms']:8.2f} {r['episode_ms']:10.1f} {r['rounds']:6.1f} "
            f"{round_ms:>8} {r['bytes_per_episode'] / 1e3:10.1f} {r['packets']:8d} {r['lost']:6d} "
            f"{r['overflowed']:8d} {r['wall_s']:6.0f}  {r['same_run']}")


def verdict(rows: list[dict], rate_bit: int = VERDICT_RATE) -> list[dict]:
    """Per scheme measured both unshaped and at rate_bit (no loss): whether it fits (see the module docstring)."""
    base = {r["condition"]: r for r in rows if r["rate_bit"] is None and r["loss"] == 0 and "failed" not in r}
    out = []
    for r in rows:
        if r["rate_bit"] != rate_bit or r["loss"] != 0 or r["condition"] not in base:
            continue
        b = base[r["condition"]]
        if "failed" in r:
            out.append({"condition": r["condition"], "slowdown": float("inf"), "unshaped_episode_ms": b["episode_ms"],
                        "bus_ms": b["bytes_per_episode"] * 8 / rate_bit * 1e3, "same_run": False, "fits": False})
            continue
        slowdown = r["episode_ms"] / b["episode_ms"]
        bus_ms = b["bytes_per_episode"] * 8 / rate_bit * 1e3
        same = r["same_run"] in ("yes", "first episode")
        out.append({"condition": r["condition"], "slowdown": slowdown, "bus_ms": bus_ms,
                    "unshaped_episode_ms": b["episode_ms"], "same_run": same,
                    "fits": same and slowdown <= FIT_SLOWDOWN and bus_ms < b["episode_ms"]})
    return out


def bench_links(name: str, *, modules: int, settings: list[LinkShape] | None = None, schemes=SCHEMES,
                episodes: int, say: Callable[[str], None] = print) -> dict:
    """Every scheme over every link setting, saying a row per run and the verdict; returns the figures.

    UserError when namespaces cannot be built here; a run that fails is a row that says so."""
    from coordinator.rigs.hosts_testbed import HostsTestbed
    from coordinator.rigs.link_shaping import rate_text
    from coordinator.rigs.netns import unavailable

    why = unavailable()
    if why is not None:
        raise UserError(f"bench links builds network namespaces: {why}")
    settings = list(settings or SETTINGS)
    half = modules // 2
    placement = {"b": tuple(range(half)), "c": tuple(range(half, modules))}
    say(f"{name}, {modules} modules (host b: 0-{half - 1}, host c: {half}-{modules - 1}; coordinator on host a), "
        f"T = {STEPS}, {episodes} episodes a run; each host link shaped both ways")
    say(HEAD)
    rows = []
    with tempfile.TemporaryDirectory(prefix="dgaps-bench-links-") as tmp:
        for k, shape in enumerate(settings):
            with HostsTestbed(Path(tmp) / f"net-{k}", placement, shape=shape) as testbed:
                for condition in schemes:
                    rows.append(_run(testbed, name, modules, condition, episodes, Path(tmp) / f"run-{k}-{condition}",
                                     shape))
                    say(row_line(rows[-1]))
                testbed.net.unshape()
                left = testbed.net.qdiscs()
                if left:
                    raise RuntimeError(f"qdiscs left after unshaping: {left}")
    say("step, episode ms: the coordinator's means; round ms: (episode - T x step) / rounds; kB/episode: both links, "
        "both ways, after the first episode; lost: dropped by the loss filter; overflow: dropped by a full queue")
    fits = verdict(rows)
    for v in fits:
        say(f"{v['condition']:<9} at {rate_text(VERDICT_RATE)}: episodes x{v['slowdown']:.2f} the unshaped "
            f"({v['unshaped_episode_ms']:.0f} ms); a shared bus carries its bytes in {v['bus_ms']:.0f} ms; "
            f"same run: {'yes' if v['same_run'] else 'NO'}; {'fits' if v['fits'] else 'does NOT fit'}")
    return {"scenario": name, "modules": modules, "steps": STEPS, "episodes": episodes, "rows": rows, "verdict": fits}
