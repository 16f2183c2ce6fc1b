"""Learning beside a lying module: every lie x scheme x defence in the engine, over seeds, as one table.

Core objects: ``SCHEMES`` (the conditions and the defences each can use),
``cells`` (every (scheme, lie, defence) of a study), ``lie_scenario`` (the
scenario of one cell), ``lie_study`` (the runs, seed after seed over every
cell, a JSON line each as it finishes), ``read_rows`` and ``study_table``.

One module of the robot lies from the first episode to the last
(``module_node.lies``; the middle one of the start configuration, so it has
the most neighbours); ``none`` is the honest run. A cell's figure is the
final smoothed dx (the mean of the last ``results.WINDOW`` episodes), its
mean and standard deviation over the seeds; its cost, the engine's seconds
per run. The defences are the scenario's ``agreement.bounds`` (a reward no
episode allows is rejected) and ``agreement.trim`` (the trimmed rule);
central learns from the coordinator's sum and the true dx, so only a lie in
the counters reaches it, and neither defence applies to it or to gossip.
params-agree agrees on the reward as agree-end does (with its defences),
then averages theta with its neighbours: the liar's theta, learned from its
lie, takes part as any module's.
The seeds go round the cells (every cell's seed 0, then every cell's seed
1, ...), so a study stopped early has every cell with the same number of
seeds.
"""

import json
import statistics
import time
from pathlib import Path

from coordinator import results
from scenarios.conditions import LIES
from scenarios.loader import Scenario, replace

SCHEMES = {"central": ("none",), "agree-end": ("none", "bounds", "trim"), "agree-rc": ("none", "bounds", "trim"),
           "flood-id": ("none", "bounds", "trim"), "gossip": ("none",), "params-agree": ("none", "bounds", "trim")}
"""Each scheme and the defences it can use."""
HONEST = "none"
DEFENCE_SETTINGS = {"none": {}, "bounds": {"bounds": True}, "trim": {"trim": True}}
CELLS_FILE = "cells.jsonl"


def liar_of(scenario: Scenario) -> int:
    """The middle module of the start configuration (filled row by row from the bottom-left)."""
    n, w = scenario.robot.modules, scenario.robot.width
    return min(n - 1, (n // w // 2) * w + w // 2)


def cells(schemes=tuple(SCHEMES)) -> list[tuple[str, str, str]]:
    """(scheme, lie, defence) of a study: every lie and the honest run, with every defence the scheme can use."""
    return [(c, lie, d) for c in schemes for lie in (HONEST, *LIES) for d in SCHEMES[c]]


def lie_scenario(base: Scenario, lie: str, defence: str) -> Scenario:
    """base with its middle module lying (lie) for the whole run, and the defence."""
    s = replace(base, "agreement", **DEFENCE_SETTINGS[defence])
    events = [] if lie == HONEST else [{"kind": "lie", "module": liar_of(base), "episode": 0, "what": lie}]
    return replace(s, "faults", events=events)


def lie_study(base: Scenario, schemes, seeds, out: Path, progress=None, say=lambda text: None) -> list[dict]:
    """Every cell for every seed (seeds outer), appended to out/cells.jsonl as each run ends; the rows."""
    from coordinator.engine.local import run_local

    out.mkdir(parents=True, exist_ok=True)
    path = out / CELLS_FILE
    rows = []
    todo = cells(schemes)
    for seed in seeds:
        for condition, lie, defence in todo:
            t0 = time.process_time()
            run = run_local(lie_scenario(base, lie, defence), condition, seed=seed,
                            progress=None if progress is None else progress.episodes)
            row = {"condition": condition, "lie": lie, "defence": defence, "seed": seed,
                   "final_dx": float(run.dx[-results.WINDOW:].mean()), "cpu_s": time.process_time() - t0}
            rows.append(row)
            with path.open("a") as f:
                f.write(json.dumps(row) + "\n")
        say(f"lie study: seed {seed} done ({len(todo)} cells)")
    return rows


def read_rows(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / CELLS_FILE).read_text().splitlines() if line]


def _cell(rows: list[dict]) -> str:
    if not rows:
        return "-"
    v = [r["final_dx"] for r in rows]
    sd = statistics.stdev(v) if len(v) > 1 else 0.0
    return f"{statistics.mean(v):.2f} ± {sd:.2f}"


def study_table(rows: list[dict]) -> str:
    """A line per (scheme, defence): the final smoothed dx, mean ± sd over the seeds, per lie; CPU s per run."""
    head = ("scheme", "defence", "seeds", *(lie for lie in (HONEST, *LIES)), "cpu s/run")
    body = []
    for condition, defences in SCHEMES.items():
        for d in defences:
            mine = [r for r in rows if r["condition"] == condition and r["defence"] == d]
            if not mine:
                continue
            seeds = len({r["seed"] for r in mine})
            body.append((condition, d, str(seeds),
                         *(_cell([r for r in mine if r["lie"] == lie]) for lie in (HONEST, *LIES)),
                         f"{statistics.mean(r['cpu_s'] for r in mine):.1f}"))
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    lines = ["  ".join(x.ljust(w) for x, w in zip(line, widths)) for line in (head, *body)]
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:],
                      "(final smoothed dx, mean ± sd over the seeds; 'none': no module lies; the liar is the middle "
                      "module, lying from the first episode to the last)"])
