"""Where a resumed run continues: the newest generation that every process of it holds intact.

Core objects: ``ResumePoint`` (the coordinator's checkpoint to continue
from, the journal rows it keeps, and what newer generation was passed over
and why) and ``resume_point`` (the files of one run directory -> a
ResumePoint; ``ValueError`` with one line when there is none).

A generation of P episodes is usable when the coordinator holds an intact
checkpoint of P episodes (``coordinator.json`` or its previous generation),
the journal holds at least P complete rows, and every module taking part at
P (not lost by then) holds an intact checkpoint of exactly P episodes (a
note that parses and an array whose hash is the note's,
``module_node.checkpoint``). The newest usable one wins, for every process
together: the coordinator continues from it, the journal is cut back to it
and every module starts from it, so the continuation is exact. Nothing is
deleted when no generation is usable. Read by the CLI (to say, before
anything starts, what a resume will do) and by the coordinator (to do it).
"""

from dataclasses import dataclass
from pathlib import Path

from coordinator.core.journal import JOURNAL_FILE, recover_rows, state_files
from module_node import checkpoint


@dataclass(frozen=True, slots=True)
class ResumePoint:
    """The generation a resume continues from."""

    state: dict
    """The coordinator's checkpoint (its episodes_done is the point)."""
    rows: list
    """The journal's first episodes_done complete rows."""
    passed_over: tuple[str, ...] = ()
    """Why each newer generation was not usable (empty: the newest was)."""

    @property
    def episodes(self) -> int:
        return self.state["episodes_done"]

    def notice(self) -> str | None:
        """One line saying what the resume fell back to, or None when it did not."""
        if not self.passed_over:
            return None
        return (f"resuming from episode {self.episodes}, the newest generation every process holds intact "
                f"({'; '.join(self.passed_over)})")


def _problem(run_dir: Path, state: dict, rows: int, modules: int) -> str | None:
    p = state["episodes_done"]
    if rows < p:
        return f"episode {p}: the journal holds {rows} complete rows"
    lost = {int(i) for i in state.get("lost", {})}
    for i in range(modules):
        if i not in lost and checkpoint.load(run_dir, i, p) is None:
            return f"episode {p}: module {i} holds no intact checkpoint of it"
    return None


def resume_point(run_dir: Path, run: int, modules: int) -> ResumePoint:
    """The newest usable generation of the run in run_dir; ValueError (one line) if none is."""
    run_dir = Path(run_dir)
    files = state_files(run_dir)
    states = sorted((s for s in files.values() if s is not None), key=lambda s: -s["episodes_done"])
    rows = recover_rows(run_dir / JOURNAL_FILE, run)
    passed = [f"{name} is damaged" for name, state in files.items() if state is None]
    if not states:
        raise ValueError(f"{run_dir} has no intact coordinator checkpoint (coordinator.json and its previous "
                         f"generation are missing or damaged); nothing was changed")
    for state in states:
        problem = _problem(run_dir, state, len(rows), modules)
        if problem is None:
            return ResumePoint(state, rows[:state["episodes_done"]], tuple(passed))
        passed.append(problem)
    raise ValueError(f"{run_dir}: no generation is held intact by every process ({'; '.join(passed)}); "
                     f"nothing was changed")
