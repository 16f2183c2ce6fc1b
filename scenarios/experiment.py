"""Experiment files: TOML naming scenarios, conditions and budgets, validated into an ``Experiment``.

Core objects: ``Condition`` (one labelled learning condition with its
scenario overrides), ``Reference`` (the thesis's numbers for one scenario),
``Experiment``, ``load_experiment`` (a shipped name like 'reward-agreement' or
a path), ``shipped_experiments`` and ``ExperimentError``, whose one-line
message names the file and the key at fault.

Layout of a file::

    [experiment]
    name = "reward-agreement"          # also the default output folder
    description = "one line"
    scenarios = ["locomotion-15"]      # shipped names, or paths relative to this file
    runs = 10
    episodes = 100000                  # optional: default the scenario's
    seed = 0
    trials = 10                        # test trials per learned policy

    [[conditions]]
    label = "agree-rc-scale1"          # output folder name; unique
    condition = "agree-rc"
    learning = { alpha_scale = 1.0 }   # any scenario section but [scenario]

    [reference.locomotion-15]          # optional: the thesis's numbers, shown beside ours
    figure = "5-5"
    kruskal = "chi2(2, 27) = 25.31, p < 1e-5"
    non_gait = { agree-rc-scale10 = "1.1 ± 1.0" }
"""

import dataclasses
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from scenarios.conditions import CONDITIONS
from scenarios.loader import SECTIONS, Scenario, ScenarioError, load, replace

EXPERIMENT_DIR = Path(__file__).parent / "experiments"
OVERRIDABLE = tuple(s for s in SECTIONS if s != "scenario")
_LABEL = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


class ExperimentError(ScenarioError):
    """An experiment file that is wrong; the message names file and key."""


@dataclass(frozen=True, slots=True)
class Condition:
    label: str
    """Name of the condition's output folder and its line in figures."""
    condition: str
    """The learning condition (scenarios/conditions.py)."""
    overrides: dict = field(default_factory=dict)
    """Scenario values changed for this condition: section -> {key: value}."""


@dataclass(frozen=True, slots=True)
class Reference:
    figure: str = ""
    """The thesis's figure or table these numbers come from."""
    kruskal: str = ""
    """The thesis's Kruskal-Wallis result on the speed of learning, as printed there."""
    non_gait: dict = field(default_factory=dict)
    """The thesis's non-gait count of 10 trials per condition label (Table 5.1), as printed there."""


@dataclass(frozen=True, slots=True)
class Experiment:
    name: str
    """Short name; the default output folder is runs/<name>."""
    description: str
    """One line for people."""
    scenarios: tuple[Scenario, ...]
    """The scenarios every condition runs in."""
    conditions: tuple[Condition, ...]
    """The conditions compared."""
    runs: int
    """Independent learning runs per (scenario, condition)."""
    episodes: int | None
    """Episodes per run; None keeps each scenario's."""
    seed: int
    """Root seed of every run."""
    trials: int
    """Test trials per learned policy."""
    references: dict
    """Scenario name -> Reference."""
    source: str
    """The file it came from, for messages."""

    def scenario_for(self, scenario: Scenario, condition: Condition, episodes: int | None = None) -> Scenario:
        """The scenario with the condition's overrides and the episode budget applied."""
        s = _apply(scenario, condition.overrides, f"{self.source}: condition {condition.label!r}")
        total = episodes if episodes is not None else self.episodes
        return replace(s, "episode", episodes=total) if total is not None else s


def _apply(scenario: Scenario, overrides: dict, where: str) -> Scenario:
    # Validate under a source naming the experiment, then give the scenario its own file back.
    s = dataclasses.replace(scenario, source=where)
    for section, values in overrides.items():
        s = replace(s, section, **values)
    return dataclasses.replace(s, source=scenario.source)


def _get(where: str, table: dict, key: str, kind, default=dataclasses.MISSING, *, low=None):
    if key not in table:
        if default is dataclasses.MISSING:
            raise ExperimentError(f"{where}: missing key {key}")
        return default
    v = table[key]
    ok = isinstance(v, kind) and not (kind is int and isinstance(v, bool))
    if not ok:
        raise ExperimentError(f"{where}: {key} must be {kind.__name__}, got {type(v).__name__} {v!r}")
    if low is not None and v < low:
        raise ExperimentError(f"{where}: {key} = {v} must be at least {low}")
    return v


def _only(where: str, table: dict, known: tuple[str, ...]) -> None:
    for key in table:
        if key not in known:
            raise ExperimentError(f"{where}: unknown key {key} (known: {', '.join(known)})")


def _scenario(path: Path, entry) -> Scenario:
    if not isinstance(entry, str):
        raise ExperimentError(f"{path}: experiment.scenarios entries must be strings, got {entry!r}")
    local = path.parent / entry
    try:
        return load(local if local.is_file() else entry)
    except ScenarioError as exc:
        raise ExperimentError(f"{path}: experiment.scenarios: {exc}") from None


def _parse(path: Path, data: dict) -> Experiment:
    where = str(path)
    _only(where, data, ("experiment", "conditions", "reference"))
    head = data.get("experiment")
    if not isinstance(head, dict):
        raise ExperimentError(f"{where}: missing [experiment] table")
    w = f"{where}: experiment"
    _only(w, head, ("name", "description", "scenarios", "runs", "episodes", "seed", "trials"))
    name = _get(w, head, "name", str)
    if not _LABEL.fullmatch(name):
        raise ExperimentError(f"{w}.name = {name!r}: use letters, digits, '.', '_', '-'")
    names = _get(w, head, "scenarios", list)
    if not names:
        raise ExperimentError(f"{w}.scenarios is empty")
    scenarios = tuple(_scenario(path, n) for n in names)
    by_name = [s.scenario.name for s in scenarios]
    if len(set(by_name)) != len(by_name):
        raise ExperimentError(f"{w}.scenarios: two scenarios share the name {by_name!r}")

    conds = data.get("conditions")
    if not isinstance(conds, list) or not conds:
        raise ExperimentError(f"{where}: no [[conditions]]")
    conditions = []
    for i, c in enumerate(conds):
        cw = f"{where}: conditions[{i}]"
        if not isinstance(c, dict):
            raise ExperimentError(f"{cw} must be a table")
        _only(cw, c, ("label", "condition", *OVERRIDABLE))
        cond = _get(cw, c, "condition", str)
        if cond not in CONDITIONS:
            raise ExperimentError(f"{cw}.condition = {cond!r} is not one of {', '.join(CONDITIONS)}")
        label = _get(cw, c, "label", str, cond)
        if not _LABEL.fullmatch(label):
            raise ExperimentError(f"{cw}.label = {label!r}: use letters, digits, '.', '_', '-'")
        if label in {x.label for x in conditions}:
            raise ExperimentError(f"{cw}.label = {label!r} is used twice")
        overrides = {}
        for section in OVERRIDABLE:
            if section in c:
                if not isinstance(c[section], dict):
                    raise ExperimentError(f"{cw}.{section} must be a table")
                overrides[section] = dict(c[section])
        condition = Condition(label, cond, overrides)
        for s in scenarios:  # every override must make sense in every scenario
            _apply(s, overrides, f"{where}: condition {label!r}")
        conditions.append(condition)

    references = {}
    refs = data.get("reference", {})
    if not isinstance(refs, dict):
        raise ExperimentError(f"{where}: reference must be a table of scenario names")
    for scen, ref in refs.items():
        rw = f"{where}: reference.{scen}"
        if scen not in by_name:
            raise ExperimentError(f"{rw}: no such scenario in experiment.scenarios (have: {', '.join(by_name)})")
        if not isinstance(ref, dict):
            raise ExperimentError(f"{rw} must be a table")
        _only(rw, ref, ("figure", "kruskal", "non_gait"))
        non_gait = _get(rw, ref, "non_gait", dict, {})
        for label, text in non_gait.items():
            if label not in {c.label for c in conditions}:
                raise ExperimentError(f"{rw}.non_gait: no condition labelled {label!r}")
            if not isinstance(text, str):
                raise ExperimentError(f"{rw}.non_gait.{label} must be a string, got {text!r}")
        references[scen] = Reference(_get(rw, ref, "figure", str, ""), _get(rw, ref, "kruskal", str, ""), dict(non_gait))

    return Experiment(
        name=name,
        description=_get(w, head, "description", str, ""),
        scenarios=scenarios,
        conditions=tuple(conditions),
        runs=_get(w, head, "runs", int, 10, low=1),
        episodes=_get(w, head, "episodes", int, None, low=1),
        seed=_get(w, head, "seed", int, 0, low=0),
        trials=_get(w, head, "trials", int, 10, low=1),
        references=references,
        source=where,
    )


def shipped_experiments() -> list[str]:
    return sorted(p.stem for p in EXPERIMENT_DIR.glob("*.toml"))


def load_experiment(name_or_path: str | Path) -> Experiment:
    """Load an experiment file; a bare name like 'reward-agreement' finds the shipped one."""
    p = Path(name_or_path)
    if not p.is_file() and not p.suffix and (EXPERIMENT_DIR / f"{p.name}.toml").is_file():
        p = EXPERIMENT_DIR / f"{p.name}.toml"
    if not p.is_file():
        raise ExperimentError(f"{p}: no such experiment file (shipped: {', '.join(shipped_experiments())})")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ExperimentError(f"{p}: not valid TOML: {exc}") from None
    return _parse(p, data)
