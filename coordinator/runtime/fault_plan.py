"""A run's faults, resolved: which module, which episode and step, for how long.

Core objects: ``PlannedFault`` (one fault with every random choice made) and
``plan`` (the scenario's ``[faults]`` events resolved with the run's fault
stream, ``protocol.streams.fault_stream``). Random fields are drawn in event
order, module then episode then step, so the same seed gives the same plan.
A step of T (the episode's length) means the episode's end: after its moves,
when the end-of-episode exchange starts (docs/faults.md).
"""

from dataclasses import dataclass

from protocol.streams import fault_stream
from scenarios.loader import Faults


@dataclass(frozen=True, slots=True)
class PlannedFault:
    kind: str
    """'kill', 'hang', 'partition' or 'kill-coordinator'."""
    module: int
    """The module killed or hung (-1 for partition and kill-coordinator)."""
    episode: int
    """Episode in which it happens."""
    step: int
    """Time step of that episode at which it happens (T: at the episode's end, when its exchange starts)."""
    until: int | None
    """Episode at which it is undone (restart, SIGCONT, partition healed); None = never."""
    group: tuple[int, ...] = ()
    """partition: the modules cut off from the rest."""

    def to_dict(self) -> dict:
        return {"kind": self.kind, "module": self.module, "episode": self.episode, "step": self.step,
                "until": self.until, "group": list(self.group)}


def plan(faults: Faults, seed: int, run: int, modules: int, episodes: int, steps: int) -> list[PlannedFault]:
    """Resolve the events; raises ValueError for an event that cannot happen in this run."""
    rng = fault_stream(seed, run)
    out = []
    for k, e in enumerate(faults.events):
        per_module = e.kind in ("kill", "hang")
        module = e.module
        if per_module and module < 0:
            module = int(rng.integers(modules))
        episode = e.episode if e.episode >= 0 else int(rng.integers(1, max(2, episodes)))
        step = e.step if e.step >= 0 else int(rng.integers(steps))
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
            until=episode + e.duration if e.duration > 0 else None, group=tuple(e.group),
        ))
    return out
