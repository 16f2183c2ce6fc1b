"""Fault flags of ``dgaps run --engine zenoh``, mapped onto the scenario's ``[faults]``.

Core objects: ``add_arguments`` (``--fault``, ``--loss``, ``--duplicate``,
``--delay-ms``, ``--reorder``), ``parse_fault`` (one ``--fault`` text -> one
``[[faults.events]]`` table) and ``apply`` (scenario + flags -> scenario;
a bad flag is a ``coordinator.errors.UserError`` naming it).

``--fault KIND:KEY=VALUE,KEY=VALUE...``: KIND is a ``FaultEvent`` kind
(kill, hang, partition, kill-coordinator, lie), the keys its fields (module,
episode, step, duration, group, what), ints, -1 drawn from the run's fault
stream; a group lists module ids joined by ``+``; ``what`` names a lie
(inflate, flip, counters, stale). Example:
``--fault kill:module=3,episode=5,step=10,duration=2``,
``--fault partition:group=0+1+2,episode=4,duration=3``,
``--fault lie:module=7,episode=0,what=flip``. Events given by flag
come after the scenario's; the impairment flags replace the scenario's
values.
"""

from dataclasses import fields

from coordinator.errors import UserError
from scenarios.loader import FAULT_KINDS, FaultEvent, Scenario, ScenarioError, replace

IMPAIRMENTS = (("--loss", "loss"), ("--duplicate", "duplicate"), ("--delay-ms", "delay_ms"), ("--reorder", "reorder"))


def add_arguments(group) -> None:
    group.add_argument("--fault", action="append", default=[], metavar="KIND:KEY=VALUE,...",
                       help="inject a fault: KIND one of " + ", ".join(FAULT_KINDS) +
                            "; keys module, episode, step (T: the episode's end), duration (episodes), "
                            "group (ids joined by +), what (a lie: inflate, flip, counters, stale); -1 = drawn; "
                            "repeatable")
    group.add_argument("--loss", type=float, metavar="P", help="drop each module-to-module exchange message with probability P")
    group.add_argument("--duplicate", type=float, metavar="P", help="deliver each exchange message twice with probability P")
    group.add_argument("--delay-ms", type=float, metavar="MS", help="hold each exchange message back a uniform 0..MS ms")
    group.add_argument("--reorder", type=float, metavar="P",
                       help="hold an exchange message back until after the next one with probability P")


def given(args) -> list[str]:
    """The fault flags given on the command line."""
    return (["--fault"] if args.fault else []) + [flag for flag, name in IMPAIRMENTS
                                                   if getattr(args, name) is not None]


def parse_fault(text: str) -> dict:
    """One --fault value as a [[faults.events]] table; ValueError naming what is wrong."""
    kind, sep, rest = text.partition(":")
    if kind not in FAULT_KINDS:
        raise ValueError(f"kind {kind!r} is not one of {', '.join(FAULT_KINDS)}")
    table: dict = {"kind": kind}
    known = [f.name for f in fields(FaultEvent) if f.name != "kind"]
    for item in filter(None, rest.split(",")) if sep else ():
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or key not in known:
            raise ValueError(f"{item!r}: expected KEY=VALUE with KEY one of {', '.join(known)}")
        if key in table:
            raise ValueError(f"{key} given twice")
        if key == "what":
            table[key] = value.strip()
            continue
        try:
            table[key] = [int(v) for v in value.split("+")] if key == "group" else int(value)
        except ValueError:
            raise ValueError(f"{key}={value!r} is not {'module ids joined by +' if key == 'group' else 'an integer'}") from None
    return table


def apply(scenario: Scenario, args) -> Scenario:
    """The scenario with the flags' faults; UserError for a bad flag."""

    events = [dict(e) for e in scenario.to_dict()["faults"]["events"]]
    for text in args.fault:
        try:
            table = parse_fault(text)
            scenario = replace(scenario, "faults", events=[*events, table])
        except (ValueError, ScenarioError) as exc:
            raise UserError(f"--fault {text}: {str(exc).split(': ', 1)[-1] if isinstance(exc, ScenarioError) else exc}") from None
        events.append(table)
    for flag, name in IMPAIRMENTS:
        value = getattr(args, name)
        if value is None:
            continue
        try:
            scenario = replace(scenario, "faults", **{name: value})
        except ScenarioError as exc:
            raise UserError(f"{flag} {value:g}: {str(exc).split(': ', 1)[-1]}") from None
    return scenario
