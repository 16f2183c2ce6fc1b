"""``dgaps bandwidth``: the table, the JSON, the plot, the thesis's 2T bound, and the transport's byte counts."""

import contextlib
import io
import json
import math

import numpy as np
import pytest

from coordinator.analysis import bandwidth as bw
from coordinator.cli.main import main
from coordinator.core.exchange_clock import clock_for
from coordinator.simulation.memory_bus import BUS_TIMING, exchange
from protocol.streams import gossip_stream
from module_node.cores import make_core
from protocol import experience
from protocol import messages as m
from scenarios.conditions import CONDITIONS
from scenarios.loader import load, replace

T = 12
SMALL = ["locomotion-15", "--set", "robot.modules=6", "--set", f"episode.steps={T}",
         "--set", "agreement.gossip_rounds=30", "--set", "agreement.tolerance=1e-4",
         "--episodes", "200", "--sample", "3"]
"""A 6-module robot, short episodes and exchanges: the whole command in seconds (--episodes, --sample last)."""


@pytest.fixture(scope="module")
def table_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bandwidth")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["bandwidth", *SMALL, "--out", str(out)])
    return code, buf.getvalue(), out


def rows(text: str, scheme: str) -> list[list[str]]:
    """The table rows of one scheme, split into cells, in print order."""
    return [line.split() for line in text.splitlines() if line.split()[:1] == [scheme]]


def test_table_has_every_scheme_and_condition(table_run):
    code, text, out = table_run
    assert code == 0
    for scheme in experience.SCHEMES:
        # untrained and learned policy, for agree-rc, flood-id and gossip (agree-end carries no experience)
        assert len(rows(text, scheme)) == 2 * 3, scheme
    for condition in bw.MEASURED_EXCHANGES:
        assert sum(line.startswith(f"{condition}:") for line in text.splitlines()) == 2
    assert "untrained (theta = 0)" in text and "after 200 episodes of central" in text
    assert f"2T = {2 * T} symbols" in text


def test_json_has_the_table_numbers(table_run):
    _, text, out = table_run
    report = json.loads((out / "bandwidth.json").read_text())
    # The printed table is format_table of the file's numbers...
    assert text.splitlines()[:-1] == bw.format_table(report).splitlines()
    # ...and the cells read back are those numbers.
    blocks = [ex for pol in report["policies"] for ex in pol["exchanges"] if ex["payload"] is not None]
    for scheme in experience.SCHEMES:
        for cells, ex in zip(rows(text, scheme), blocks, strict=True):
            for k, group in enumerate(("own", "averaged", "per_module_episode")):
                st = ex["payload"][scheme][group]
                got = cells[1 + 3 * k: 4 + 3 * k]
                if st is None:
                    assert got == ["-"] * 3
                else:
                    assert [float(c) for c in got] == pytest.approx([st["mean"], st["median"], st["max"]], abs=0.051)


def test_history_is_the_codec_size_within_the_2t_bound(table_run):
    _, _, out = table_run
    report = json.loads((out / "bandwidth.json").read_text())
    bound = report["bound"]
    assert bound["symbols"] == 2 * T and bound["bytes_packed"] == math.ceil(1.5 * T)
    size = 2 + math.ceil(1.5 * T)  # tag, varint T, T observation bytes, T 4-bit actions
    assert bound["history_payload"] == size
    seen = 0
    for pol in report["policies"]:
        for ex in pol["exchanges"]:
            if ex["payload"] is None:
                continue
            own = ex["payload"]["history"]["own"]
            assert ex["payload"]["history"]["averaged"] is None  # fractional counters have no history
            if own is None:
                continue
            seen += 1
            assert own["mean"] == own["max"] == size
            assert own["max"] <= bound["bytes_at_8_bits_per_symbol"]
    assert seen == 4  # agree-rc and flood-id, both policies
    sweep = report["sweep"]
    for t, st, limit in zip(sweep["steps"], sweep["history"], sweep["bound_bytes_at_8_bits_per_symbol"], strict=True):
        assert st["mean"] == st["max"] == experience.cost("history", np.zeros((t, 2), dtype=np.int64))
        assert st["max"] <= limit == 2 * t


def test_rle_sparse_dense_order_for_own_experience(table_run):
    _, _, out = table_run
    report = json.loads((out / "bandwidth.json").read_text())
    checked = 0
    for pol in report["policies"]:
        for ex in pol["exchanges"]:
            if ex["payload"] is None or ex["payload"]["rle"]["own"] is None:
                continue
            p = ex["payload"]
            for key in ("mean", "max"):
                assert p["rle"]["own"][key] <= p["sparse"]["own"][key] <= p["dense"]["own"][key]
            assert p["dense"]["own"]["max"] == 2 + 9 * 256  # integer mode: one varint byte per count
            checked += 1
    assert checked == 4
    sweep = report["sweep"]
    assert [st["max"] for st in sweep["dense"]] == [2 + 9 * 256] * len(sweep["steps"])
    for scheme in ("sparse", "sorted", "rle"):
        means = [st["mean"] for st in sweep[scheme]]
        assert means == sorted(means), scheme  # longer episodes, more experience


def test_plot_and_report_files(table_run):
    _, text, out = table_run
    png = (out / "bandwidth-vs-T.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert text.splitlines()[-1].endswith("bandwidth-vs-T.png")


def test_json_flag_prints_the_report(tmp_path, capsys):
    args = ["bandwidth", *SMALL[:-4], "--episodes", "20", "--sample", "2", "--exchange", "flood-id", "--json",
            "--out", str(tmp_path)]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads((tmp_path / "bandwidth.json").read_text())
    assert [ex["condition"] for pol in printed["policies"] for ex in pol["exchanges"]] == ["flood-id"] * 2
    # Flooding sends only own counters, so every scheme is defined per module-episode too.
    for scheme in experience.SCHEMES:
        assert printed["policies"][0]["exchanges"][0]["payload"][scheme]["per_module_episode"] is not None


def test_every_end_of_episode_exchange_of_the_table_is_measured():
    # The parameter conditions' reward stage is agree-end's exchange; their theta is the engine's count.
    assert set(bw.MEASURED_EXCHANGES) == {
        c.name for c in CONDITIONS.values() if c.module_exchange and c.when == "episode end" and not c.averages_parameters}


def test_wire_size_is_the_encoded_length():
    s = replace(replace(load("locomotion-15"), "robot", modules=5, width=2), "episode", steps=10)
    s = replace(s, "agreement", gossip_rounds=6, tolerance=1e-3)
    played = [bw.play_sample(s, np.zeros((256, 9)), 1.0, seed=3, episode=k) for k in range(2)]
    checked = set()
    for condition in bw.MEASURED_EXCHANGES:
        bus = bw.CountingBus(4, clock_first=condition == "flood-id")
        cores = {i: make_core(condition, i, s.agreement, gossip_rng=gossip_stream(3, 0, i), gossip_interval=1.0)
                 for i in range(s.robot.modules)}
        clock = clock_for(condition, s.agreement, BUS_TIMING)
        for e, ep in enumerate(played):
            bus.clear()
            exchange(bus, cores, clock, e, ep.lattice, ep.rewards, ep.counts)
            for sent in bus.log:
                assert sent.wire == len(m.encode(sent.msg))
                checked.add((sent.msg.kind, len(getattr(sent.msg, "experience", b"")) > 255))
    # every kind, and payloads on both sides of msgpack's bin8/bin16 boundary
    assert {kind for kind, _ in checked} == {"experience_share", "flood", "gossip", "reward_share", "round_done",
                                             "round_tick"}
    assert ("experience_share", False) in checked and ("experience_share", True) in checked


def test_own_counters_are_told_apart_from_averaged():
    s = replace(replace(load("locomotion-15"), "robot", modules=4, width=2), "episode", steps=8)
    played = [bw.play_sample(s, np.zeros((256, 9)), 1.0, seed=1, episode=0)]
    got = bw.measure_exchange(s, "agree-rc", played)
    lat = played[0].lattice
    degrees = sum(len(lat.neighbours(i)) for i in range(lat.n))
    assert got["payload"]["rle"]["own"]["n"] == degrees  # round 0: one message per (module, neighbour)
    assert got["payload"]["rle"]["averaged"]["n"] == got["messages_per_episode"]["experience_share"] - degrees
    assert got["payload"]["history"]["per_module_episode"] is None
    assert got["rejected"] == 0


@pytest.mark.parametrize("argv,needle", [
    (["--condition", "nope"], "--condition: invalid choice"),
    (["--exchange", "central"], "--exchange central: not one of"),
    (["--episodes", "0"], "--episodes must be at least 1"),
    (["--sample", "-1"], "--sample must be at least 1"),
    (["--set", "robot.modules=0"], "robot.modules"),
    (["--frobnicate"], "unrecognized arguments: --frobnicate"),
])
def test_bad_input_is_one_line_exit_2(argv, needle, tmp_path, capsys):
    try:
        code = main(["bandwidth", "locomotion-15", *argv, "--out", str(tmp_path)])
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and needle in err
    assert not (tmp_path / "bandwidth.json").exists()
