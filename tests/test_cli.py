"""The CLI: `dgaps run` (smoke run, same-seed determinism, bad scenarios and flags, an --out that holds a run,
progress), fast help, --version, `dgaps list`, interrupted commands, analysis errors, shareable summaries."""

import ast
import io
import json
import signal
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import coordinator
import coordinator.progress as progress_mod
from coordinator.analysis.errors import AnalysisError
from coordinator.analysis.evaluation import evaluate_dir
from coordinator.cli.bench import SUBCOMMANDS
from coordinator.cli.main import COMMANDS, main, resume_command
from coordinator.progress import JournalProgress, Progress
from coordinator.results import METRIC_COLUMNS, read_metrics
from scenarios.experiment import shipped_experiments
from scenarios.conditions import CONDITIONS
from scenarios.loader import SCENARIO_DIR, load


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
        ("", "no [robot] section"),
        ("[scenario]\nname = 'x'\n", "no [robot] section"),
        ("[robot]\nmodules = 4\n", "no [episode] section"),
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


@pytest.mark.slow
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


@pytest.mark.slow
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
        err = proc.stderr.read()
        assert f"interrupted; to continue: dgaps run locomotion-15 --condition dgaps --episodes 1000000 --runs 2 " \
               f"--workers 2 --out {tmp_path} --resume" in err
        deadline = time.monotonic() + 10
        while any(alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(w) for w in workers)
    finally:
        proc.kill()
        proc.wait(timeout=10)



# ---------------------------------------------------------------------------
# Fast help, --version, dgaps list

HEAVY = ("numba", "scipy", "matplotlib", "zenoh", "numpy")


def imported_by(argv: list[str]) -> list[str]:
    """The heavy modules a `dgaps ARGV` (exiting through argparse) leaves in sys.modules."""
    code = ("import sys\nfrom coordinator.cli.main import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n"
            "    pass\nprint('heavy:', *sorted(m for m in sys.modules if m.split('.')[0] in %r))" % (HEAVY,))
    out = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60, check=True)
    assert "usage: dgaps" in out.stdout
    return out.stdout.strip().splitlines()[-1].split()[1:]


@pytest.mark.parametrize("command", [None, *COMMANDS, *(f"bench {sub}" for sub in SUBCOMMANDS)])
@pytest.mark.slow
def test_help_imports_no_heavy_module(command):
    argv = ["--help"] if command is None else [*command.split(), "--help"]
    assert imported_by(argv) == []


def test_version_is_the_installed_one(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"dgaps {metadata.version('dgaps')}"


def test_list_names_every_scenario_condition_and_experiment(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out.splitlines()
    for name in [p.stem for p in SCENARIO_DIR.glob("*.toml")] + list(CONDITIONS) + shipped_experiments():
        line = next(x for x in out if x.split()[:1] == [name])
        assert len(line.split()) > 3  # the name and a line on what it is
    assert main(["list", "conditions"]) == 0
    assert len(capsys.readouterr().out.splitlines()) == 1 + len(CONDITIONS)


# ---------------------------------------------------------------------------
# An --out that holds a run; interrupted commands


def mtimes(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in sorted(out.rglob("*")) if p.is_file()}


def test_an_out_holding_a_run_is_refused_unless_resume_or_force(tmp_path, capsys):
    out = run(tmp_path, "o", "--condition", "dgaps", "--runs", "2", "--workers", "1")
    (out / "render-run-0.png").write_bytes(b"stale")
    (out / "notes.txt").write_text("mine")
    before = mtimes(out)
    capsys.readouterr()
    assert main(["run", "locomotion-15", "--episodes", "5", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "already holds a run" in err[0] and "--resume" in err[0] and "--force" in err[0]
    assert mtimes(out) == before
    # --resume with other settings: refused, nothing touched.
    assert main(["run", "locomotion-15", "--episodes", "40", "--condition", "dgaps", "--seed", "3", "--out", str(out),
                 "--resume"]) == 2
    assert "seed" in capsys.readouterr().err and mtimes(out) == before
    # --resume with the same settings and one more run: the old runs are kept as they are.
    assert main(["run", "locomotion-15", "--episodes", "40", "--condition", "dgaps", "--runs", "3", "--workers", "1",
                 "--out", str(out), "--resume"]) == 0
    after = mtimes(out)
    assert all(after[f"run-{r}/metrics.csv"] == before[f"run-{r}/metrics.csv"] for r in (0, 1))
    assert read_metrics(out / "metrics.csv")["run"].tolist() == [0] * 40 + [1] * 40 + [2] * 40
    # --force: a fresh run; the old runs and renders are gone, files not dgaps's stay.
    assert main(["run", "locomotion-15", "--episodes", "5", "--condition", "dgaps", "--out", str(out), "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["learning-curve.png", "metrics.csv", "notes.txt", "run-0",
                                                     "run.json", "summary.json"]
    assert read_metrics(out / "metrics.csv")["episode"].tolist() == list(range(5))
    assert exit_code(["run", "locomotion-15", "--out", str(out), "--resume", "--force"]) == 2


def test_resume_command_is_the_same_words_with_resume():
    assert resume_command(["run", "x y.toml", "--force", "--out", "o"]) == "dgaps run 'x y.toml' --out o --resume"
    assert resume_command(["experiment", "e", "--resume"]) == "dgaps experiment e --resume"


def test_a_zenoh_run_of_the_full_budget_needs_episodes(tmp_path, capsys):
    out = tmp_path / "z"
    assert main(["run", "locomotion-15", "--engine", "zenoh", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "100000 episodes" in err[0] and "--episodes" in err[0] and " h " in err[0]
    assert not out.exists()


# ---------------------------------------------------------------------------
# Progress


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_off_a_terminal_is_a_line_with_smoothed_dx_rate_and_time_left():
    log = io.StringIO()
    p = Progress(300, "job", every=0.0, stream=log)
    p.episodes([1.0] * 100)
    p.episodes([3.0] * 100)
    p.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 3
    assert "rate not known yet" in lines[0] and "left" not in lines[0]  # one report says nothing of the pace
    assert lines[1].startswith("job: 200/300 ep (67 %), smoothed dx 3.00, ")  # the latest 100 episodes
    assert "ep/s" in lines[1] and "elapsed" in lines[1] and "left" in lines[1]


def test_progress_on_a_terminal_is_a_bar_showing_smoothed_dx():
    tty = Terminal()
    p = Progress(10, "job", stream=tty)
    p.episodes([0.5, 1.5])
    p.close()
    assert "dx 1.00" in tty.getvalue() and "2/10" in tty.getvalue()


def test_progress_estimates_once_after_the_first_episodes():
    log = io.StringIO()
    p = Progress(100, "zenoh", every=1e9, estimate_after=10, stream=log)
    for _ in range(12):
        p.episodes([0.0])
    assert log.getvalue().count("at that pace the 100 take about") == 1


def test_journal_progress_reads_whole_rows_once(tmp_path):
    log = io.StringIO()
    p = Progress(10, "z", every=1e9, stream=log)
    follow = JournalProgress(tmp_path, p)
    journal = tmp_path / "episodes.csv"
    follow(0)  # no journal yet
    header = ",".join(METRIC_COLUMNS) + "\n"
    rows = [f"0,{e},0.01,1.0,{e / 10!r},3,0\n" for e in range(6)]
    journal.write_text(header + "".join(rows[:3]) + rows[3][:5])  # a torn last row
    follow(3)
    assert p.n == 3 and list(p.recent) == [0.0, 0.1, 0.2]
    journal.write_text(header + "".join(rows[:2]))  # a resume keeps episodes 0, 1 and replays from 2
    follow(2)
    journal.write_text(header + "".join(rows))
    follow(6)
    assert p.n == 6 and list(p.recent) == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]


def test_dgaps_run_off_a_terminal_prints_progress_lines(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(progress_mod, "EVERY", 0.0)
    run(tmp_path, "p", "--condition", "dgaps")
    err = capsys.readouterr().err
    assert "dgaps: 40/40 ep (100 %), smoothed dx " in err


# ---------------------------------------------------------------------------
# Analysis errors; summaries that can be shared


def test_analysis_raises_its_own_error_and_never_imports_the_cli(tmp_path, capsys):
    with pytest.raises(AnalysisError, match="no summary.json"):
        evaluate_dir(tmp_path)
    assert main(["evaluate", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dgaps evaluate: error: ") and "no summary.json" in err[0]
    analysis = Path(coordinator.__file__).parent / "analysis"
    for path in analysis.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.startswith("coordinator.cli") for n in names), path


def test_a_summary_names_a_shipped_scenario_by_name(tmp_path):
    out = run(tmp_path, "s", "--condition", "dgaps")
    text = (out / "summary.json").read_text()
    assert json.loads(text)["scenario_file"] == "locomotion-15"
    assert str(SCENARIO_DIR.parent) not in text


@pytest.mark.parametrize("command", [["run", "locomotion-15", "--engine", "zenoh", "--episodes", "2"],
                                     ["run", "locomotion-15", "--episodes", "2"], ["faults", "locomotion-15"],
                                     ["experiment", "exact-mean"], ["fuzz"]])
@pytest.mark.parametrize("where", ["/proc/nope", "a-file/x"])
def test_an_impossible_or_unwritable_out_is_one_line_and_exit_2(tmp_path, capsys, command, where):
    (tmp_path / "a-file").write_text("not a directory")
    out = where if where.startswith("/") else str(tmp_path / where)
    assert main([*command, "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"--out {out}: cannot write there" in err, err
