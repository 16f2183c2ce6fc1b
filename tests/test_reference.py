"""The generated pages of the docs are current and hold what they say, and the rooms keep their boundaries.

Fast except the zenoh run directory (marked slow): pages rendered and the
site built in this process.
"""

import argparse
import ast
import html
import re
from pathlib import Path

import pytest

from coordinator.cli.main import main as dgaps
from coordinator.reference import PAGES, cli, layout, performance, run_directory

ROOT = Path(__file__).resolve().parents[1]
# The only product files allowed to import the rigs: the benchmark and fuzz commands' own rooms.
RIG_USERS = ("coordinator/rigs/", "coordinator/bench/", "coordinator/analysis/fuzzing.py")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.PAGE))
def test_every_generated_page_is_current(page):
    assert (ROOT / page.PAGE).read_text() == page.render(ROOT), \
        f"{page.PAGE} is stale: run python -m coordinator.reference"


def test_every_plot_of_the_performance_page_is_written():
    for name, (_, record) in performance.latest(ROOT).items():
        if performance.chart(record) is not None:
            assert (ROOT / performance.plot_path(name)).is_file(), name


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
    files = [p for p in layout.tracked(ROOT) if p.endswith(".py")]
    offenders = [f for f in files if not f.startswith(("tests/",) + RIG_USERS)
                 and any(n.startswith("coordinator.rigs") for n in _imports((ROOT / f).read_text()))]
    assert offenders == []


def test_the_cli_page_lists_every_command_and_flag_as_the_site_renders_it(tmp_path):
    from mkdocs.commands.build import build
    from mkdocs.config import load_config

    config = load_config(str(ROOT / "mkdocs.yml"), site_dir=str(tmp_path / "site"), strict=True)
    build(config)
    page = html.unescape((tmp_path / "site" / "reference" / "cli" / "index.html").read_text())
    ids = re.findall(r'<h[2-4] id="([^"]+)"', page)
    for words, parser in cli.commands():
        anchor = "dgaps-" + words.replace(" ", "-")
        assert anchor in ids, anchor
        section = page[page.index(f'id="{anchor}"'):]
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            for option in action.option_strings:
                assert f"<code>{option}</code>" in section, (words, option)


def test_a_local_run_directory_holds_the_table_and_no_more(tmp_path):
    out = tmp_path / "run"
    assert dgaps(["run", "locomotion-15", "--modules", "3", "--episodes", "2", "--out", str(out)]) == 0
    assert run_directory.unlisted(out) == []
    assert run_directory.missing(out, "local") == []


@pytest.mark.slow
def test_a_zenoh_run_directory_holds_the_table_and_no_more(tmp_path):
    out = tmp_path / "run"
    assert dgaps(["run", "locomotion-15", "--engine", "zenoh", "--modules", "3", "--episodes", "2",
                  "--condition", "agree-rc", "--record-actions", "--out", str(out)]) == 0
    assert run_directory.unlisted(out) == []
    assert run_directory.missing(out, "zenoh") == []


def test_the_performance_page_shows_a_record_as_the_bench_writes_it(tmp_path, monkeypatch):
    from coordinator.bench import record

    # git and platform.platform() start processes: the commit and the machine as a record holds them.
    monkeypatch.setattr(record, "commit", lambda: {"sha": "a" * 40, "dirty": False})
    monkeypatch.setattr(record, "machine", lambda: {"cores": 2, "memory_mb": 15990.1, "load_average": [1.2, 0.9, 0.7]})
    figures = {"scenario": "locomotion-15", "modules": 15, "episodes": 10000, "against": None,
               "conditions": {"dgaps": {"seconds": 1.11, "module_steps_per_s": 6.74e6},
                              "central": {"seconds": 0.89, "module_steps_per_s": 8.47e6}},
               "env": {"sequential": {"env_steps_per_s": 114e3}}}
    record.write_record(tmp_path / performance.RECORDS, "engine", figures, ["bench", "engine", "--record", "x"])
    (tmp_path / performance.PLOTS).mkdir(parents=True)
    assert performance.write_plots(tmp_path) == [performance.plot_path("engine")]
    page = performance.render(tmp_path)
    assert "## dgaps bench engine" in page and "dgaps bench engine --record x" in page
    assert "commit `aaaaaaaaaaaa`" in page and "cores 2; memory_mb 15,990; load_average 1.2, 0.9, 0.7" in page
    assert "| conditions | seconds | module_steps_per_s |" in page
    assert "| dgaps | 1.11 | 6,740,000 |" in page and "| central | 0.89 | 8,470,000 |" in page
    assert "| env | env_steps_per_s |" in page and "| sequential | 114,000 |" in page
    assert "| against | - |" in page
    assert "![dgaps bench engine](performance-engine.png)" in page
    assert (tmp_path / performance.plot_path("engine")).stat().st_size > 1000
