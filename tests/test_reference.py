"""The generated pages of the docs are current, and the rooms keep their boundaries."""

import ast
import subprocess
from pathlib import Path

import pytest

from coordinator.reference import layout

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
# The only product files allowed to import the rigs: the benchmark and fuzz commands' own rooms.
RIG_USERS = ("coordinator/rigs/", "coordinator/bench/", "coordinator/cli/fuzz.py", "coordinator/analysis/fuzzing.py")


def test_layout_page_is_current():
    assert (ROOT / layout.PAGE).read_text() == layout.render(ROOT), \
        "docs/reference/layout.md is stale: run python -m coordinator.reference"


def test_every_module_says_what_it_holds():
    for path in layout.tracked(ROOT):
        if path.endswith(".py"):
            assert layout.describe(path, (ROOT / path).read_text()), path


def _imports(text: str) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return names


def test_product_code_does_not_import_the_rigs():
    files = subprocess.run(["git", "ls-files", "*.py"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    offenders = [f for f in files if not f.startswith(("tests/",) + RIG_USERS)
                 and any(n.startswith("coordinator.rigs") for n in _imports((ROOT / f).read_text()))]
    assert offenders == []
