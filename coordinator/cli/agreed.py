"""``dgaps agreed``: the value neighbour averaging agrees on, against the mean reward, over many episodes.

Core objects: ``add_arguments`` and ``main``. For each run directory, every
learned policy plays --episodes test episodes of T steps; at each episode's
end the modules average their rewards with their face neighbours to
convergence (``coordinator.analysis.agreed_value``). Prints the quartiles of
the agreed value over the mean and of their difference, how often the agreed
value is below the mean, and how far it is from the (1 + degree)-weighted
mean; writes agreed.json into --out (the work:
``coordinator.analysis.agreed_value.agreed_study``). ``--learn SCENARIO``
adds the episodes of agree-end learning runs themselves (``--runs`` runs of
``--episodes`` episodes), the configurations the thesis's figure 5-4a example
comes from.
"""

import argparse
from pathlib import Path

from coordinator.cli.flags import at_least
from coordinator.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dirs", nargs="*", type=Path, metavar="DIR", help="run directories")
    p.add_argument("--episodes", type=int, default=100, metavar="K",
                   help="test episodes per policy, or learning episodes per run with --learn (default: 100)")
    p.add_argument("--learn", metavar="SCENARIO", help="also: agree-end learning runs of this scenario, every episode")
    p.add_argument("--runs", type=int, default=3, metavar="R", help="learning runs for --learn (default: 3)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed for --learn (default: 0)")
    p.add_argument("--out", type=Path, default=Path("."), metavar="DIR", help="where agreed.json goes (default: here)")


def _q(v: list[float] | None) -> str:
    return "—" if v is None else f"{v[1]:.2f} [{v[0]:.2f}, {v[2]:.2f}]"


def main(args) -> int:
    from coordinator.analysis.agreed_value import agreed_study

    at_least(("--episodes", args.episodes, 1), ("--runs", args.runs, 1))
    if not args.dirs and not args.learn:
        raise UserError("give run directories, --learn SCENARIO, or both")
    found = agreed_study(args.dirs, args.episodes, args.out, learn=args.learn, seed=args.seed, runs=args.runs)
    for name, s in found.items():
        weighted = ("" if s["max_error_of_weighted_mean"] is None else
                    f"; |agreed - (1 + degree)-weighted mean| <= {s['max_error_of_weighted_mean']:.1e}")
        print(f"{name}: {s['episodes']} episodes; mean reward {_q(s['mean_reward'])}, agreed {_q(s['agreed'])}, "
              f"agreed / mean {_q(s['ratio_agreed_to_mean'])} (median [quartiles]); agreed below the mean in "
              f"{s['share_agreed_below_mean']:.0%}, below half the mean in {s['share_ratio_below_half'] or 0:.1%}"
              f"{weighted}")
    print(f"written {args.out / 'agreed.json'}")
    return 0
