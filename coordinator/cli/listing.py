"""``dgaps list``: what ships with dgaps: scenarios, conditions and experiments, a line each.

Core objects: ``add_arguments``, ``lines`` (the listing as text lines) and
``main``. Scenarios and experiments are the TOML files in ``scenarios/`` and
``scenarios/experiments/`` (each by the name the other commands take);
conditions are the rows of ``scenarios.conditions.CONDITIONS``, each with its
one line on what it does.
"""

import argparse

from scenarios.conditions import CONDITIONS
from scenarios.experiment import load_experiment, shipped_experiments
from scenarios.loader import SCENARIO_DIR, load


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("what", nargs="?", choices=("scenarios", "conditions", "experiments"),
                   help="list only these (default: all three)")


def _table(rows: list[tuple[str, str]]) -> list[str]:
    width = max(len(name) for name, _ in rows)
    return [f"  {name:<{width}}  {text}" for name, text in rows]


def lines(what: str | None = None) -> list[str]:
    out = []
    if what in (None, "scenarios"):
        rows = []
        for path in sorted(SCENARIO_DIR.glob("*.toml")):
            s = load(path)
            rows.append((path.stem, f"{s.robot.modules} modules, T = {s.episode.steps}, {s.episode.episodes} episodes, "
                                    f"condition {s.scenario.condition}: {s.scenario.description}"))
        out += ["scenarios (dgaps run NAME):", *_table(rows)]
    if what in (None, "conditions"):
        out += ["conditions (dgaps run ... --condition NAME):", *_table([(c.name, c.summary) for c in CONDITIONS.values()])]
    if what in (None, "experiments"):
        rows = []
        for name in shipped_experiments():
            e = load_experiment(name)
            rows.append((name, f"{len(e.conditions)} conditions x {e.runs} runs on "
                               f"{', '.join(s.scenario.name for s in e.scenarios)}: {e.description}"))
        out += ["experiments (dgaps experiment NAME):", *_table(rows)]
    return out


def main(args) -> int:
    print("\n".join(lines(args.what)))
    return 0
