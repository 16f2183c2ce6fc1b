"""What "the same learning run" means, as a function any driver's test can call.

Core objects: ``assert_same_run(a, b, theta_tol=..., ...)`` and
``run_of_dir`` (a run directory's files as a ``RunResult``). The reference
driver, the engine, the exchange cores, the in-memory stack and the zenoh
runtime are all held to this one contract, in the manner of PettingZoo's
shipped API tests: it is part of the package, not of the test suite, so a
new driver (or a user's own) checks itself against the engine with the same
call. It sits beside ``coordinator.results`` because it compares runs of
every room (engine, runtime) and reads their directories.

Two runs are the same when every field both have (not None) agrees: the
actions, dx, moves and exchange rounds exactly, theta and the agreed rewards
within their tolerances (floating-point sums of averaged counters in another
order differ in the last bits). A field can be left out by name (``ignore``)
where a driver cannot promise it (rounds that real time decides).
"""

from pathlib import Path

import numpy as np

from coordinator import results
from coordinator.engine.local import RunResult

EXACT = ("actions", "dx", "moves", "rounds")
"""Fields that must be equal element for element."""
CLOSE = ("theta", "agreed")
"""Fields compared to a tolerance (max absolute difference)."""


def assert_same_run(a, b, *, theta_tol: float = 0.0, agreed_tol: float = 0.0, ignore: tuple[str, ...] = ()) -> None:
    """AssertionError naming the first field (and index) where runs a and b differ.

    a and b are RunResult-like: attributes ``actions`` (episodes x T x N),
    ``dx``, ``moves``, ``rounds``, ``theta``, ``agreed``; a field that is None
    (or missing) on either side, or in ``ignore``, is not compared. At least
    the actions or dx must be compared.
    """
    compared = []
    tolerance = {"theta": theta_tol, "agreed": agreed_tol}
    for name in EXACT + CLOSE:
        x, y = getattr(a, name, None), getattr(b, name, None)
        if name in ignore or x is None or y is None:
            continue
        x, y = np.asarray(x), np.asarray(y)
        if x.shape != y.shape:
            raise AssertionError(f"{name}: shape {x.shape} against {y.shape}")
        if name in EXACT:
            if not np.array_equal(x, y):
                at = tuple(int(k) for k in np.argwhere(x != y)[0])
                raise AssertionError(f"{name} differ first at {at}: {x[at]!r} against {y[at]!r}")
        else:
            err = float(np.abs(x - y).max()) if x.size else 0.0
            if not err <= tolerance[name]:
                raise AssertionError(f"{name} differ by {err:.3g}, more than {tolerance[name]:g}")
        compared.append(name)
    if not {"actions", "dx"} & set(compared):
        raise AssertionError(f"nothing to compare: neither actions nor dx on both sides (compared {compared})")


def run_of_dir(run_dir: Path) -> RunResult:
    """The files of one run directory (metrics.csv, theta.npy, actions.npy if recorded) as a RunResult."""
    run_dir = Path(run_dir)
    metrics = results.read_metrics(run_dir / "metrics.csv")
    actions = run_dir / "actions.npy"
    return RunResult(dx=metrics["dx"], alpha=metrics["alpha"], beta=metrics["beta"], moves=metrics["moves"],
                     rounds=metrics["rounds"], theta=np.load(run_dir / "theta.npy"),
                     actions=np.load(actions) if actions.exists() else None)
