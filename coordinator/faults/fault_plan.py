"""A run's faults, resolved: which module, which episode and step, for how long.

Core objects: ``PlannedFault`` (one fault with every random choice made),
``plan`` (the scenario's ``[faults]`` events resolved with the run's fault
stream, ``protocol.streams.fault_stream``) and ``FaultScript`` (the plan as
the coordinator executes it: due, undone, cut off, done). Random fields are drawn in event
order, module then episode then step, so the same seed gives the same plan.
A step of T (the episode's length) means the episode's end: after its moves,
when the end-of-episode exchange starts (docs/explanation/faults.md).
"""

from dataclasses import dataclass

from protocol.streams import fault_stream
from scenarios.loader import Faults

PROCESS_FAULTS = ("kill", "hang", "kill-coordinator")
"""Fault kinds the launcher carries out (signals, restarts)."""


@dataclass(frozen=True, slots=True)
class PlannedFault:
    kind: str
    """'kill', 'hang', 'partition', 'kill-coordinator' or 'lie'."""
    module: int
    """The module killed, hung or lying (-1 for partition and kill-coordinator)."""
    episode: int
    """Episode in which it happens."""
    step: int
    """Time step of that episode at which it happens (T: at the episode's end, when its exchange starts)."""
    until: int | None
    """Episode at which it is undone (restart, SIGCONT, partition healed); None = never."""
    group: tuple[int, ...] = ()
    """partition: the modules cut off from the rest."""
    what: str = ""
    """lie: what the module shares (the module carries its lie out itself; module_node.lies)."""

    def to_dict(self) -> dict:
        return {"kind": self.kind, "module": self.module, "episode": self.episode, "step": self.step,
                "until": self.until, "group": list(self.group), **({"what": self.what} if self.what else {})}


def plan(faults: Faults, seed: int, run: int, modules: int, episodes: int, steps: int) -> list[PlannedFault]:
    """Resolve the events; raises ValueError for an event that cannot happen in this run."""
    rng = fault_stream(seed, run)
    out = []
    for k, e in enumerate(faults.events):
        per_module = e.kind in ("kill", "hang", "lie")
        module = e.module
        if per_module and module < 0:
            module = int(rng.integers(modules))
        episode = e.episode if e.episode >= 0 else int(rng.integers(1, max(2, episodes)))
        # A lie takes effect when its episode's exchange starts (step T); it draws nothing.
        step = e.step if e.step >= 0 else steps if e.kind == "lie" else int(rng.integers(steps))
        if per_module and module >= modules:
            raise ValueError(f"faults.events[{k}].module = {module}: the robot has modules 0..{modules - 1}")
        if episode >= episodes:
            raise ValueError(f"faults.events[{k}].episode = {episode}: the run has episodes 0..{episodes - 1}")
        if step > steps:
            raise ValueError(f"faults.events[{k}].step = {step}: an episode has steps 0..{steps - 1} "
                             f"(and {steps} for its end)")
        bad = [g for g in e.group if g >= modules]
        if bad:
            raise ValueError(f"faults.events[{k}].group: no module {bad[0]} in a robot of {modules}")
        out.append(PlannedFault(
            kind=e.kind, module=module if per_module else -1, episode=episode, step=step,
            until=episode + e.duration if e.duration > 0 else None, group=tuple(e.group), what=e.what,
        ))
    return out


class FaultScript:
    """The plan as the coordinator executes it: what is due when, what is done, who is cut off."""

    def __init__(self, plan):
        self.plan = tuple(plan)
        self.done: set[int] = set()
        """Indices of the faults already carried out (or skipped)."""

    @property
    def needs_launcher(self) -> bool:
        """Some fault acts on processes (kill, hang, kill-coordinator): only a launcher can do it."""
        return any(f.kind in PROCESS_FAULTS for f in self.plan)

    def due(self, episode: int, step: int) -> list[tuple[int, PlannedFault]]:
        """The faults not yet done planned for this episode and step (step T: the episode's end); now done."""
        out = [(k, f) for k, f in enumerate(self.plan) if (f.episode, f.step) == (episode, step) and k not in self.done]
        self.done.update(k for k, _ in out)
        return out

    def undone_at(self, episode: int) -> list[tuple[int, PlannedFault]]:
        """The faults undone at the start of this episode (restart, continue, heal)."""
        return [(k, f) for k, f in enumerate(self.plan) if f.until == episode and f.kind not in ("kill-coordinator", "lie")]

    def cut(self, episode: int, step: int) -> frozenset:
        """The modules cut off by a partition active at this episode and step."""
        cut: set[int] = set()
        for f in self.plan:
            if f.kind == "partition" and (f.episode, f.step) <= (episode, step) and (f.until is None or episode < f.until):
                cut |= set(f.group)
        return frozenset(cut)

    def resume(self, episodes_done: int, events: list[dict]) -> None:
        """A resumed run: what was due before its first episode is done, and a coordinator kill never twice."""
        self.done = {k for k, f in enumerate(self.plan) if (f.episode, f.step) < (episodes_done, 0)}
        self.done |= {ev["fault"] for ev in events if ev.get("kind") == "kill-coordinator" and ev.get("fault") is not None}

    def report(self, events: list[dict], lost_at_end: list[int], round_timeouts: dict, notes: dict) -> dict:
        """faults.json: the plan, what happened, the rounds closed by a timeout, the modules' impairment and origins."""
        impair = {str(i): n["impairment"] for i, n in notes.items() if "impairment" in n}
        return {"plan": [f.to_dict() for f in self.plan], "events": events, "lost_at_end": lost_at_end,
                "impairment": impair, "round_timeouts": {str(e): n for e, n in sorted(round_timeouts.items())},
                "origins": {str(i): n["origin"] for i, n in notes.items() if n.get("origin")}}
