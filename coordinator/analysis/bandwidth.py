"""Bandwidth of the agreement exchanges, counted at the transport (docs/explanation/model.md, "Measurements").

Core objects: ``CountingBus`` (the in-memory bus, logging every message it
carries with its size on the wire), ``wire_size``, ``PlayedEpisode`` /
``play_sample`` (one episode of a policy with the engine's compiled
``play_episode``), ``measure_exchange`` (one exchange condition's messages
over sampled episodes, every experience payload priced in every scheme of
``protocol.experience.SCHEMES``), ``history_bound`` (the thesis's 2T symbols),
``measure`` (the whole report: an untrained and a learned policy),
``sweep`` (own-experience bytes per message against the episode length T),
``format_table`` and ``plot_sweep``; for a real zenoh run, ``read_wire``
(every process's ``protocol.wire_count`` file), ``sealed_sent_per_episode``
(the run's bytes on the wire per episode), ``memory_counts`` (the same
run replayed on ``coordinator.simulation.memory_stack.MemoryStack``, every link
counted), ``wire_report`` and ``format_wire``; ``bandwidth_study`` and
``wire_study`` (each written to a JSON file: the whole of ``dgaps
bandwidth`` and of ``dgaps bandwidth --run``). ``coordinator.cli.bandwidth``
is the command line; docs/how-to/bandwidth.md says what is counted where.

What is counted: every message the real exchange cores
(``module_node.cores.make_core``) and the coordinator's clock put on a
link of ``coordinator.simulation.memory_bus.Bus``, one per (sender, receiver) pair, at
the lattice configuration the episode ended in. A message that carries
experience (``ExperienceShare``, ``Flood``, ``Gossip``) is priced in every
scheme: its counters re-encoded in dense, sparse and rle, and, when they are
a module's own integer episode counters (agree-rc's round 0, every flood
message), the origin module's (o, a) history in history and sorted too.
Averaged (fractional) counters have no history, so those two schemes are
undefined for them. The whole message on the wire is the msgpack envelope
around the rle payload the cores really sent.
"""

import itertools
import json
import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from coordinator import results
from coordinator.engine import wire_bytes
from coordinator.engine.local import grid_origin, initial_state, play_episode, run_local
from coordinator.analysis.errors import AnalysisError
from coordinator.analysis.evaluation import policy_tables
from coordinator.core.exchange_clock import clock_for
from coordinator.physics.lattice import Lattice
from coordinator.simulation.memory_bus import BUS_TIMING, Bus, exchange
from coordinator.simulation.memory_stack import MemoryStack, untimed_config
from protocol.streams import evaluation_streams, gossip_stream
from module_node.cores import make_core
from module_node.exchange import Outbox
from protocol.messages import COORDINATOR_ID
from module_node.gaps import Schedule
from protocol import experience, files
from protocol import messages as m
from protocol import wire_count
from protocol.constants import VIRTUAL_GOSSIP_INTERVAL
from scenarios.conditions import CONDITIONS, ConditionName as C
from scenarios.loader import Scenario, ScenarioError, load, replace, shown_source

TIME_ORDER_SCHEMES = ("history", "sorted")
"""Schemes that need a module's own (o, a) history: undefined for averaged counters."""
MEASURED_EXCHANGES = (C.AGREE_RC, C.AGREE_END, C.FLOOD_ID, C.GOSSIP)
"""The conditions whose modules exchange at an episode's end (the table's), in the report's order; the parameter
conditions' reward stage is agree-end's, and their parameter shares are counted by the engine (``wire_bytes``)."""
SWEEP_STEPS = (10, 25, 50, 100, 200)
"""Episode lengths T of the bytes-against-T sweep."""

_EMPTY = experience.encode(np.zeros(experience.TABLE_SHAPE), "sparse")


# ---------------------------------------------------------------------------
# Counting at the transport


def _bin_header(length: int) -> int:
    """Bytes of msgpack's bin8 / bin16 / bin32 header for a payload of ``length`` bytes."""
    return 2 if length < 2**8 else 3 if length < 2**16 else 5


def wire_size(msg: m.Message) -> int:
    """len(protocol.messages.encode(msg)), without decoding the experience payload to validate it.

    The envelope is encoded for real around a 3-byte placeholder payload and
    the placeholder's bin field is swapped for the real one's length: the
    payload, as the cores made it, was already validated by its receivers.
    """
    payload = getattr(msg, "experience", None)
    if payload is None:
        return len(m.encode(msg))
    data = _bytes(payload)
    stub = len(m.encode(msgspec.structs.replace(msg, experience=_EMPTY)))
    return stub - _bin_header(len(_EMPTY)) - len(_EMPTY) + _bin_header(len(data)) + len(data)


def _bytes(payload) -> bytes:
    """The bytes of an experience field (a Payload, or plain bytes in a message built in memory)."""
    return payload.data if isinstance(payload, experience.Payload) else payload


@dataclass(frozen=True, slots=True)
class Sent:
    """One message put on one link."""

    src: int
    """Sending module id, or COORDINATOR_ID."""
    dst: int
    """Receiving module id, or COORDINATOR_ID."""
    msg: m.Message
    """The message."""
    wire: int
    """Its msgpack bytes on the wire."""


class CountingBus(Bus):
    """The in-memory bus, passing message objects, with a log of what it carried and its wire size.

    Messages cross as objects (``wire=False``): the receiving cores still
    decode every experience payload, and ``wire_size`` gives the bytes the
    encoded message would take, so the count is exact without paying for
    msgpack validation of every copy.
    """

    def __init__(self, seed: int = 0, *, clock_first: bool = False):
        super().__init__(seed, clock_first=clock_first, wire=False)
        self.log: list[Sent] = []
        """Every message sent since the log was last cleared."""
        self._sizes: dict[int, tuple[m.Message, int]] = {}

    def send(self, src: int, outbox: Outbox) -> None:
        for dst, msg in outbox:
            # A core sends one message object to all its partners: size it once.
            held = self._sizes.get(id(msg))
            if held is None or held[0] is not msg:
                held = (msg, wire_size(msg))
                self._sizes[id(msg)] = held
            self.log.append(Sent(src, dst, msg, held[1]))
        super().send(src, outbox)

    def clear(self) -> None:
        self.log.clear()
        self._sizes.clear()


# ---------------------------------------------------------------------------
# Episodes of a policy


@dataclass(frozen=True, slots=True)
class PlayedEpisode:
    """One sampled episode: what every module did and where the robot ended."""

    history: np.ndarray
    """N x T x 2: module i's (o_t, a_t) rows."""
    counts: np.ndarray
    """N x 256 x 9: every module's own episode counters."""
    rewards: np.ndarray
    """N: every module's own reward R_i (its x displacement)."""
    lattice: Lattice
    """The configuration at the episode's end, where the exchange runs."""


def play_sample(scenario: Scenario, theta: np.ndarray, beta: float, *, seed: int, episode: int) -> PlayedEpisode:
    """Sampled episode ``episode`` of a policy (256 x 9 shared, or N x 256 x 9).

    It draws from ``evaluation_streams(seed, 0, episode, N)``, T steps (the
    first T draws of test trial ``episode``), so it never reuses a learning draw.
    """
    n, width, steps = scenario.robot.modules, scenario.robot.width, scenario.episode.steps
    ground = scenario.robot.ground
    tables, shared = policy_tables(theta, n)
    grid, pos = initial_state(n, width, steps, ground)
    start = pos.copy()
    mod_rngs, coord_rng = evaluation_streams(seed, 0, episode, n)
    u_dec = np.stack([r.random(steps) for r in mod_rngs])
    u_perm = coord_rng.random(steps * n).reshape(steps, n)
    hist_o = np.zeros((n, steps), dtype=np.int64)
    hist_a = np.zeros((n, steps), dtype=np.int64)
    play_episode(grid, pos, tables, shared, beta, scenario.episode.schedule == "synchronous", u_dec, u_perm,
                 hist_o, hist_a, np.ones(n, dtype=np.bool_))
    history = np.stack([hist_o, hist_a], axis=2)
    counts = np.stack([experience.counts_from_history(h) for h in history])
    cells = pos - grid_origin(steps, ground)
    return PlayedEpisode(history=history, counts=counts, rewards=(pos - start)[:, 0].astype(np.float64),
                         lattice=Lattice([tuple(c) for c in cells], ground=ground))


# ---------------------------------------------------------------------------
# Measuring one exchange condition


def stats(values: Sequence[float]) -> dict | None:
    """{n, mean, median, max} of values (None if there are none)."""
    if len(values) == 0:
        return None
    a = np.asarray(values, dtype=np.float64)
    return {"n": int(a.size), "mean": float(a.mean()), "median": float(np.median(a)), "max": float(a.max())}


def history_bound(steps: int) -> dict:
    """The thesis's size of a history message: 2T symbols, in bytes two ways, and the history codec's size."""
    return {
        "symbols": 2 * steps,
        "bytes_at_8_bits_per_symbol": 2 * steps,
        "bytes_packed": math.ceil(12 * steps / 8),  # 8-bit o + 4-bit a per decision
        "history_payload": experience.cost("history", np.zeros((steps, 2), dtype=np.int64)),
    }


def _origin(msg: m.Message) -> int:
    return msg.origin if isinstance(msg, m.Flood) else msg.sender


class _Pricer:
    """Every scheme's payload size for the experience of one episode's messages."""

    def __init__(self, played: PlayedEpisode):
        self.played = played
        self._tables: dict[bytes, tuple[np.ndarray, dict[str, int]]] = {}
        self._own: dict[int, dict[str, int]] = {}

    def price(self, msg: m.Message) -> tuple[bool, dict[str, int | None]]:
        """(carries its origin's own counters?, scheme -> payload bytes, None where undefined)."""
        payload = _bytes(msg.experience)
        held = self._tables.get(payload)
        if held is None:
            table = m.experience_of(msg)
            sizes = {s: (len(payload) if experience.scheme_of(payload) == s else experience.cost(s, table))
                     for s in experience.SCHEMES if s not in TIME_ORDER_SCHEMES}
            held = self._tables[payload] = (table, sizes)
        table, sizes = held
        origin = _origin(msg)
        own = np.array_equal(table, self.played.counts[origin])
        if not own:
            return False, {**sizes, **dict.fromkeys(TIME_ORDER_SCHEMES)}
        if origin not in self._own:
            self._own[origin] = {s: experience.cost(s, self.played.history[origin]) for s in TIME_ORDER_SCHEMES}
        return True, {**sizes, **self._own[origin]}


def measure_exchange(scenario: Scenario, condition: str, played: Sequence[PlayedEpisode], *, seed: int = 0,
                     progress: Callable[[int], None] | None = None) -> dict:
    """Run ``condition``'s exchange after every played episode over a CountingBus; bytes counted.

    Returns rounds per episode, messages per episode by kind, payload bytes
    per experience message (own counters and averaged ones apart) and per
    module per episode for every scheme, and wire bytes per experience
    message, per module per episode (all it sends) and of the coordinator's
    ticks per episode.
    """
    if condition not in MEASURED_EXCHANGES:
        raise AnalysisError(f"cannot measure {condition!r} (known: {', '.join(MEASURED_EXCHANGES)})")
    n = scenario.robot.modules
    ag = scenario.agreement
    cores = {i: make_core(condition, i, ag, gossip_rng=gossip_stream(seed, 0, i), gossip_interval=VIRTUAL_GOSSIP_INTERVAL,
                          steps=scenario.episode.steps)
             for i in range(n)}
    clock = clock_for(condition, ag, BUS_TIMING)
    # flood-id: ticks first, so rounds match the engine's count (docs/explanation/agreement.md).
    bus = CountingBus(seed, clock_first=CONDITIONS[condition].clock == "flood")
    payload = {s: {"own": [], "averaged": []} for s in experience.SCHEMES}
    per_module = {s: [] for s in experience.SCHEMES}
    wire_message, wire_module, wire_coordinator, rounds = [], [], [], []
    kinds: Counter[str] = Counter()
    for e, ep in enumerate(played):
        bus.clear()
        exchange(bus, cores, clock, e, ep.lattice, ep.rewards, ep.counts)
        rounds.append(clock.rounds)
        pricer = _Pricer(ep)
        totals = {s: np.zeros(n) for s in experience.SCHEMES}
        defined = {s: np.ones(n, dtype=bool) for s in experience.SCHEMES}
        sent_wire = np.zeros(n)
        coordinator = 0
        for sent in bus.log:
            kinds[sent.msg.kind] += 1
            if sent.src == COORDINATOR_ID:
                coordinator += sent.wire
                continue
            sent_wire[sent.src] += sent.wire
            if getattr(sent.msg, "experience", None) is None:
                continue
            wire_message.append(sent.wire)
            own, sizes = pricer.price(sent.msg)
            for s, size in sizes.items():
                if size is None:
                    defined[s][sent.src] = False
                    continue
                payload[s]["own" if own else "averaged"].append(size)
                totals[s][sent.src] += size
        for s in experience.SCHEMES:
            per_module[s] += [float(v) if ok else None for v, ok in zip(totals[s], defined[s])]
        wire_module += list(sent_wire)
        wire_coordinator.append(coordinator)
        if progress is not None:
            progress(1)
    episodes = len(played)
    carries = any(payload[s]["own"] or payload[s]["averaged"] for s in experience.SCHEMES)
    return {
        "condition": condition,
        "episodes": episodes,
        "rounds": stats(rounds),
        "messages_per_episode": {k: v / episodes for k, v in sorted(kinds.items())},
        "payload": {
            s: {
                "own": stats(payload[s]["own"]),
                "averaged": stats(payload[s]["averaged"]),
                "per_module_episode": (stats(per_module[s]) if all(v is not None for v in per_module[s]) else None),
            }
            for s in experience.SCHEMES
        } if carries else None,
        "wire": {
            "experience_message": stats(wire_message),
            "per_module_episode": stats(wire_module),
            "coordinator_per_episode": stats(wire_coordinator),
        },
        "rejected": sum(sum(c.rejected.values()) for c in cores.values()),
    }


# ---------------------------------------------------------------------------
# The report: an untrained and a learned policy


def _policy_summary(name: str, played: Sequence[PlayedEpisode], beta: float, **extra) -> dict:
    distinct = [len(np.unique(h[:, 0])) for ep in played for h in ep.history]
    return {
        "name": name,
        "beta": beta,
        **extra,
        "sample_episodes": len(played),
        "mean_dx": float(np.mean([ep.rewards.mean() for ep in played])),
        "distinct_observations": stats(distinct),
    }


def measure(scenario: Scenario, *, condition: str = C.CENTRAL, episodes: int = 20000, sample: int = 20,
            seed: int = 0, exchanges: Iterable[str] = MEASURED_EXCHANGES,
            train_progress: Callable[[np.ndarray], None] | None = None,
            exchange_progress: Callable[[int], None] | None = None) -> dict:
    """The bandwidth report of ``scenario``: untrained (theta = 0) and after ``episodes`` of ``condition``.

    ``sample`` episodes of each policy are played and each of ``exchanges``
    run after every one of them. The learned policy is the run's final theta
    (per module, or central's one table for every module), played with the
    beta of the episode after training.
    """
    exchanges = tuple(exchanges)
    n = scenario.robot.modules
    lr = scenario.learning
    trained = run_local(scenario, condition, seed=seed, run=0, episodes=episodes, progress=train_progress)
    policies = [
        ("untrained", np.zeros((n, *experience.TABLE_SHAPE)), lr.beta_start, {}),
        ("learned", trained.theta, Schedule(lr.beta_start, lr.beta_end, lr.beta_decay)(episodes),
         {"condition": condition, "episodes": episodes,
          "final_smoothed_dx": float(results.smoothed(trained.dx)[-1])}),
    ]
    out = []
    for name, theta, beta, extra in policies:
        played = [play_sample(scenario, theta, beta, seed=seed, episode=k) for k in range(sample)]
        summary = _policy_summary(name, played, beta, **extra)
        summary["exchanges"] = [measure_exchange(scenario, c, played, seed=seed, progress=exchange_progress)
                                for c in exchanges]
        out.append(summary)
    return {
        "scenario": scenario.scenario.name,
        "scenario_file": shown_source(scenario.source),
        "modules": n,
        "steps": scenario.episode.steps,
        "seed": seed,
        "bound": history_bound(scenario.episode.steps),
        "policies": out,
    }


def sweep(scenario: Scenario, steps: Iterable[int] = SWEEP_STEPS, *, sample: int = 20, seed: int = 0) -> dict:
    """Payload bytes per own-experience message against T, untrained policy, every scheme.

    These are agree-rc's round-0 messages (one round: max_rounds = 1), each
    module's own counters of a T-step episode, sent to every face neighbour.
    """
    out = {"scenario": scenario.scenario.name, "modules": scenario.robot.modules, "sample_episodes": sample,
           "steps": [], "bound_bytes_packed": [], "bound_bytes_at_8_bits_per_symbol": [],
           **{s: [] for s in experience.SCHEMES}}
    for t in steps:
        s = replace(replace(scenario, "episode", steps=t), "agreement", max_rounds=1)
        theta = np.zeros(experience.TABLE_SHAPE)
        played = [play_sample(s, theta, s.learning.beta_start, seed=seed, episode=k) for k in range(sample)]
        got = measure_exchange(s, C.AGREE_RC, played, seed=seed)
        bound = history_bound(t)
        out["steps"].append(t)
        out["bound_bytes_packed"].append(bound["bytes_packed"])
        out["bound_bytes_at_8_bits_per_symbol"].append(bound["bytes_at_8_bits_per_symbol"])
        for scheme in experience.SCHEMES:
            out[scheme].append(got["payload"][scheme]["own"])
    return out


# ---------------------------------------------------------------------------
# Output

_STAT_KEYS = ("mean", "median", "max")
_GROUPS = (("own", "own counters"), ("averaged", "averaged counters"),
           ("per_module_episode", "per module per episode"))


def _cells(st: dict | None) -> list[str]:
    if st is None:
        return ["-"] * 3
    return [f"{st['mean']:.1f}", f"{st['median']:.1f}", f"{st['max']:.0f}"]


def _count(st: dict | None, key: str = "n") -> int:
    return 0 if st is None else st[key]


def format_exchange(ex: dict) -> list[str]:
    rounds = ex["rounds"]
    msgs = ", ".join(f"{v:.1f} {k}" for k, v in ex["messages_per_episode"].items())
    lines = ["", f"{ex['condition']}: {rounds['mean']:.1f} rounds per episode (median {rounds['median']:.1f}, "
             f"max {rounds['max']:.0f}); messages per episode: {msgs}"]
    if ex["payload"] is not None:
        p = ex["payload"]
        name_w, cell_w = 8, 10
        head = [f"{'':{name_w}}"]
        for key, label in _GROUPS:
            n = max(_count(p[s][key]) for s in experience.SCHEMES)
            head.append(f"{label + ' (n ' + str(n) + ')':>{3 * cell_w + 2}}")
        lines.append("payload bytes per message / per module-episode")
        lines.append("  ".join(head))
        lines.append("  ".join([f"{'scheme':{name_w}}"] + [" ".join(f"{k:>{cell_w}}" for k in _STAT_KEYS)] * 3))
        for s in experience.SCHEMES:
            row = [f"{s:{name_w}}"] + [" ".join(f"{c:>{cell_w}}" for c in _cells(p[s][key])) for key, _ in _GROUPS]
            lines.append("  ".join(row))
        lines.append("history, sorted: only for a module's own integer counters (they need its (o, a) history); "
                         "averaged (fractional) counters: dense, sparse, rle only")
    w = ex["wire"]
    wire = [("per module per episode (all it sends)", w["per_module_episode"]),
            ("coordinator's ticks per episode", w["coordinator_per_episode"])]
    if w["experience_message"] is not None:
        wire.insert(0, ("per experience message (rle payload)", w["experience_message"]))
    lines.append(f"{'wire bytes (whole msgpack message)':40}" + " ".join(f"{k:>10}" for k in _STAT_KEYS))
    lines += [f"  {label:38}" + " ".join(f"{c:>10}" for c in _cells(st)) for label, st in wire]
    return lines


def format_table(report: dict) -> str:
    b = report["bound"]
    lines = [
        f"{report['scenario']}: {report['modules']} modules, T = {report['steps']} decisions per module and episode, "
        f"seed {report['seed']}",
        f"the thesis's bound for a history message: 2T = {b['symbols']} symbols = {b['bytes_at_8_bits_per_symbol']} bytes "
        f"at 8 bits a symbol, {b['bytes_packed']} bytes at 8-bit o + 4-bit a "
        f"(the history codec: {b['history_payload']} bytes with its tag and length)",
    ]
    for pol in report["policies"]:
        d = pol["distinct_observations"]
        if pol["name"] == "untrained":
            what = "untrained (theta = 0)"
        else:
            what = (f"after {pol['episodes']} episodes of {pol['condition']} "
                    f"(final smoothed dx {pol['final_smoothed_dx']:.2f})")
        lines += ["", f"== {what}: beta {pol['beta']:.3g}, {pol['sample_episodes']} sampled episodes, "
                      f"mean dx {pol['mean_dx']:.2f}, distinct observations per module-episode "
                      f"{d['mean']:.1f} (median {d['median']:.1f}, max {d['max']:.0f})"]
        for ex in pol["exchanges"]:
            lines += format_exchange(ex)
    return "\n".join(lines)


def plot_sweep(data: dict, path) -> None:
    """Bytes per own-experience message against T, one line per scheme, and the 2T bounds."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    t = data["steps"]
    for s in experience.SCHEMES:
        means = [st["mean"] for st in data[s]]
        ax.plot(t, means, marker="o", label=s)
    ax.plot(t, data["bound_bytes_at_8_bits_per_symbol"], "k--", lw=1, label="2T symbols, 8 bits each")
    ax.plot(t, data["bound_bytes_packed"], "k:", lw=1, label="2T symbols, 8-bit o + 4-bit a")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(t, [str(v) for v in t])
    ax.set_xlabel("episode length T (decisions per module)")
    ax.set_ylabel("payload bytes per message (mean)")
    ax.set_title(f"{data['scenario']}, {data['modules']} modules, untrained policy: own experience per exchange "
                 f"message ({data['sample_episodes']} episodes per T)", fontsize=8)
    ax.legend(fontsize=7)
    ax.grid(True, which="both", lw=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


# ---------------------------------------------------------------------------
# A real zenoh run's counts, beside the same run in memory

DIRECTIONS = ("sent", "received")


def wire_dirs(path: Path) -> list[Path]:
    """The run directories under path that hold wire counts (path itself if it is one)."""
    path = Path(path)
    if (path / wire_count.WIRE_DIR).is_dir():
        return [path]
    found = sorted((p for p in path.glob("run-*") if (p / wire_count.WIRE_DIR).is_dir()),
                   key=lambda p: int(p.name.removeprefix("run-")) if p.name.removeprefix("run-").isdigit() else -1)
    if not found:
        raise AnalysisError(f"{path}: no wire counts (a zenoh run's run-<r>/{wire_count.WIRE_DIR}/ folder) in it")
    return found


def read_wire(run_dir: Path) -> dict:
    """Every process's wire file of one zenoh run directory: {"header": the coordinator's, "processes": {name: rows}}."""
    folder = Path(run_dir) / wire_count.WIRE_DIR
    coordinator = wire_count.wire_file(run_dir, None)
    if not coordinator.is_file():
        raise AnalysisError(f"{coordinator} is missing (the coordinator writes it when it stops)")
    processes = {}
    try:
        header = wire_count.read(coordinator)
        for path in sorted(folder.glob("*.json")):
            processes[path.stem] = wire_count.read(path)["rows"]
    except ValueError as exc:
        raise AnalysisError(str(exc)) from None
    for key in ("condition", "seed", "run"):
        if key not in header:
            raise AnalysisError(f"{coordinator}: no {key!r} in its header")
    return {"header": {k: v for k, v in header.items() if k != "rows"}, "processes": processes}


class _CountingStack(MemoryStack):
    """The in-memory run, counting every message it puts on a link: (sender, episode, kind) -> [messages, bytes]."""

    def __init__(self, *args, **kw):
        self.links_log: dict[tuple[int, int, str], list[int]] = {}
        super().__init__(*args, **kw)

    def _put(self, src: int, dst: int, msg: m.Message) -> None:
        super()._put(src, dst, msg)
        link = self.links.get((src, dst))
        if link:
            row = self.links_log.setdefault((src, getattr(msg, "episode", wire_count.NO_EPISODE), msg.kind), [0, 0])
            row[0] += 1
            row[1] += len(link[-1])


def memory_counts(scenario: Scenario, condition: str, seed: int, run: int) -> dict[tuple[int, int, str], list[int]]:
    """The same run in memory (``MemoryStack``): messages and encoded bytes per (sender, episode, kind), link by link."""
    stack = _CountingStack(untimed_config(scenario, condition, seed=seed, run=run), seed=seed,
                           clock_first=CONDITIONS[condition].clock == "flood")
    stack.run()
    return stack.links_log


def wire_by_kind(rows, direction: str) -> dict[str, list[int]]:
    """Wire rows ('sent' or 'received') summed by kind: kind -> [messages, payload bytes, sealed bytes]."""
    out: dict[str, list[int]] = {}
    for r in rows:
        if r["direction"] == direction:
            t = out.setdefault(r["kind"], [0, 0, 0])
            t[0] += r["messages"]
            t[1] += r["payload_bytes"]
            t[2] += r["sealed_bytes"]
    return out


def sealed_sent_per_episode(run_dir: Path, episodes: Sequence[int]) -> np.ndarray | None:
    """Sealed bytes every process of a zenoh run put on the wire in each of `episodes` (None: no wire counts).

    A message counts in its own ``episode`` field's episode; Hello, Bye and
    Shutdown (``NO_EPISODE``) in none.
    """
    if not (Path(run_dir) / wire_count.WIRE_DIR).is_dir():
        return None
    sums: Counter[int] = Counter()
    for r in itertools.chain.from_iterable(read_wire(run_dir)["processes"].values()):
        if r["direction"] == "sent":
            sums[r["episode"]] += r["sealed_bytes"]
    return np.array([sums[int(e)] for e in episodes], dtype=np.int64)


def exchange_delivered_per_episode(run_dir: Path, episodes: int) -> np.ndarray:
    """Payload bytes of the exchange's messages every process of a zenoh run took off the wire, per episode.

    The kinds are ``coordinator.engine.wire_bytes.EXCHANGE_KINDS`` and a
    message counts once per delivery: what the engine's ``RunResult.wire``
    counts for the same run.
    """
    sums: Counter[int] = Counter()
    for r in itertools.chain.from_iterable(read_wire(run_dir)["processes"].values()):
        if r["direction"] == "received" and r["kind"] in wire_bytes.EXCHANGE_KINDS:
            sums[r["episode"]] += r["payload_bytes"]
    return np.array([sums[e] for e in range(episodes)], dtype=np.int64)


def wire_report(run_dir: Path, *, memory: bool = True) -> dict:
    """One zenoh run's wire counts by kind and per module-episode, beside the same run in memory.

    ``received`` sums every process's deliveries (a broadcast counted once
    per receiver), comparable with the in-memory links; ``sent`` sums the
    puts (a broadcast once). memory: replay the run in memory (loss and
    duplication as the modules drew them; not for scheduled faults, delay
    or reordering, which the in-memory stack cannot play). ``engine``: the
    exchange's bytes per module per episode as delivered, beside the fast
    engine's count of the same run (``coordinator.engine.wire_bytes``; not
    for a run with faults or loss, which the engine does not play).
    """
    got = read_wire(run_dir)
    header = got["header"]
    try:
        scenario = load(Path(run_dir) / "scenario.toml")
    except (ScenarioError, OSError) as exc:
        raise AnalysisError(f"{run_dir}/scenario.toml: {exc}") from None
    procs = got["processes"]
    n, episodes = scenario.robot.modules, scenario.episode.episodes
    kinds: dict[str, dict] = {}
    for direction in DIRECTIONS:
        for kind, sums in wire_by_kind(itertools.chain.from_iterable(procs.values()), direction).items():
            kinds.setdefault(kind, {d: [0, 0, 0] for d in DIRECTIONS})[direction] = sums
    module_sent = [sum(r["payload_bytes"] for r in procs.get(f"module-{i}", ()) if r["direction"] == "sent")
                   for i in range(n)]
    module_sealed = [sum(r["sealed_bytes"] for r in procs.get(f"module-{i}", ()) if r["direction"] == "sent")
                     for i in range(n)]
    report = {
        "run_dir": str(run_dir), "condition": header["condition"], "seed": header["seed"], "run": header["run"],
        "modules": n, "episodes": episodes, "processes": sorted(procs),
        "kinds": {k: {d: dict(zip(("messages", "payload_bytes", "sealed_bytes"), v[d])) for d in DIRECTIONS}
                  for k, v in sorted(kinds.items())},
        "module_sent_per_episode": {"payload": stats([b / episodes for b in module_sent]),
                                    "sealed": stats([b / episodes for b in module_sealed])},
        "memory": None,
        "memory_skipped": None,
        "engine": None,
    }
    f = scenario.faults
    if not (f.events or f.loss or f.duplicate or f.delay_ms or f.reorder):
        delivered = exchange_delivered_per_episode(run_dir, episodes)
        counted = run_local(scenario, header["condition"], seed=header["seed"], run=header["run"]).wire
        report["engine"] = {"delivered": float(delivered.mean() / n), "counted": float(counted.mean() / n),
                            "episodes_equal": int((delivered == counted).sum())}
    if not memory:
        report["memory_skipped"] = "not asked for"
    elif scenario.faults.events or scenario.faults.delay_ms or scenario.faults.reorder:
        report["memory_skipped"] = ("the scenario has scheduled faults, delay or reordering, which the in-memory "
                                    "stack does not play")
    else:
        log = memory_counts(scenario, header["condition"], header["seed"], header["run"])
        mem_kinds: dict[str, list[int]] = {}
        sent = np.zeros(n)
        for (src, _, kind), (msgs, size) in log.items():
            t = mem_kinds.setdefault(kind, [0, 0])
            t[0] += msgs
            t[1] += size
            if src != COORDINATOR_ID:
                sent[src] += size
        report["memory"] = {"kinds": {k: {"messages": v[0], "payload_bytes": v[1]} for k, v in sorted(mem_kinds.items())},
                            "module_sent_per_episode": stats(list(sent / episodes))}
    return report


def format_wire(report: dict) -> str:
    """The wire report as a table: per kind, zenoh's puts and deliveries beside the in-memory links."""
    mem = report["memory"]
    lines = [f"{report['run_dir']}: {report['condition']}, {report['modules']} modules, {report['episodes']} episodes, "
             f"seed {report['seed']}, run {report['run']} ({len(report['processes'])} wire files)",
             f"{'kind':<18} {'puts':>8} {'sealed B':>11} {'received':>9} {'payload B':>11} {'sealed B':>11}"
             f" {'memory msgs':>12} {'memory B':>11} {'wire/mem':>9}"]
    kinds = sorted(set(report["kinds"]) | set(mem["kinds"] if mem else ()))
    for kind in kinds:
        z = report["kinds"].get(kind, {d: {"messages": 0, "payload_bytes": 0, "sealed_bytes": 0} for d in DIRECTIONS})
        s, r = z["sent"], z["received"]
        cells = [f"{kind:<18}", f"{s['messages']:8d}", f"{s['sealed_bytes']:11d}", f"{r['messages']:9d}",
                 f"{r['payload_bytes']:11d}", f"{r['sealed_bytes']:11d}"]
        if mem is not None:
            mk = mem["kinds"].get(kind, {"messages": 0, "payload_bytes": 0})
            ratio = f"{r['payload_bytes'] / mk['payload_bytes']:9.3f}" if mk["payload_bytes"] else f"{'-':>9}"
            cells += [f"{mk['messages']:12d}", f"{mk['payload_bytes']:11d}", ratio]
        lines.append(" ".join(cells))
    per = report["module_sent_per_episode"]
    lines.append(f"a module sends per episode (all kinds): payload mean {per['payload']['mean']:.0f} B "
                 f"(max {per['payload']['max']:.0f}), sealed mean {per['sealed']['mean']:.0f} B"
                 + ("" if mem is None else f"; in memory mean {mem['module_sent_per_episode']['mean']:.0f} B "
                                          f"(max {mem['module_sent_per_episode']['max']:.0f})"))
    if mem is None:
        lines.append(f"in memory: {report['memory_skipped']}")
    eng = report.get("engine")
    if eng is not None:
        lines.append(f"the exchange per module per episode: delivered {eng['delivered']:.0f} B, the engine's count "
                     f"{eng['counted']:.0f} B (ratio {eng['delivered'] / eng['counted'] if eng['counted'] else 1:.4f}; "
                     f"equal in {eng['episodes_equal']} of {report['episodes']} episodes)")
    lines.append("puts: what zenoh was given (a broadcast once); received: every delivery (a broadcast once per "
                 "module), the in-memory links' count; payload: the message, sealed: with its envelope")
    return "\n".join(lines)


def _write_json(path: Path, value) -> str:
    """value as indented JSON in path (its directory made), the text returned."""
    text = json.dumps(value, indent=1)
    path.parent.mkdir(parents=True, exist_ok=True)
    files.atomic_write_bytes(path, (text + "\n").encode())
    return text


def bandwidth_study(scenario: Scenario, *, condition: str, episodes: int, sample: int, seed: int,
                    exchanges: Sequence[str], report_file: Path, plot_file: Path,
                    train_progress: Callable | None = None, exchange_progress: Callable | None = None) -> dict:
    """``measure`` and ``sweep`` as one report, written to report_file, the sweep plotted to plot_file."""
    report = measure(scenario, condition=condition, episodes=episodes, sample=sample, seed=seed, exchanges=exchanges,
                     train_progress=train_progress, exchange_progress=exchange_progress)
    report["sweep"] = sweep(scenario, sample=sample, seed=seed)
    _write_json(report_file, report)
    plot_sweep(report["sweep"], plot_file)
    return report


def wire_study(run: Path, wire_file: Path, *, memory: bool = True, say: Callable[[str], None] = lambda text: None
               ) -> list[dict]:
    """Every run directory's wire report under run (DIR or DIR/run-<r>), written to wire_file as one list."""
    dirs = wire_dirs(run)
    reports = []
    for d in dirs:
        if len(dirs) > 1 or memory:
            say(f"{d}: {'reading, and replaying the run in memory' if memory else 'reading'}...")
        reports.append(wire_report(d, memory=memory))
    _write_json(wire_file, reports)
    return reports
