"""`dgaps bench`: one command with sub-commands; the engine's table and ``--against`` timing another checkout's
engine in a child process; the codec table; the profile of a zenoh run; the JSON record ``--record`` writes."""

import json
import math
import subprocess
from pathlib import Path

import pytest

from coordinator.bench import cpu
from coordinator.bench.against import Tree, alternately, runs_and_medians, their_figures
from coordinator.bench.record import SCHEMA, write_record
from coordinator.cli.main import main

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_bench_against_a_checkout_prints_both_times_and_the_ratio(capsys):
    # This very checkout stands in for "another" one: the child imports it from the path given.
    code = main(["bench", "engine", "--episodes", "200", "--condition", "central", "--condition", "dgaps",
                 "--env-episodes", "0", "--against", str(ROOT)])
    out = capsys.readouterr().out.splitlines()
    assert code == 0
    assert out[1].split() == ["condition", "seconds", "module-steps/s", "episodes/s", "other", "s", "speed-up"]
    rows = {line.split()[0]: line.split() for line in out[2:]}
    assert set(rows) == {"central", "dgaps"}
    for cells in rows.values():
        ours, theirs, ratio = float(cells[1]), float(cells[4]), float(cells[5].rstrip("x"))
        assert ours > 0 and theirs > 0
        assert abs(ratio - theirs / ours) < 0.1 * ratio  # the table rounds the seconds


def test_bench_against_something_that_is_not_a_checkout_is_one_line(tmp_path, capsys):
    assert main(["bench", "engine", "--episodes", "5", "--against", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a dgaps checkout" in err


@pytest.mark.parametrize("argv,needle", [
    (["bench", "engine", "--condition", "nope"], "--condition nope: not one of"),
    (["bench", "engine", "--repeat", "0"], "--repeat must be at least 1"),
    (["bench", "hosts", "--modules", "1"], "--modules must be at least 2"),
    (["bench", "hosts", "--latency-ms", "-1"], "--latency-ms must be non-negative"),
    (["bench", "codec", "--repeat", "0"], "--repeat must be at least 1"),
    (["bench"], "the following arguments are required: BENCHMARK"),
    (["bench", "walk"], "invalid choice: 'walk'"),
    (["bench-zenoh"], "invalid choice: 'bench-zenoh'"),
])
def test_bench_bad_input_is_one_line_exit_2(argv, needle, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1].count(needle) == 1 and "error" in err.strip().splitlines()[-1]


def test_bench_sign_times_every_message_with_and_without_a_signature(capsys):
    assert main(["bench", "sign", "--messages", "5"]) == 0
    out = capsys.readouterr().out.splitlines()
    rows = [line.split() for line in out[1:]]
    assert [r[-6] for r in rows] == ["unsigned", "signed"] * 3
    for unsigned, signed in zip(rows[0::2], rows[1::2]):
        assert int(signed[-5]) - int(unsigned[-5]) == 64  # the signature's bytes
        assert float(unsigned[-1]) == 1.0 and float(signed[-2]) > 0 and float(unsigned[-2]) > 0


@pytest.mark.slow  # git says the commit
def test_bench_codec_prints_every_codec_and_records_the_same_figures(tmp_path, capsys):
    assert main(["bench", "codec", "--repeat", "3", "--record", str(tmp_path / "records")]) == 0
    out = capsys.readouterr().out.splitlines()
    (path,) = (tmp_path / "records").glob("codec-*.json")
    assert out[-1] == f"recorded in {path}"
    record = json.loads(path.read_text())
    assert record["schema"] == SCHEMA and record["bench"] == "codec"
    assert record["command"] == ["dgaps", "bench", "codec", "--repeat", "3", "--record", str(tmp_path / "records")]
    codecs = record["figures"]["codecs"]
    assert len(codecs) == 9  # eight encodings and the merge
    for row in codecs:
        line = next(x for x in out if x.startswith(row["what"]))
        cells = line[len(row["what"]):].split()
        assert int(cells[0]) == row["bytes"] > 0
        assert float(cells[1]) == round(row["encode_us"], 1) and row["encode_us"] > 0
    forms = record["figures"]["wire_forms"]
    assert [f["kind"] for f in forms] == ["act", "observe_all", "experience_share"]
    for f in forms:  # the same message as an array is shorter than as a map of field names
        assert 0 < f["array_bytes"] < f["map_bytes"] and f["array_decode_us"] > 0 and f["map_decode_us"] > 0
        line = next(x for x in out if x.startswith(f"{f['kind']}, array / map"))
        assert line.split()[4:7] == [str(f["array_bytes"]), "/", str(f["map_bytes"])]
    exchange = record["figures"]["exchange"]
    assert exchange["rounds"] > 0 and exchange["ms_per_round"] > 0
    assert f"{exchange['rounds']} rounds, {exchange['ms_per_round']:.2f} ms per round" in out[-2]


@pytest.mark.slow  # git says the commit
def test_a_record_names_the_commit_and_the_machine_and_never_overwrites(tmp_path):
    figures = {"a": 1.5, "nan": math.nan, "rows": [{"x": math.inf}]}
    first = write_record(tmp_path, "engine", figures, ["bench", "engine"])
    second = write_record(tmp_path, "engine", figures, ["bench", "engine"])
    assert first != second and first.name.startswith("engine-") and first.suffix == ".json"
    record = json.loads(first.read_text())
    assert record["figures"] == {"a": 1.5, "nan": None, "rows": [{"x": None}]}
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
    assert record["commit"]["sha"] == head.stdout.strip() and isinstance(record["commit"]["dirty"], bool)
    m = record["machine"]
    assert m["cores"] >= 1 and m["cpu_count"] >= m["cores"] and m["memory_mb"] > 0
    assert len(m["load_average"]) == 3 and m["python"].count(".") == 2
    assert m["numba"] != "not installed" and m["zenoh"] != "not installed"
    assert record["written"].endswith("Z") and record["command"] == ["dgaps", "bench", "engine"]


def test_a_record_directory_that_cannot_be_written_is_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "a-file").write_text("not a directory")
    assert main(["bench", "codec", "--record", str(tmp_path / "a-file" / "x")]) == 2
    err = capsys.readouterr()
    assert err.out == "" and "--record" in err.err and len(err.err.strip().splitlines()) == 1


@pytest.mark.slow
def test_bench_profile_says_where_the_cpu_goes_by_thread_and_step_of_the_path(tmp_path, capsys):
    argv = ["bench", "profile", "--modules", "4", "--episodes", "16", "--floor-steps", "50", "--floor-rounds", "50",
            "--record", str(tmp_path)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    (path,) = tmp_path.glob("profile-*.json")
    figures = json.loads(path.read_text())["figures"]
    this = figures["trees"]["this"]
    assert this["step"]["coordinator main"] > 0  # (a round's is the coordinator's beyond a step's: near 0)
    for what in ("step", "round"):
        assert this[what]["module main"] > 0 and this[what]["module zenoh rx"] > 0
        assert figures["floor"][what]["module main"] > 0 and figures["floor"][what]["module zenoh rx"] > 0
    steps = this["path"]["step"]["module"]
    for step in ("receive (zenoh pull)", "open envelope", "decode", "node or core", "encode", "send (zenoh put)"):
        assert steps[step][0] > 0 and steps[step][1] > 0, step
    assert 0 < sum(s for k, (s, _) in ((k, v) for k, v in steps.items() if k != "main")) <= steps["main"]
    assert this["wire"]["step"]["act"][0] == pytest.approx(4.0) and this["wire"]["step"]["observe_all"][0] == pytest.approx(1.0)
    assert this["wire"]["round"]["experience_share"][0] > 0
    assert "module main" in out and "main threads by step of the path" in out and "put on the wire per round" in out


@pytest.mark.parametrize("bench", ["profile", "cpu", "zenoh"])
def test_bench_against_something_that_is_not_a_checkout_is_refused_in_one_line(bench, tmp_path, capsys):
    assert main(["bench", bench, "--against", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a dgaps checkout" in err


@pytest.mark.slow  # a child process of this checkout's own command line
def test_another_checkouts_figures_are_its_own_benchmarks_record_taken_in_turn(capsys):
    notes = []
    mine, theirs = alternately(lambda: {"run": len(notes)}, lambda: their_figures(Tree.here(), "codec", ["--repeat", "5"]),
                               2, notes.append)
    assert mine == [{"run": 0}, {"run": 2}]  # this checkout's run first, then the other's, in turn
    assert len(notes) == 4 and "this checkout" in notes[0] and "other checkout" in notes[1]
    assert len(theirs) == 2 and theirs[0].keys() == theirs[1].keys() and len(theirs[0]) > 1
    assert len(theirs[0]["commit"]["sha"]) == 40  # the code the figures measured
    assert capsys.readouterr().out == ""  # the other's table is not printed, its figures are returned


def test_without_another_checkout_the_runs_are_this_ones_alone():
    runs = iter(range(3))
    done = runs_and_medians(lambda: {"run": next(runs)}, None, "cpu", [], 3, lambda rs: [r["run"] for r in rs],
                            lambda line: None)
    assert done == {"medians": {"this": [0, 1, 2], "other": None}, "runs": {"this": [{"run": 0}, {"run": 1}, {"run": 2}],
                                                                         "other": []}}


def test_the_cpu_medians_are_each_patterns_over_the_runs():
    def run(dgaps, floor, cores):
        return {"patterns": {"synchronous_step": {"dgaps_ms": dgaps, "floor_ms": floor, "cores_ms": cores,
                                                  "ratio": dgaps / floor}}}
    runs = [run(3.0, 1.0, 0.5), run(9.0, 2.0, 1.0), run(4.0, 1.0, 1.0)]
    [(key, got)] = cpu._medians(runs).items()
    assert key == "synchronous_step"
    assert got == {"dgaps_ms": 4.0, "ratio": 4.0, "over_bound": 2.0}  # each its own median: 2 = 3 / 1.5 and 4 / 2
