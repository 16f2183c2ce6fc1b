"""What a module process is told: the run's settings, serialised once, and which module it is.

Core objects: ``ModuleSettings`` (what every module process of a run is told
alike; ``of_run``, ``to_json`` / ``from_json``), ``ModuleConfig`` (one
process's: the settings, its run id, id, run directory, network and starting
point), ``add_arguments`` / ``config_from_args`` (``python -m module_node``'s
command line) and ``LATEST``.

The launcher builds one ``ModuleSettings`` per run and serialises it once:
every module process of the run, started here or by a host agent, gets the
same ``--settings JSON``, and only its identity (``--run-id``, ``--module``,
``--run-dir``, the zenoh endpoints, ``--from-checkpoint``) is its own.
``from_json`` checks the ``[agreement]`` section and the impairment as a
scenario file's are checked (``scenarios.loader.load_data``) and every other
field against its annotation and range; a bad value is a ``ValueError`` that
names it.
"""

import argparse
import dataclasses
import json
from dataclasses import dataclass, field, fields
from pathlib import Path

from protocol.constants import GOSSIP_INTERVAL, HELLO_INTERVAL, IDLE_TIMEOUT, RETURN_TIMEOUT, START_TIMEOUT
from protocol.keys import check_run_id
from protocol.transport_zenoh import LOOPBACK_ANY_PORT, ZenohOptions
from scenarios.conditions import CONDITIONS, LIES
from module_node.lies import Lie, lie_event
from scenarios.loader import Agreement, Faults, Scenario, ScenarioError, load_data

LATEST = -1
"""``ModuleConfig.from_checkpoint``: the latest checkpoint there is."""
IMPAIRMENT = ("loss", "duplicate", "delay_ms", "reorder")
"""The fields of a scenario's ``[faults]`` a module applies itself (its scheduled events are the launcher's)."""
_NON_NEGATIVE = ("seed", "run", "checkpoint_every", "steps", "lie_episode", "lie_duration")
_POSITIVE = ("gossip_interval", "hello_interval", "start_timeout", "idle_timeout", "return_timeout")


@dataclass(frozen=True, slots=True)
class ModuleSettings:
    """What every module process of one run is told alike."""

    seed: int
    """Root seed of the run's streams."""
    condition: str
    """Learning condition (scenarios/conditions.py)."""
    run: int = 0
    """Run index r (selects the module's stream (r, 1, i))."""
    agreement: Agreement = Agreement()
    """The exchange settings (the scenario's [agreement] section)."""
    impairment: Faults = field(default_factory=Faults)
    """Injected loss, duplication, delay, reordering of its exchange messages (no events: those are the launcher's)."""
    gossip_interval: float = GOSSIP_INTERVAL
    """gossip: seconds one unit of activation delay lasts."""
    checkpoint_every: int = 0
    """Save theta every K episodes (0: only at the end)."""
    hello_interval: float = HELLO_INTERVAL
    """Seconds between Hellos until the coordinator answers."""
    start_timeout: float = START_TIMEOUT
    """Give up when the coordinator has not answered a Hello this many seconds after the process started."""
    idle_timeout: float = IDLE_TIMEOUT
    """Give up when nothing arrives for this many seconds (a hung coordinator)."""
    return_timeout: float = RETURN_TIMEOUT
    """Give up when the coordinator's liveliness token, once gone, has not come back within this many seconds."""
    steps: int = 0
    """T, an episode's steps: the largest plausible reward (agreement.bounds) and a lie's inflation (0: not given)."""
    lie_module: int = -1
    """The run's lying module (module_node.lies; -1: nobody lies)."""
    lie_episode: int = 0
    """The episode its lie begins in."""
    lie_duration: int = 0
    """Episodes it lies for (0: to the end)."""
    lie_what: str = ""
    """What it shares (scenarios.conditions.LIES)."""

    def __post_init__(self):
        if self.condition not in CONDITIONS:
            raise ValueError(f"condition {self.condition!r} is not one of {', '.join(CONDITIONS)}")
        for name in _NON_NEGATIVE:
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be non-negative, got {getattr(self, name)}")
        for name in _POSITIVE:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.impairment.events:
            raise ValueError("impairment: a module applies loss, duplication, delay and reordering, not fault events")
        if self.lie_module >= 0 and self.lie_what not in LIES:
            raise ValueError(f"lie_what must be one of {', '.join(LIES)}, got {self.lie_what!r}")
        if (self.agreement.bounds or self.lie_module >= 0) and self.steps < 1:
            raise ValueError("steps (T) is needed with agreement.bounds and with a lie")

    def lie_for(self, module: int) -> Lie | None:
        """The lie module ``module`` carries out, or None."""
        if module != self.lie_module:
            return None
        until = self.lie_episode + self.lie_duration if self.lie_duration else None
        return Lie(self.lie_what, self.lie_episode, until, self.seed, self.run, self.steps)

    @classmethod
    def of_run(cls, scenario: Scenario, condition: str, *, seed: int, run: int, **more) -> "ModuleSettings":
        """The settings of run ``run`` of ``scenario`` under ``condition``: its [agreement], its impairment, T, its lie."""
        lie = lie_event(scenario.faults)
        liar = {} if lie is None else {"lie_module": lie.module, "lie_episode": lie.episode,
                                       "lie_duration": lie.duration, "lie_what": lie.what}
        return cls(seed=seed, condition=condition, run=run, agreement=scenario.agreement,
                   impairment=dataclasses.replace(scenario.faults, events=()), steps=scenario.episode.steps,
                   **liar, **more)

    def to_json(self) -> str:
        """The settings as one line of JSON (``from_json`` reads it back equal)."""
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        data["agreement"] = dataclasses.asdict(self.agreement)
        data["impairment"] = {name: getattr(self.impairment, name) for name in IMPAIRMENT}
        return json.dumps(data, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> "ModuleSettings":
        """Settings from ``to_json``'s text; ValueError naming what is wrong."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"not JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError(f"a JSON object expected, got {type(data).__name__}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"unknown setting {unknown[0]!r} (known: {', '.join(known)})")
        missing = [f.name for f in fields(cls) if f.name not in data
                   and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        if missing:
            raise ValueError(f"no {missing[0]!r} setting")
        impairment = data.pop("impairment", {})
        if not isinstance(impairment, dict) or set(impairment) - set(IMPAIRMENT):
            raise ValueError(f"impairment must be an object of {', '.join(IMPAIRMENT)}")
        try:
            sections = load_data({"agreement": data.pop("agreement", {}), "faults": impairment}, "settings")
        except ScenarioError as exc:
            raise ValueError(str(exc).removeprefix("settings: ").replace("faults.", "impairment.", 1)) from None
        for name, value in data.items():
            data[name] = _typed(name, value, known[name].type)
        return cls(**data, agreement=sections.agreement, impairment=sections.faults)


def _typed(name: str, value, kind: type):
    """value as a field of type kind (int, float or str), or ValueError."""
    if kind is float and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if kind is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if kind is str and isinstance(value, str):
        return value
    raise ValueError(f"{name} must be {kind.__name__}, got {type(value).__name__} {value!r}")


@dataclass(frozen=True, slots=True)
class ModuleConfig:
    """What one module process is told at start: the run's settings and who and where it is."""

    settings: ModuleSettings
    """What every module of the run is told alike."""
    run_id: str
    """The run's random id (every key contains it)."""
    module: int
    """This module's id."""
    run_dir: Path
    """The run's directory; theta goes to RUN_DIR/modules/."""
    zenoh: ZenohOptions
    """How to join the zenoh network."""
    from_checkpoint: int | None = None
    """Start from the checkpoint covering this many episodes; LATEST: the latest one; None: from scratch."""
    identity: Path | None = None
    """The run's identity directory (protocol.identity): sign with this module's key, verify every sender; None: not signed."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--settings", required=True, metavar="JSON",
                   help="the run's settings, as the launcher wrote them (module_node.config.ModuleSettings.to_json)")
    p.add_argument("--run-id", required=True, help="the run's id (from the launcher)")
    p.add_argument("--module", type=int, required=True, metavar="I", help="this module's id")
    p.add_argument("--run-dir", type=Path, required=True, metavar="DIR", help="the run's directory (theta is saved under it)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447; repeatable")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh endpoint to listen on; repeatable (default without --zenoh-config: {LOOPBACK_ANY_PORT})")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file to start from")
    p.add_argument("--identity", type=Path, metavar="DIR",
                   help="the run's key files (protocol.identity): sign as this module, take only what its sender "
                        "signed (default: the run key's tag alone)")
    p.add_argument("--from-checkpoint", metavar="EPISODES|latest",
                   help="start from the checkpoint that covers EPISODES episodes, or the latest one (default: from scratch)")


def config_from_args(args) -> ModuleConfig:
    """The config of ``add_arguments``'s flags; ValueError naming the flag at fault."""
    check_run_id(args.run_id)
    if args.module < 0:
        raise ValueError(f"--module must be non-negative, got {args.module}")
    try:
        settings = ModuleSettings.from_json(args.settings)
    except ValueError as exc:
        raise ValueError(f"--settings: {exc}") from None
    start = args.from_checkpoint
    if start is not None:
        if start == "latest":
            start = LATEST
        elif start.isdigit():
            start = int(start)
        else:
            raise ValueError(f"--from-checkpoint must be a number of episodes or 'latest', got {start!r}")
    listen = args.listen if args.listen is not None else ([] if args.zenoh_config else [LOOPBACK_ANY_PORT])
    return ModuleConfig(
        settings=settings, run_id=args.run_id, module=args.module, run_dir=args.run_dir, from_checkpoint=start,
        identity=args.identity, zenoh=ZenohOptions(config_file=args.zenoh_config, connect=tuple(args.connect), listen=tuple(listen)))
