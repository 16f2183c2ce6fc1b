"""Scenario files: TOML in, a validated, frozen ``Scenario`` out.

Core objects: the section dataclasses (``ScenarioInfo``, ``Robot``,
``Episode``, ``Learning``, ``Agreement``), ``Scenario`` (one of each),
``load`` / ``load_text`` (parse and validate), ``load_data`` (validate data
already parsed, e.g. from JSON), ``with_overrides`` (the CLI's
``--set section.key=value``), ``replace`` / ``resized``, ``shown_source`` (a
file as a shared report names it) and ``ScenarioError``, whose one-line message
names the file and the key at fault.

A scenario file must have a ``[robot]`` and an ``[episode]`` section
(``REQUIRED``): an empty or mistyped file is an error, not a run of every
default. ``load_text`` parses fragments too (defaults fill what is missing),
for code that needs one section's defaults.

Every field is typed and range-checked from the dataclass annotations and the
``RANGES`` table, so adding a field is one line in a dataclass.
"""

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from scenarios.conditions import CONDITIONS, LIES, ConditionName

SCHEDULES = ("sequential", "synchronous")
UPDATES = ("neighbors", "pairwise")

SCENARIO_DIR = Path(__file__).parent
REQUIRED = ("robot", "episode")
"""Sections a scenario file must have."""


class ScenarioError(ValueError):
    """A scenario file or override that is wrong; the message names file and key."""


# ---------------------------------------------------------------------------
# Sections. One dataclass per TOML table; defaults are the thesis's chapter 5.


@dataclass(frozen=True, slots=True)
class ScenarioInfo:
    name: str = "unnamed"
    """Short name, used in output files."""
    description: str = ""
    """One line for people."""
    condition: str = ConditionName.AGREE_RC.value
    """Default condition (scenarios/conditions.py) when the command line names none."""


@dataclass(frozen=True, slots=True)
class Robot:
    modules: int = 15
    """Number of modules N."""
    width: int = 3
    """Columns of the initial rectangle, filled row by row from the bottom-left."""
    ground: bool = True
    """Solid ground at y < 0."""


@dataclass(frozen=True, slots=True)
class Episode:
    steps: int = 50
    """Time steps per episode, T."""
    episodes: int = 100000
    """Episodes per learning run."""
    schedule: str = "sequential"
    """'sequential' (random order, moves applied at once) or 'synchronous'."""


@dataclass(frozen=True, slots=True)
class Learning:
    alpha_start: float = 0.01
    """Learning rate at episode 0."""
    alpha_end: float = 0.001
    """Learning rate from alpha_decay on."""
    alpha_decay: int = 7000
    """Episodes over which alpha moves linearly from start to end."""
    beta_start: float = 1.0
    """Inverse temperature at episode 0."""
    beta_end: float = 3.0
    """Inverse temperature from beta_decay on."""
    beta_decay: int = 7000
    """Episodes over which beta moves linearly from start to end."""
    alpha_scale: float = 10.0
    """Multiplies alpha where counters are averaged (agree-rc, gossip)."""


@dataclass(frozen=True, slots=True)
class Agreement:
    update: str = "neighbors"
    """'neighbors' (all face neighbours each round) or 'pairwise' (disjoint matchings)."""
    tolerance: float = 1e-6
    """A module has converged when its reward estimate changed by less than this in a round."""
    max_rounds: int = 1000
    """Exchange rounds at most, at an episode's end."""
    step_exchanges: int = 2
    """Exchanges per time step for agree-step (the thesis's k = 2)."""
    flood_timeout: int = 3
    """flood-id ends after this many rounds in which no module saw a new id."""
    gossip_rounds: int = 200
    """Gossip sends per module at an episode's end (asynchronous push-sum)."""
    budget: int = 0
    """Averaging at an episode's end: exactly this many rounds, no convergence test (0: to tolerance)."""
    parameter_rounds: int = 1
    """params, params-agree: rounds of theta averaging with the face neighbours after every update (k)."""
    bounds: bool = False
    """A module rejects a neighbour's reward no episode allows (|R| > T) and leaves that neighbour out (counted)."""
    trim: bool = False
    """Robust combination: with 3 or more neighbours, drop the largest above one's own value and the smallest
    below it (W-MSR, one faulty neighbour); flood-id: the trimmed mean of what it collected."""

    @property
    def round_limit(self) -> int:
        """The rounds an averaging exchange may run: the budget when there is one, else max_rounds."""
        return self.budget or self.max_rounds

    @property
    def stop_tolerance(self) -> float:
        """The convergence test's tolerance: 0 under a budget (|change| < 0 never holds: every round runs)."""
        return 0.0 if self.budget else self.tolerance


FAULT_KINDS = ("kill", "hang", "partition", "kill-coordinator", "lie")


@dataclass(frozen=True, slots=True)
class FaultEvent:
    kind: str = "kill"
    """'kill' (SIGKILL a module), 'hang' (SIGSTOP it), 'partition' (cut the group off), 'kill-coordinator',
    'lie' (the module shares false values: ``what``)."""
    module: int = -1
    """Module id to kill or hang; -1 draws one from the run's fault stream."""
    episode: int = -1
    """Episode at which it happens; -1 draws one from the run's fault stream."""
    step: int = -1
    """Time step within the episode; -1 draws one."""
    duration: int = 0
    """Episodes until the module restarts (kill), resumes (hang) or the partition heals; 0 = never."""
    group: tuple = ()
    """partition: module ids that can only talk among themselves while it lasts."""
    what: str = ""
    """lie: one of LIES."""


@dataclass(frozen=True, slots=True)
class Faults:
    loss: float = 0.0
    """Probability that a module-to-module exchange message is dropped."""
    duplicate: float = 0.0
    """Probability that such a message is delivered twice."""
    delay_ms: float = 0.0
    """Each such message is held back a uniform 0..delay_ms milliseconds."""
    reorder: float = 0.0
    """Probability that such a message is held back until after the next one."""
    events: tuple = ()
    """Scheduled faults, a [[faults.events]] table each (FaultEvent)."""


@dataclass(frozen=True, slots=True)
class Scenario:
    scenario: ScenarioInfo = field(default_factory=ScenarioInfo)
    robot: Robot = field(default_factory=Robot)
    episode: Episode = field(default_factory=Episode)
    learning: Learning = field(default_factory=Learning)
    agreement: Agreement = field(default_factory=Agreement)
    faults: Faults = field(default_factory=Faults)
    source: str = "<defaults>"
    """Where the scenario came from (file path), for messages."""

    def to_dict(self) -> dict:
        return {s: dataclasses.asdict(getattr(self, s)) for s in SECTIONS}


SECTIONS = {
    "scenario": ScenarioInfo,
    "robot": Robot,
    "episode": Episode,
    "learning": Learning,
    "agreement": Agreement,
    "faults": Faults,
}

# (low, high) inclusive bounds; None = unbounded on that side.
RANGES = {
    ("robot", "modules"): (1, 400),
    ("robot", "width"): (1, 400),
    ("episode", "steps"): (1, 100000),
    ("episode", "episodes"): (1, 100_000_000),
    ("learning", "alpha_start"): (0.0, None),
    ("learning", "alpha_end"): (0.0, None),
    ("learning", "alpha_decay"): (0, None),
    ("learning", "beta_start"): (0.0, None),
    ("learning", "beta_end"): (0.0, None),
    ("learning", "beta_decay"): (0, None),
    ("learning", "alpha_scale"): (0.0, None),
    ("agreement", "tolerance"): (0.0, None),
    ("agreement", "max_rounds"): (1, 1_000_000),
    ("agreement", "step_exchanges"): (0, 1000),
    ("agreement", "flood_timeout"): (1, 10000),
    ("agreement", "gossip_rounds"): (1, 1_000_000),
    ("agreement", "budget"): (0, 1_000_000),
    ("agreement", "parameter_rounds"): (0, 10000),
    ("faults", "loss"): (0.0, 1.0),
    ("faults", "duplicate"): (0.0, 1.0),
    ("faults", "delay_ms"): (0.0, 10000.0),
    ("faults", "reorder"): (0.0, 1.0),
    ("event", "module"): (-1, None),
    ("event", "episode"): (-1, None),
    ("event", "step"): (-1, None),
    ("event", "duration"): (0, None),
}
CHOICES = {
    ("scenario", "condition"): CONDITIONS,
    ("episode", "schedule"): SCHEDULES,
    ("agreement", "update"): UPDATES,
    ("event", "kind"): FAULT_KINDS,
}


def _check_value(where: str, section: str, key: str, value, kind, name: str | None = None):
    name = name or f"{section}.{key}"
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if ok:
            value = float(value)
            if not math.isfinite(value):
                raise ScenarioError(f"{where}: {name} must be finite, got {value}")
    elif kind is tuple:
        ok = isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)
        if ok:
            value = tuple(value)
    else:
        ok = isinstance(value, str)
    if not ok:
        raise ScenarioError(f"{where}: {name} must be {kind.__name__}, got {type(value).__name__} {value!r}")
    lo, hi = RANGES.get((section, key), (None, None))
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        span = f"{lo if lo is not None else '-inf'}..{hi if hi is not None else 'inf'}"
        raise ScenarioError(f"{where}: {name} = {value} outside {span}")
    choices = CHOICES.get((section, key))
    if choices is not None and value not in choices:
        raise ScenarioError(f"{where}: {name} = {value!r} is not one of {', '.join(choices)}")
    return value


def _fault_events(where: str, value) -> tuple:
    if not isinstance(value, (list, tuple)) or not all(isinstance(e, dict) for e in value):
        raise ScenarioError(f"{where}: faults.events must be an array of tables ([[faults.events]])")
    known = {f.name: f for f in fields(FaultEvent)}
    events = []
    for k, table in enumerate(value):
        kwargs = {}
        for key, v in table.items():
            if key not in known:
                raise ScenarioError(f"{where}: unknown key faults.events[{k}].{key} (known: {', '.join(known)})")
            kwargs[key] = _check_value(where, "event", key, v, known[key].type, f"faults.events[{k}].{key}")
        event = FaultEvent(**kwargs)
        if event.kind == "partition" and not event.group:
            raise ScenarioError(f"{where}: faults.events[{k}].group must list the module ids cut off by the partition")
        if (event.kind == "lie") != (event.what != ""):
            raise ScenarioError(f"{where}: faults.events[{k}].what is for a lie, and a lie needs one: "
                                f"{', '.join(LIES)}")
        if event.kind == "lie" and event.what not in LIES:
            raise ScenarioError(f"{where}: faults.events[{k}].what = {event.what!r} is not one of {', '.join(LIES)}")
        if event.kind == "lie" and (event.module < 0 or event.episode < 0):
            raise ScenarioError(f"{where}: faults.events[{k}]: a lie's module and episode must be given (>= 0), "
                                f"not drawn")
        events.append(event)
    if sum(e.kind == "lie" for e in events) > 1:
        raise ScenarioError(f"{where}: faults.events: at most one lie (one lying module) in a run")
    return tuple(events)


def _build(where: str, data: dict) -> Scenario:
    parts = {}
    for section, value in data.items():
        if section not in SECTIONS:
            raise ScenarioError(f"{where}: unknown section [{section}] (known: {', '.join(SECTIONS)})")
        if not isinstance(value, dict):
            raise ScenarioError(f"{where}: {section} must be a table")
        cls = SECTIONS[section]
        known = {f.name: f for f in fields(cls)}
        kwargs = {}
        for key, v in value.items():
            if key not in known:
                raise ScenarioError(f"{where}: unknown key {section}.{key} (known: {', '.join(known)})")
            if (section, key) == ("faults", "events"):
                kwargs[key] = _fault_events(where, v)
            else:
                kwargs[key] = _check_value(where, section, key, v, known[key].type)
        parts[section] = cls(**kwargs)
    scenario = Scenario(**parts, source=where)
    if scenario.robot.width > scenario.robot.modules:
        raise ScenarioError(f"{where}: robot.width = {scenario.robot.width} exceeds robot.modules = {scenario.robot.modules}")
    return scenario


def load_text(text: str, where: str = "<string>", required: tuple[str, ...] = ()) -> Scenario:
    """Parse and validate scenario TOML text; the sections in `required` must be there."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML: {exc}") from None
    scenario = _build(where, data)
    missing = [s for s in required if s not in data]
    if missing:
        raise ScenarioError(f"{where}: no [{missing[0]}] section (a scenario file needs "
                            f"{' and '.join(f'[{s}]' for s in required)}; see scenarios/locomotion-15.toml)")
    return scenario


def load_data(data: dict, where: str = "<data>") -> Scenario:
    """Validate data already parsed into TOML's shape (section -> key -> value); defaults fill what is missing."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: a table of sections expected, got {type(data).__name__}")
    return _build(where, data)


def load(path: str | Path) -> Scenario:
    """Load a scenario file; a bare name like 'locomotion-15' finds the shipped one."""
    p = Path(path)
    if not p.exists() and not p.suffix and (SCENARIO_DIR / f"{p.name}.toml").exists():
        p = SCENARIO_DIR / f"{p.name}.toml"
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read scenario: {exc.strerror}") from None
    return load_text(text, str(p), REQUIRED)


def shown_source(source: str | Path, shipped: Path = SCENARIO_DIR) -> str:
    """A scenario (or experiment) file as a shared report names it: a shipped one by its name, another by its
    path relative to the working directory when it is below it, else as given (never this checkout's path)."""
    p = Path(source)
    if p.suffix == ".toml" and p.parent.resolve() == shipped.resolve():
        return p.stem
    try:
        return str(p.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def with_overrides(scenario: Scenario, assignments: list[str]) -> Scenario:
    """Apply 'section.key=value' strings (value in TOML syntax, bare words as strings)."""
    data = scenario.to_dict()
    for item in assignments:
        where = f"--set {item}"
        target, sep, raw = item.partition("=")
        section, dot, key = target.strip().partition(".")
        if not sep or not dot or not key:
            raise ScenarioError(f"{where}: expected section.key=value")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        data.setdefault(section, {})[key] = value
    return _build(scenario.source, data)


def replace(scenario: Scenario, section: str, **changes) -> Scenario:
    """A copy of scenario with fields of one section changed (validated)."""
    data = scenario.to_dict()
    data[section].update(changes)
    return _build(scenario.source, data)


def resized(scenario: Scenario, modules: int) -> Scenario:
    """The scenario with N modules, keeping its width (or N, if N is smaller)."""
    return replace(scenario, "robot", modules=modules, width=min(scenario.robot.width, modules))
