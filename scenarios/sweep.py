"""Sweep files: a grid of learning-rate settings over scenarios and conditions, validated into a ``Sweep``.

Core objects: ``RateSchedule`` (a named alpha schedule: the end rate as a
fraction of the start, and the decay episodes), ``REWARDS`` (the reward's
unit: per module, per step, per robot), ``Setting`` (one point of the grid)
with ``overrides_for`` (the scenario values it sets), ``Sweep``,
``load_sweep`` (a shipped name like 'table-5-1' or a path),
``shipped_sweeps`` and ``SweepError``, whose one-line message names the file
and the key at fault.

Layout of a file::

    [sweep]
    name = "table-5-1"                       # also the default output folder
    description = "one line"
    scenarios = ["locomotion-15", "locomotion-20"]
    conditions = ["dgaps", "central", "agree-rc"]
    runs = 2
    episodes = 4000
    seed = 0
    trials = 10
    alpha_start = [0.01, 0.05, 0.2]          # the starting learning rates
    rewards = ["module", "step", "robot"]    # the reward's normalisation

    [schedules]                              # name -> end rate / start rate, decay episodes
    decay-1500 = { end = 0.1, decay = 1500 }
    constant = { end = 1.0, decay = 0 }

The reward's normalisation: GAPS updates theta by alpha * R * (counters), and
every agreement is linear in R, so measuring R in other units is the same as
multiplying alpha by a constant c: per module (c = 1: R is a module's
displacement in cells, dx for the robot, the thesis's reward),
per step (c = 1/T: cells per time step) and per robot (c = N: the modules'
displacements summed). The agreement tolerance is multiplied by c too, so an
averaging stops after the same rounds as it would on the unscaled R.
"""

import tomllib
from dataclasses import dataclass
from pathlib import Path

from scenarios.experiment import _LABEL, ExperimentError, _get, _only, _scenario
from scenarios.conditions import CONDITIONS
from scenarios.loader import Scenario

SWEEP_DIR = Path(__file__).parent / "sweeps"
REWARDS = ("module", "step", "robot")


class SweepError(ExperimentError):
    """A sweep file that is wrong; the message names file and key."""


@dataclass(frozen=True, slots=True)
class RateSchedule:
    name: str
    """Its label in folders and figures."""
    end: float
    """alpha_end as a fraction of alpha_start (1: a constant rate)."""
    decay: int
    """Episodes over which alpha moves linearly from start to end."""


def reward_factor(reward: str, scenario: Scenario) -> float:
    """c with R in the given unit = c * (a module's displacement in cells)."""
    return {"module": 1.0, "step": 1.0 / scenario.episode.steps, "robot": float(scenario.robot.modules)}[reward]


@dataclass(frozen=True, slots=True)
class Setting:
    """One point of the sweep's grid."""

    alpha_start: float
    """The starting learning rate, before the reward's factor."""
    schedule: RateSchedule
    """How alpha moves from there."""
    reward: str
    """The reward's unit, one of REWARDS."""

    @property
    def label(self) -> str:
        return f"a{self.alpha_start:g}-{self.schedule.name}-{self.reward}"

    def overrides_for(self, scenario: Scenario) -> dict:
        """The scenario values this setting sets: section -> {key: value}."""
        c = reward_factor(self.reward, scenario)
        start = self.alpha_start * c
        return {
            "learning": {"alpha_start": start, "alpha_end": start * self.schedule.end,
                         "alpha_decay": self.schedule.decay},
            "agreement": {"tolerance": scenario.agreement.tolerance * c},
        }


@dataclass(frozen=True, slots=True)
class Sweep:
    name: str
    """Short name; the default output folder is runs/<name>."""
    description: str
    """One line for people."""
    scenarios: tuple[Scenario, ...]
    """The scenarios every setting runs in."""
    conditions: tuple[str, ...]
    """The learning conditions compared at every setting."""
    settings: tuple[Setting, ...]
    """alpha_start x schedules x rewards, in that nesting order."""
    runs: int
    """Independent learning runs per cell."""
    episodes: int
    """Episodes per run."""
    seed: int
    """Root seed of every run."""
    trials: int
    """Test trials per learned policy."""
    source: str
    """The file it came from, for messages."""


def _parse(path: Path, data: dict) -> Sweep:
    where = str(path)
    _only(where, data, ("sweep", "schedules"))
    head = data.get("sweep")
    if not isinstance(head, dict):
        raise SweepError(f"{where}: missing [sweep] table")
    w = f"{where}: sweep"
    _only(w, head, ("name", "description", "scenarios", "conditions", "runs", "episodes", "seed", "trials",
                    "alpha_start", "rewards"))
    name = _get(w, head, "name", str)
    if not _LABEL.fullmatch(name):
        raise SweepError(f"{w}.name = {name!r}: use letters, digits, '.', '_', '-'")
    scenarios = tuple(_scenario(path, n) for n in _get(w, head, "scenarios", list))
    if not scenarios:
        raise SweepError(f"{w}.scenarios is empty")
    names = [s.scenario.name for s in scenarios]
    if len(set(names)) != len(names):
        raise SweepError(f"{w}.scenarios: two scenarios share the name {names!r}")
    conditions = _get(w, head, "conditions", list)
    for c in conditions:
        if c not in CONDITIONS:
            raise SweepError(f"{w}.conditions: {c!r} is not one of {', '.join(CONDITIONS)}")
    if not conditions or len(set(conditions)) != len(conditions):
        raise SweepError(f"{w}.conditions must name each condition once, got {conditions!r}")
    alphas = _get(w, head, "alpha_start", list)
    if not alphas or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and a > 0 for a in alphas):
        raise SweepError(f"{w}.alpha_start must be a list of positive numbers, got {alphas!r}")
    rewards = _get(w, head, "rewards", list, ["module"])
    for r in rewards:
        if r not in REWARDS:
            raise SweepError(f"{w}.rewards: {r!r} is not one of {', '.join(REWARDS)}")
    table = data.get("schedules")
    if not isinstance(table, dict) or not table:
        raise SweepError(f"{where}: missing [schedules] table (name = {{ end = 0.1, decay = 7000 }})")
    schedules = []
    for label, spec in table.items():
        sw = f"{where}: schedules.{label}"
        if not _LABEL.fullmatch(label):
            raise SweepError(f"{sw}: use letters, digits, '.', '_', '-' in the name")
        if not isinstance(spec, dict):
            raise SweepError(f"{sw} must be a table {{ end = ..., decay = ... }}")
        _only(sw, spec, ("end", "decay"))
        end = spec.get("end")
        if not isinstance(end, (int, float)) or isinstance(end, bool) or not end > 0:
            raise SweepError(f"{sw}.end must be a positive number, got {end!r}")
        schedules.append(RateSchedule(label, float(end), _get(sw, spec, "decay", int, low=0)))
    settings = tuple(Setting(float(a), s, r) for a in alphas for s in schedules for r in rewards)
    labels = [s.label for s in settings]
    if len(set(labels)) != len(labels):
        raise SweepError(f"{w}: two settings share a label (repeated alpha_start or rewards)")
    return Sweep(
        name=name,
        description=_get(w, head, "description", str, ""),
        scenarios=scenarios,
        conditions=tuple(conditions),
        settings=settings,
        runs=_get(w, head, "runs", int, 2, low=1),
        episodes=_get(w, head, "episodes", int, low=1),
        seed=_get(w, head, "seed", int, 0, low=0),
        trials=_get(w, head, "trials", int, 10, low=1),
        source=where,
    )


def shipped_sweeps() -> list[str]:
    return sorted(p.stem for p in SWEEP_DIR.glob("*.toml"))


def load_sweep(name_or_path: str | Path) -> Sweep:
    """Load a sweep file; a bare name like 'table-5-1' finds the shipped one."""
    p = Path(name_or_path)
    if not p.is_file() and not p.suffix and (SWEEP_DIR / f"{p.name}.toml").is_file():
        p = SWEEP_DIR / f"{p.name}.toml"
    if not p.is_file():
        raise SweepError(f"{p}: no such sweep file (shipped: {', '.join(shipped_sweeps())})")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{p}: not valid TOML: {exc}") from None
    return _parse(p, data)
