"""The repository speaks of the project only, and its docs name only what exists.

Fast: files read in this process, no command run. Three checks over every
tracked text file: no words about how the project was built (work sessions,
helpers, issue numbers, dates of work, other work beside a measurement); no
path of the repository named that does not exist (in code, comments and
docs alike) and no link of a page that goes nowhere; and no ``dgaps`` command
in the docs that the command line does not have.
"""

import re
from pathlib import Path

import pytest

from coordinator.reference import cli
from coordinator.reference.layout import tracked

ROOT = Path(__file__).resolve().parents[1]
THIS = "tests/test_docs.py"
TEXT = (".py", ".md", ".toml", ".yml", ".cfg", ".txt", "")
RECORDS = "benchmarks/"
"""Benchmark records: data that carries the time it was measured."""
FORBIDDEN = [
    (r"\bsessions?\s+\d+\b", "a work session by number"),
    (r"\bsessions'", "work sessions"),
    (r"\b(?:other|another|previous|earlier|next)\s+sessions?\b", "work sessions"),
    (r"\b(?:this|the)\s+session's\s+(?:start|end|work)\b", "a work session"),
    (r"\b(?:other|another|two|three|the other)\s+helpers?\b", "helpers"),
    (r"\bhelpers'\s+(?:work|tests|runs|builds|suites)\b", "helpers"),
    (r"\bissues?\s+#?\d+", "an issue number"),
    (r"\bthe\s+issue\b", "the issue tracker"),
    (r"\bdesign\s+brief\b", "the project's own brief"),
    (r"\bbeside\s+other\s+(?:work|tests|runs)\b", "other work beside a measurement"),
    (r"\brounds?\s+of\s+(?:the\s+project's\s+own\s+)?work\b", "rounds of work"),
    (r"\b(?:science\s+)?grids?\s+paused\b", "other work beside a measurement"),
    (r"\b(?:before|after|until|since)\s+this\s+change\b", "a change, as history"),
    (r"\b20\d\d-[01]\d-[0-3]\d\b", "a date"),
    (r"\b\d\d:\d\d(?:-\d\d:\d\d)?\s+UTC\b", "a time of day"),
    (r"\bthe\s+seed's\b|\bbeyond\s+the\s+seed\b", "'the seed' for the thesis (write 'the thesis')"),
    (r"/work/|\.\./shared\b", "a path outside the repository"),
]
PACKAGES = ("coordinator", "module_node", "protocol", "scenarios", "tests", "examples", "docs", "benchmarks")
PATH = re.compile(r"(?<![\w/.-])((?:" + "|".join(PACKAGES) + r"|\.ci)/[\w./-]*[\w/])")
DOTTED = re.compile(r"^((?:coordinator|module_node|protocol|scenarios)(?:\.\w+)+)$")
FILE_SUFFIXES = (".json", ".jsonl", ".csv", ".npy", ".toml", ".log", ".md", ".png", ".py")
"""A dotted name ending so is a file's name (`coordinator.json`), not a module's."""
LINK = re.compile(r"\]\(([^)\s]+)\)")
CODE = re.compile(r"`([^`\n]+)`")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
COMMAND = re.compile(r"(?<![\w/-])dgaps ([a-z][a-z-]*)(?: ([a-z][a-z-]*))?")


def _text_files() -> list[str]:
    return [p for p in tracked(ROOT) if Path(p).suffix in TEXT and not p.startswith(RECORDS)]


def _pages() -> list[str]:
    return [p for p in tracked(ROOT) if p.endswith(".md")]


@pytest.mark.parametrize("pattern, what", FORBIDDEN)
def test_no_file_tells_how_the_project_was_built(pattern, what):
    rule = re.compile(pattern, re.I if "UTC" not in pattern else 0)
    hits = []
    for path in _text_files():
        if path == THIS:
            continue
        for n, line in enumerate((ROOT / path).read_text(errors="replace").splitlines(), 1):
            if rule.search(line):
                hits.append(f"{path}:{n}: {line.strip()[:120]}")
    assert hits == [], f"{what}:\n" + "\n".join(hits)


def test_the_word_check_catches_what_it_should():
    n = 12  # the phrases built here, so that this file does not carry them whole
    bad = [f"measured in session {n}", "beside other work", f"as issue {n} asks", f"on 2026-12-{n}", f"15:{n} UTC",
           "the seed's figure 5-3", "beyond the design brief", "another helper's tests"]
    good = ["a zenoh session", "each child in a session of its own", "the random seed", "helpers of the hot loops",
            "tissue 5", "issued 3"]
    rules = [re.compile(p, re.I if "UTC" not in p else 0) for p, _ in FORBIDDEN]
    assert [b for b in bad if not any(r.search(b) for r in rules)] == []
    assert [g for g in good if any(r.search(g) for r in rules)] == []


def _exists(path: str, files: list[str]) -> bool:
    """A path of the tree, or the start of one's name (``coordinator/cli/bench`` for its bench modules)."""
    path = path.rstrip(".")
    return (ROOT / path).exists() or any(f.startswith(path) for f in files)


def test_every_repository_path_named_exists():
    missing = []
    files = tracked(ROOT)
    for path in _text_files():
        text = (ROOT / path).read_text(errors="replace")
        for found in PATH.findall(text):
            if not _exists(found, files):
                missing.append(f"{path}: {found}")
    assert missing == []


def _module_names(dotted: str) -> bool:
    """A dotted name resolves to a module of the tree, then (maybe) a name that module defines."""
    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        base = ROOT.joinpath(*parts[:k])
        source = base.with_suffix(".py") if base.with_suffix(".py").is_file() else base / "__init__.py"
        if source.is_file():
            rest = parts[k:]
            return not rest or re.search(rf"^\s*(?:def|class)\s+{rest[0]}\b|^\s*{rest[0]}\s*[:=]|"
                                         rf"import .*\b{rest[0]}\b", source.read_text(), re.M) is not None
    return False


def test_every_module_the_docs_name_exists():
    missing = []
    for page in _pages():
        for span in CODE.findall((ROOT / page).read_text()):
            match = DOTTED.match(span.strip().split("(")[0])
            if match and not match.group(1).endswith(FILE_SUFFIXES) and not _module_names(match.group(1)):
                missing.append(f"{page}: {span}")
    assert missing == []


def test_every_link_of_a_page_goes_somewhere():
    broken = []
    for page in _pages():
        for target in LINK.findall(FENCE.sub("", (ROOT / page).read_text())):
            if re.match(r"^[a-z]+:", target) or target.startswith("#"):
                continue
            if not (ROOT / page).parent.joinpath(target.split("#")[0]).exists():
                broken.append(f"{page}: {target}")
    assert broken == []


def test_every_command_the_docs_name_exists():
    paths = {words for words, _ in cli.commands()}
    wrong = []
    for page in _pages():
        text = (ROOT / page).read_text()
        code = FENCE.findall(text) + CODE.findall(FENCE.sub("", text))
        for snippet in code:
            for first, second in COMMAND.findall(snippet):
                nested = any(p.startswith(first + " ") for p in paths)
                if first not in paths or (nested and second and f"{first} {second}" not in paths):
                    wrong.append(f"{page}: dgaps {first} {second}".rstrip())
    assert wrong == []
