"""``dgaps sweep``: a grid of learning-rate settings, its learning runs, test trials and heat map.

Core objects: ``add_arguments``, ``plan`` (the (scenario, setting,
condition) cells of a sweep with their run directories and resolved
scenarios) and ``main``. The runs, the resume check and the test trials are
``dgaps experiment``'s (``coordinator.cli.experiment.run_cells``), so
``--cluster`` works the same; the report is ``coordinator.analysis.sweep``.

Layout of DIR: ``<scenario>/<setting>/<condition>/`` is a normal run
directory; ``experiment.json`` records every cell's settings (a resume into
runs made otherwise is refused); a DIR that holds one is refused unless
``--resume`` or ``--force``, as for ``dgaps experiment``; ``sweep.json``, ``sweep-heatmap.png`` and
``report.md`` sit at the top.
"""

import argparse
import time
from pathlib import Path

from coordinator.cli.cluster import add_cluster_argument
from coordinator.cli.experiment import Cell, check_grid_flags, claim_out, run_cells
from coordinator.cli.flags import writable_dir
from scenarios.experiment import Condition
from scenarios.loader import replace, shown_source
from scenarios.sweep import SWEEP_DIR, Sweep, load_sweep, shipped_sweeps


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", metavar="NAME",
                   help=f"sweep: a shipped name ({', '.join(shipped_sweeps())}) or a TOML file")
    p.add_argument("--runs", type=int, metavar="R", help="runs per cell (default: the sweep's)")
    p.add_argument("--episodes", type=int, metavar="N", help="episodes per run (default: the sweep's)")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (default: runs/<name>)")
    p.add_argument("--workers", type=int, metavar="W", help="worker processes (default: the number of cores)")
    p.add_argument("--seed", type=int, metavar="S", help="root seed (default: the sweep's)")
    p.add_argument("--trials", type=int, metavar="K", help="test trials per learned policy (default: the sweep's)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the sweep in --out: finished runs are kept, missing ones run")
    again.add_argument("--force", action="store_true",
                       help="replace the sweep in --out: its cells, report and heat map are removed first")
    add_cluster_argument(p)


def plan(sweep: Sweep, out: Path, episodes: int) -> list[Cell]:
    cells = []
    for scenario in sweep.scenarios:
        for setting in sweep.settings:
            overrides = setting.overrides_for(scenario)
            s = scenario
            for section, values in overrides.items():
                s = replace(s, section, **values)
            s = replace(s, "episode", episodes=episodes)
            for condition in sweep.conditions:
                label = f"{setting.label}/{condition}"
                cells.append(Cell(s, Condition(label, condition, overrides), out / scenario.scenario.name / label))
    return cells


def main(args) -> int:
    from coordinator.analysis.sweep import SWEEP_FILE, collect, write_sweep_report
    sweep = load_sweep(args.name)
    check_grid_flags(args)
    out = args.out or Path("runs") / sweep.name
    writable_dir(out)
    runs = args.runs or sweep.runs
    episodes = args.episodes or sweep.episodes
    seed = sweep.seed if args.seed is None else args.seed
    trials = args.trials or sweep.trials
    cells = plan(sweep, out, episodes)
    claim_out(out, cells, seed, resume=args.resume, force=args.force, held="a sweep or experiment",
              record={"sweep": sweep.name, "source": shown_source(sweep.source, SWEEP_DIR)})
    if args.force:
        (out / SWEEP_FILE).unlink(missing_ok=True)
    start = time.perf_counter()
    run_cells(cells, runs=runs, seed=seed, trials=trials, workers=args.workers, cluster=args.cluster,
              origin={"sweep": sweep.name})
    wanted = list(range(runs))
    found = [collect(c.path, c.scenario.scenario.name, c.condition.label.split("/")[0], c.condition.condition, wanted)
             for c in cells]
    columns = [(s.scenario.name, c) for s in sweep.scenarios for c in sweep.conditions]
    report = write_sweep_report(out, sweep.name, sweep.description, found, [s.label for s in sweep.settings], columns,
                                runs, episodes, time.perf_counter() - start)
    print(f"{sweep.name}: {len(cells)} cell(s) x {runs} run(s) x {episodes} episodes in "
          f"{time.perf_counter() - start:.1f} s; report: {report}")
    return 0
