"""Claiming an output directory for a run or a grid: refused while it holds one, unless resume or force says what to do.

Core objects: ``claim_out(out, claim, *, resume, force)`` (the one rule)
and what a directory can hold: ``RunPlan`` (one ``dgaps run``: its
``run-<r>/`` folders and ``run.json``) and ``GridManifest`` (an experiment's
or a sweep's cells and ``experiment.json``; ``clear_grid`` removes one). Each
says whether out holds one, checks a resume against it, clears it and
writes itself; a refusal is a ``UserError``, with nothing touched.
"""

import json
import shutil
from pathlib import Path

from coordinator.errors import UserError

MANIFEST = "experiment.json"
"""The grid's record at the top of its directory: every cell's condition, seed and settings."""
REPORT_ENTRIES = (MANIFEST, "report.md", "statistics.json", "*.png")
"""What an experiment writes at the top of DIR besides its cells (glob patterns): what --force clears."""


def _as_read_back(value):
    """value as it reads back from JSON (tuples as lists), so that a resume compares like with like."""
    return json.loads(json.dumps(value))


class RunPlan:
    """One run's plan (``coordinator.results.PLAN_FILE``): condition, seed, engine and settings."""

    what = "a run"

    def __init__(self, plan: dict):
        self.plan = _as_read_back(plan)

    def held(self, out: Path) -> str | None:
        from coordinator import results

        held = results.run_entries(out)
        return ", ".join(p.name for p in held[:4]) + (", ..." if len(held) > 4 else "") if held else None

    def check(self, out: Path) -> None:
        """UserError when out holds a run made otherwise (nothing held: nothing to check)."""
        from coordinator import results

        if not results.run_entries(out):
            return
        old = results.read_plan(out)
        if old is None:
            raise UserError(f"--resume: {out} has no readable {results.PLAN_FILE} to check the settings against; "
                            f"use --force to replace it or another --out")
        for key in ("condition", "seed"):
            if old.get(key) != self.plan[key]:
                raise UserError(f"--resume: {out} was run with {key} {old.get(key)!r}, not {self.plan[key]!r}")
        for section, values in self.plan["settings"].items():
            for key, value in values.items():
                was = old.get("settings", {}).get(section, {}).get(key)
                if was != value:
                    raise UserError(f"--resume: {out} was run with {section}.{key} = {was!r}, not {value!r}; "
                                    f"give the run's own settings")

    def clear(self, out: Path) -> None:
        from coordinator import results

        results.clear_run(out)

    def write(self, out: Path) -> None:
        from coordinator import results

        results.write_plan(out, self.plan)


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v})
    return out


def clear_grid(out: Path) -> None:
    """Remove the grid in out: every cell its manifest names, the report, the figures, the manifest."""
    from coordinator import results

    try:
        keys = list(json.loads((out / MANIFEST).read_text())["cells"])
    except (FileNotFoundError, json.JSONDecodeError, KeyError, TypeError):
        keys = []
    for key in keys:
        cell = out / key
        results.clear_run(cell)
        for d in (cell, cell.parent):  # the cell's folder and its scenario's, once empty
            if d.is_dir() and d != out and not any(d.iterdir()):
                d.rmdir()
    for pattern in REPORT_ENTRIES:
        for p in out.glob(pattern):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


class GridManifest:
    """A grid's manifest: cell key -> condition, seed and settings, beside a record of what the grid is."""

    def __init__(self, cells: dict[str, dict], what: str, record: dict):
        self.cells = _as_read_back(cells)
        self.what = what
        self.record = record

    def held(self, out: Path) -> str | None:
        return MANIFEST if (out / MANIFEST).exists() else None

    def check(self, out: Path) -> None:
        """UserError when out already holds a cell made differently; the cells held are kept in the manifest."""
        path = out / MANIFEST
        if not path.is_file():
            return
        try:
            old = json.loads(path.read_text())["cells"]
        except (json.JSONDecodeError, KeyError, TypeError):
            raise UserError(f"{path}: not a dgaps experiment manifest; use another --out") from None
        for key, new in self.cells.items():
            if key not in old:
                continue
            was, now = _flat(old[key]), _flat(new)
            for k in sorted(set(was) | set(now)):
                if was.get(k) != now.get(k):
                    raise UserError(f"{out / key} holds runs made with {k} = {was.get(k)!r}, now {now.get(k)!r}; "
                                    f"use another --out or remove that folder")
        self.cells = {**old, **self.cells}

    def clear(self, out: Path) -> None:
        clear_grid(out)

    def write(self, out: Path) -> None:
        from protocol import files

        files.atomic_write_bytes(out / MANIFEST, (json.dumps({**self.record, "cells": self.cells}, indent=2)
                                                  + "\n").encode())


def claim_out(out: Path, claim: RunPlan | GridManifest, *, resume: bool, force: bool) -> None:
    """Make out ready for claim: refused (UserError, nothing touched) when out holds one and neither resume nor
    force says what to do, or resume meets one made otherwise; force clears what is there first."""
    shown = claim.held(out)
    if shown is not None and not (resume or force):
        raise UserError(f"{out} already holds {claim.what} ({shown}); add --resume to continue it, "
                        f"--force to replace it, or choose another --out")
    if force:
        claim.clear(out)
    claim.check(out)
    out.mkdir(parents=True, exist_ok=True)
    claim.write(out)
