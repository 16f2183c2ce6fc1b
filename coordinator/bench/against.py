"""Another checkout's benchmark beside this one's, in turn: ``--against TREE`` of ``dgaps bench cpu``, ``zenoh``, ``profile``.

Core objects: ``Tree`` (a checkout of dgaps and the Python of its
environment), ``their_figures`` (one run of a ``dgaps bench`` sub-command
in another checkout, by that checkout's own command line, its figures read
back from the record it writes), ``alternately`` (K runs of this
checkout's and the other's, one after the other), ``runs_and_medians``
(those runs and their medians, as the benchmarks record them) and ``median``.

The other checkout runs its own code with its own Python (``TREE/.venv``
when there is one), so an older commit in a temporary worktree (``git
worktree add /tmp/old <commit>``) measures as it was, on the same machine
at the same time as this one: on a shared machine only such ratios mean
much.
"""

import json
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from coordinator.errors import UserError


@dataclass(frozen=True)
class Tree:
    """A checkout whose benchmark runs: its root and the Python of its environment."""

    root: Path
    python: str

    @classmethod
    def here(cls) -> "Tree":
        return cls(Path(__file__).resolve().parents[2], sys.executable)

    @classmethod
    def at(cls, root: Path) -> "Tree":
        root = root.resolve()
        if not (root / "coordinator" / "cli" / "main.py").is_file():
            raise UserError(f"--against {root}: not a dgaps checkout with coordinator/cli/main.py")
        venv = root / ".venv" / "bin" / "python"
        return cls(root, str(venv) if venv.is_file() else sys.executable)


def their_figures(tree: Tree, bench: str, args: list[str]) -> dict:
    """The figures of ``dgaps bench <bench> ARGS`` run by tree's own code (its record's ``figures``, with the
    record's ``commit``: which code they measured)."""
    with tempfile.TemporaryDirectory(prefix="dgaps-against-") as tmp:
        cmd = [tree.python, "-m", "coordinator.cli.main", "bench", bench, *args, "--record", tmp]
        done = subprocess.run(cmd, cwd=tree.root, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        records = sorted(Path(tmp).glob(f"{bench}-*.json"))
        if done.returncode != 0 or not records:
            last = done.stderr.strip().splitlines()[-1:] or ["no error output"]
            raise UserError(f"dgaps bench {bench} of {tree.root} failed (status {done.returncode}): {last[0]}")
        record = json.loads(records[-1].read_text())
        return {**record["figures"], "commit": record["commit"]}


def alternately(ours: Callable[[], dict], theirs: Callable[[], dict], repeat: int,
                note: Callable[[str], None]) -> tuple[list[dict], list[dict]]:
    """repeat runs of each, this checkout's first, then the other's, in turn: (this one's figures, the other's)."""
    mine, other = [], []
    for k in range(repeat):
        mine.append(ours())
        note(f"run {k + 1} of {repeat}: this checkout done")
        other.append(theirs())
        note(f"run {k + 1} of {repeat}: the other checkout done")
    return mine, other


def runs_and_medians(ours: Callable[[], dict], other: Tree | None, bench: str, args: list[str], repeat: int,
                     medians_of: Callable[[list[dict]], dict], note: Callable[[str], None]) -> dict:
    """repeat runs of ours (with other: of its ``dgaps bench <bench> ARGS`` in turn): the figures' ``medians``
    and ``runs``, each {"this": ..., "other": ...} (the other's None or [] without other)."""
    if other is None:
        mine, theirs = [ours() for _ in range(repeat)], []
    else:
        mine, theirs = alternately(ours, lambda: their_figures(other, bench, args), repeat, note)
    return {"medians": {"this": medians_of(mine), "other": medians_of(theirs) if theirs else None},
            "runs": {"this": mine, "other": theirs}}


def median(values) -> float:
    """The median (the lower middle one of an even count: a value that was measured)."""
    return statistics.median_low(list(values))
