"""``dgaps shape``: how compact learned gaits are, per condition, and the test of the thesis's figure 5-7 claim.

Core objects: ``add_arguments`` and ``main``. Each DIR is a run directory
(one condition); its label is the folder's name. Prints per condition the
policies with a gait, the median aspect ratio and layer count of their gait
trials and the share of those trials that are a two-layer thread; then every
pair of conditions' Mann-Whitney U tests. The work is
``coordinator.analysis.gait_shape.shape_study``, which writes shape.json and
shape.png into --out.
"""

import argparse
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
    from coordinator.analysis.gait_shape import shape_study

    if args.trials < 1:
        raise UserError(f"--trials must be at least 1, got {args.trials}")
    shapes, tests = shape_study(args.dirs, args.trials, args.out)
    print(f"{'condition':>20} {'with a gait':>12} {'aspect':>7} {'layers':>7} {'thread share':>13}")
    for label, s in shapes.items():
        print(f"{label:>20} {s['policies_with_a_gait']:>5} of {s['policies']:<4} {_fmt(s['aspect_median']):>7} "
              f"{_fmt(s['layers_median']):>7} {_fmt(s['thread_share'], '.0%'):>13}")
    for pair, t in tests.items():
        print(f"{pair}: aspect {t['aspect']['text']}; layers {t['layers']['text']}")
    print(f"written {args.out / 'shape.json'} and {args.out / 'shape.png'}")
    return 0
