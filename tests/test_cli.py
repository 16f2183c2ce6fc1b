"""`dgaps run`: a smoke run, same-seed determinism, bad scenarios and bad flags."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from coordinator.cli.main import main
from coordinator.results import METRIC_COLUMNS, read_metrics


def run(tmp_path, name, *extra):
    out = tmp_path / name
    code = main(["run", "locomotion-15", "--episodes", "40", "--out", str(out), *extra])
    assert code == 0
    return out


@pytest.mark.parametrize("condition, shape", [("dgaps", (15, 256, 9)), ("central", (256, 9))])
def test_smoke_run_writes_its_files(tmp_path, condition, shape):
    out = run(tmp_path, condition, "--condition", condition, "--runs", "2", "--workers", "1")
    header = (out / "metrics.csv").read_text().splitlines()[0].split(",")
    assert tuple(header) == METRIC_COLUMNS
    m = read_metrics(out / "metrics.csv")
    assert m["run"].tolist() == [0] * 40 + [1] * 40
    assert m["episode"].tolist() == list(range(40)) * 2
    assert m["alpha"][0] == 0.01 and m["beta"][0] == 1.0
    for r in (0, 1):
        assert np.load(out / f"run-{r}" / "theta.npy").shape == shape
    summary = json.loads((out / "summary.json").read_text())
    assert summary["condition"] == condition and summary["seed"] == 0
    assert set(summary["final_smoothed_dx"]) == {"0", "1"}
    assert summary["versions"]["numba"] != "not installed"
    assert summary["wall_time_s"] > 0
    assert (out / "learning-curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
def test_same_seed_same_metrics_other_seed_other_metrics(tmp_path, schedule):
    flags = ["--condition", "dgaps", "--set", f"episode.schedule={schedule}"]
    a = run(tmp_path, "a", *flags, "--seed", "7")
    b = run(tmp_path, "b", *flags, "--seed", "7")
    c = run(tmp_path, "c", *flags, "--seed", "8")
    text = (a / "metrics.csv").read_bytes()
    assert text == (b / "metrics.csv").read_bytes()
    assert text != (c / "metrics.csv").read_bytes()


def test_modules_flag_resizes_the_robot(tmp_path):
    out = run(tmp_path, "m", "--condition", "dgaps", "--modules", "7")
    assert np.load(out / "run-0" / "theta.npy").shape == (7, 256, 9)


@pytest.mark.parametrize(
    "text, names",
    [
        ("[robot]\nmodules = 'ten'\n", "robot.modules"),
        ("[robot]\nlegs = 4\n", "robot.legs"),
        ("[episode]\nsteps = 0\n", "episode.steps"),
        ("[scenario]\ncondition = 'telepathy'\n", "scenario.condition"),
        ("[moon]\n", "[moon]"),
        ("[robot\n", "not valid TOML"),
    ],
)
def test_bad_scenario_is_one_line_naming_file_and_key(tmp_path, capsys, text, names):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    assert main(["run", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(bad) in err and names in err


def exit_code(argv) -> int:
    """main's status, whether it returns it or argparse exits with it."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.mark.parametrize(
    "flags, names",
    [
        (["--episodes", "0"], "--episodes"),
        (["--set", "robot.modules"], "section.key=value"),
        (["--set", "learning.alpha_start=-1"], "learning.alpha_start"),
        (["--condition", "nope"], "--condition"),
        (["--bogus"], "--bogus"),
    ],
)
def test_bad_flag_is_one_clear_line(tmp_path, capsys, flags, names):
    assert exit_code(["run", "locomotion-15", "--out", str(tmp_path / "o"), *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and names in err


def test_console_script_help_documents_every_flag():
    out = subprocess.run([sys.executable, "-m", "coordinator.cli.main", "run", "--help"],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    for flag in ("--engine", "--condition", "--modules", "--episodes", "--runs", "--seed", "--out", "--set"):
        assert flag in out


def children_of(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text()
    except OSError:
        return ""


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_sigterm_stops_the_worker_processes(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "coordinator.cli.main", "run", "locomotion-15", "--condition", "dgaps",
                             "--episodes", "1000000", "--runs", "2", "--workers", "2", "--out", str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        workers: set[int] = set()
        while len(workers) < 2 and time.monotonic() < deadline:
            workers = {c for c in children_of(proc.pid) if "spawn_main" in cmdline(c)}
            time.sleep(0.2)
        assert len(workers) == 2
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 130
        assert "interrupted" in proc.stderr.read()
        deadline = time.monotonic() + 10
        while any(alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(w) for w in workers)
    finally:
        proc.kill()
        proc.wait(timeout=10)
