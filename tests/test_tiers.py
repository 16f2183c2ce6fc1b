"""The suite's shape: two tiers, and test files that share through conftest.py's fixtures.

A test not marked slow that starts a process, a socket or a zenoh session fails.

A fresh pytest runs a few tests under this suite's conftest: each unmarked one that starts something
only a slow test may (a subprocess, a multiprocessing child, a network socket, a zenoh session; one of
them catching the guard's exception) must fail naming what it started, and the same under the slow
mark must pass. The fast tier's own run (``-m "not slow"``) is checked by the guard itself.
No test file imports another: what they share is a fixture or a helper module (tests/reference.py).
"""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent

CASES = '''
import multiprocessing
import socket
import subprocess

import pytest
import zenoh


def start_a_process():
    subprocess.run(["true"], check=True)


def start_a_spawned_child():
    p = multiprocessing.get_context("spawn").Process(target=print)
    p.start()
    p.join()


def bind_a_socket():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))


def open_a_session():
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    zenoh.open(conf).close()


def start_and_hide_it():
    try:
        start_a_process()
    except Exception:
        pass


WORK = [start_a_process, start_a_spawned_child, bind_a_socket, open_a_session, start_and_hide_it]


@pytest.mark.parametrize("work", WORK)
def test_fast(work):
    work()


@pytest.mark.slow
@pytest.mark.parametrize("work", WORK)
def test_slow(work):
    work()


def test_fast_and_quiet():
    for end in socket.socketpair():  # local, not a network
        end.close()
'''

WHAT = {"start_a_process": "a process", "start_a_spawned_child": "a process (fork_exec)",
        "bind_a_socket": "a network socket (bind)", "open_a_session": "a zenoh session",
        "start_and_hide_it": "a process"}


@pytest.mark.slow
def test_a_fast_test_that_starts_a_process_a_socket_or_a_session_fails(tmp_path):
    shutil.copy(TESTS / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_cases.py").write_text(CASES)
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", "--strict-markers",
                          "-o", "markers=slow: marked slow", "test_cases.py"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120)
    lines = out.stdout.splitlines()
    passed = sorted(line.split("::")[1] for line in lines if line.startswith("PASSED"))
    assert passed == sorted(["test_fast_and_quiet"] + [f"test_slow[{w}]" for w in WHAT]), out.stdout
    for work, what in WHAT.items():
        assert f"FAILED test_cases.py::test_fast[{work}]" in out.stdout
        assert f"test_cases.py::test_fast[{work}] started {what} but is not marked slow" in out.stdout, out.stdout


def test_no_test_file_imports_another():
    found = []
    for path in sorted(TESTS.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):  # from tests.test_x import y, from tests import test_x
                names = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            found += [f"{path.name}: {n}" for n in names if any(p.startswith(("test_", "conftest")) for p in n.split("."))]
    assert len(list(TESTS.glob("test_*.py"))) > 20  # the glob sees the suite
    assert found == []
