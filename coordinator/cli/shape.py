"""``dgaps shape``: how compact learned gaits are, per condition, and the test of the thesis's figure 5-7 claim.

Core objects: ``add_arguments`` and ``main``. Each DIR is a run directory
(one condition); its label is the folder's name. Prints per condition the
policies with a gait, the median aspect ratio and layer count of their gait
trials and the share of those trials that are a two-layer thread; then every
pair of conditions' Mann-Whitney U tests (``coordinator.analysis.gait_shape``).
Writes shape.json and shape.png into --out.
"""

import argparse
import itertools
import json
from pathlib import Path

from coordinator.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dirs", nargs="+", type=Path, metavar="DIR", help="run directories, one per condition")
    p.add_argument("--trials", type=int, default=10, metavar="K", help="test trials per policy (default: 10)")
    p.add_argument("--out", type=Path, default=Path("."), metavar="DIR",
                   help="where shape.json and shape.png go (default: here)")


def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "—" if v is None else format(v, spec)


def main(args) -> int:
    from coordinator.analysis.gait_shape import compare, shape_figure, shape_of_dir, summary
    from protocol import files

    if args.trials < 1:
        raise UserError(f"--trials must be at least 1, got {args.trials}")
    labels = [d.name for d in args.dirs]
    if len(set(labels)) != len(labels):
        raise UserError(f"two DIRs share the folder name {labels!r}; each names a condition")
    shapes = {label: summary(shape_of_dir(d, trials=args.trials)) for label, d in zip(labels, args.dirs)}
    print(f"{'condition':>20} {'with a gait':>12} {'aspect':>7} {'layers':>7} {'thread share':>13}")
    for label, s in shapes.items():
        print(f"{label:>20} {s['policies_with_a_gait']:>5} of {s['policies']:<4} {_fmt(s['aspect_median']):>7} "
              f"{_fmt(s['layers_median']):>7} {_fmt(s['thread_share'], '.0%'):>13}")
    tests = {}
    for a, b in itertools.combinations(labels, 2):
        tests[f"{a} vs {b}"] = t = compare(shapes[a], shapes[b])
        print(f"{a} vs {b}: aspect {t['aspect']['text']}; layers {t['layers']['text']}")
    args.out.mkdir(parents=True, exist_ok=True)
    files.atomic_write_bytes(args.out / "shape.json", (json.dumps(
        {"dirs": {label: str(d) for label, d in zip(labels, args.dirs)}, "trials": args.trials,
         "conditions": shapes, "tests": tests}, indent=2) + "\n").encode())
    shape_figure(shapes, f"gait shape, {args.trials} test trials per policy (medians over gait trials per policy)",
                 args.out / "shape.png")
    print(f"written {args.out / 'shape.json'} and {args.out / 'shape.png'}")
    return 0
