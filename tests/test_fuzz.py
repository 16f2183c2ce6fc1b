"""Hostile input at volume (``dgaps fuzz``): the stream, the pathological shapes, a slice of the command.

The in-process part runs every decoder over the seeded stream; the live part
starts a real zenoh run (6 modules) beside a hostile peer and checks that the
run equals the clean run of its seed, that every process counted what it
refused, and that no process is left.
"""

import json
import tracemalloc

import pytest

from coordinator.analysis.fuzzing import CLASSES, DECODERS, SHAPES, Tally, fuzz_decoders, shapes
from coordinator.cli.main import main
from protocol import experience
from protocol.envelope import Seal
from coordinator.processes.launcher import processes_mentioning

pytestmark = pytest.mark.timeout(300)


def test_every_pathological_shape_is_refused_by_every_decoder_in_bounded_memory():
    experience.warm_kernels()  # loading the kernels is not the input's cost
    seal = Seal("fuzz", b"k" * 32, sender=0)
    tally = Tally()
    tracemalloc.start()
    try:
        for name, data in shapes():
            tracemalloc.reset_peak()
            base = tracemalloc.get_traced_memory()[0]
            tally.feed(f"shape: {name}", data, seal)
            assert tracemalloc.get_traced_memory()[1] - base < 2 * 2**20, name  # at most about one copy of 1 MiB
    finally:
        tracemalloc.stop()
    assert tally.crash_count == 0
    assert len(SHAPES) == len(tally.classes) > 20
    for decoder in DECODERS:
        assert tally.outcomes[decoder, "accepted"] == 0, decoder


def test_a_slice_of_the_stream_crashes_no_decoder_and_counts_every_reject():
    report = fuzz_decoders(4000, seed=1)
    assert report["crashes"] == 0 and report["inputs"] == 4000
    drawn = {c.split(":")[0] for c in report["classes"]}
    assert drawn == set(CLASSES)
    outcomes = report["outcomes"]
    assert set(outcomes) == set(DECODERS)
    assert outcomes["envelope"]["accepted"] > 0  # sealed mutated messages open; their bodies go on
    assert {"forged", "malformed envelope", "foreign run"} <= set(outcomes["envelope"])
    for decoder in ("message", "experience"):
        assert outcomes[decoder].get("accepted", 0) > 0 and len(outcomes[decoder]) > 20  # many distinct reasons
    assert report["per_s"] > 0 and report["peak_rss_mib"] > 0


@pytest.mark.slow
def test_dgaps_fuzz_into_a_live_run_learns_nothing_and_counts_every_reject(tmp_path, capsys):
    out = tmp_path / "fuzz"
    rc = main(["fuzz", "--messages", "3000", "--live", "0.5", "--episodes", "20", "--rate", "500",
               "--out", str(out), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 0 and report["pass"]
    live = report["live"]
    # It publishes while the run lasts (at most 1 500): a fast machine may end the run first.
    assert 300 <= live["published"] <= 1500 and live["run_id_found"]
    assert live["equal_to_clean_run"] and live["crashes"] == 0
    assert live["captured"] > 100 and min(live["published_by_kind"].values()) >= 60
    for reason in ("forged", "foreign run", "malformed envelope", "replayed"):
        assert live["rejected"].get(reason, 0) > 0, reason
    assert json.loads((out / "fuzz.json").read_text())["live"]["published"] == live["published"]
    assert processes_mentioning(str(tmp_path)) == []


@pytest.mark.parametrize("flags, message", [
    (["--messages", "0"], "--messages must be at least 1"),
    (["--live", "1.5"], "--live must lie in 0..1"),
    (["--rate", "0"], "--rate must be positive"),
])
def test_bad_fuzz_flags_are_one_line_errors(capsys, flags, message):
    assert main(["fuzz", *flags]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
