"""Watching runs in Rerun: the telemetry's bytes, the tap, recordings read back with Rerun's own tools.

In memory first: the telemetry codec and its bad input; the tap fed by the
in-memory stack, whose frames must be the robot the coordinator moved (the
replay of the recorded actions) and whose states must follow the fault
events; a watched run must be the unwatched run. Then recordings, read back
through ``rerun.chunk``: a local run's recording, ``dgaps watch``, ``dgaps
render --rerun``. Then real processes (``slow``): a short zenoh run with a
kill, recorded live by the observer, checked by ``rerun rrd verify`` (its
analytics off) and read back, whose every frame, lost and rejoined module
and dx must be what the run's own files say; and the same run unwatched,
which must learn the same.
"""

import json
import sys

import numpy as np
import pytest

from coordinator import results
from coordinator.checks import assert_same_run
from coordinator.cli.main import main as dgaps
from coordinator.simulation.memory_stack import MemoryStack, untimed_config
from coordinator.viz.readback import analytics_off_env, read, verify
from coordinator.viz.recording import MissingSdk, Recording, Target, ViewerUnreachable, require_sdk
from coordinator.viz.replay import replay_positions, views_of_result
from coordinator.viz.tap import Tap
from protocol import telemetry
from protocol.errors import ProtocolError
from protocol.telemetry import ACTING, LOST, RESTARTED, EpisodeView, RunEnd
from scenarios.loader import load

SEED = 3


class WatchedStack(MemoryStack):
    """The in-memory stack with a tap on its core, as the zenoh coordinator's driver has one."""

    def __init__(self, cfg, **kw):
        super().__init__(cfg, **kw)
        self.tap = Tap(self.n, cfg.scenario.episode.steps)
        self.views: list[EpisodeView] = []
        handle = self.core.handle

        def tapped(event, now):
            self.tap.event(event)
            return handle(event, now)

        self.core.handle = tapped

    def _apply(self, effects) -> None:
        effects = list(effects)
        for effect in effects:
            view = self.tap.effect(effect)
            if view is not None:
                self.views.append(view)
        super()._apply(effects)


@pytest.fixture(scope="module")
def rerun_env(tmp_path_factory):  # for slow tests: it runs the Rerun command line
    """An environment for the Rerun command line with its usage analytics off."""
    require_sdk()
    return analytics_off_env(tmp_path_factory.mktemp("rerun-home"))


# -- the telemetry's bytes ------------------------------------------------------------
def view(**kw) -> EpisodeView:
    frames, n = 3, 2
    fields = dict(episode=4, alpha=0.01, beta=1.5, dx=0.5, moves=3, rounds=2,
                  positions=np.arange(frames * n * 2).reshape(frames, n, 2), at=np.array([1.0, 2.0, 3.0]),
                  states=np.array([[ACTING, ACTING], [ACTING, LOST], [ACTING, LOST]], dtype=np.uint8),
                  faces=np.array([[-1, 1, -1, -1], [-1, -1, -1, 0]]), first_round=7,
                  values=np.array([[0.5, np.nan], [0.25, 0.25]]), converged=np.array([[False, False], [True, True]]),
                  events=({"event": "lost", "module": 1, "episode": 4, "step": 1},))
    return EpisodeView(**{**fields, **kw})


def test_a_module_that_converged_keeps_its_value_in_the_recordings_rounds():
    from coordinator.viz.recording import held_values

    values = np.array([[1.0, np.nan], [np.nan, 2.0], [np.nan, np.nan]])
    assert np.array_equal(held_values(values), [[1.0, np.nan], [1.0, 2.0], [1.0, 2.0]], equal_nan=True)


def test_an_episode_view_and_the_run_end_go_through_the_bytes_unchanged():
    v = view()
    back = telemetry.decode(telemetry.encode(v))
    for name in ("episode", "alpha", "beta", "dx", "moves", "rounds", "first_round", "events"):
        assert getattr(back, name) == getattr(v, name)
    for name in ("positions", "at", "states", "faces", "values", "converged"):
        assert np.array_equal(getattr(back, name), getattr(v, name), equal_nan=True)
    assert telemetry.decode(telemetry.encode(RunEnd(9))) == RunEnd(9)


@pytest.mark.parametrize("data, says", [
    (b"\xc1", "not msgpack"),
    (telemetry.encode(RunEnd(1)).replace(b"\xa1v\x01", b"\xa1v\x02"), "version 2"),
    (telemetry.encode(view(states=np.full((3, 2), 9, dtype=np.uint8))), "'states' does not fit"),
    (telemetry.encode(view(at=np.zeros(2))), "'at' does not fit"),
    (telemetry.encode(view()).replace(b"\xa5moves\x03", b"\xa5moves\xa1x"), "'moves' is str"),
])
def test_bad_telemetry_is_a_protocol_error_naming_what_is_wrong(data, says):
    with pytest.raises(ProtocolError, match=says):
        telemetry.decode(data)


# -- the tap ----------------------------------------------------------------------------
def test_the_tap_shows_the_robot_the_coordinator_moved_and_marks_the_lost_module(small):
    s = small(6, 8, fast_learning=True)
    lost = (4, 2, 5)  # module 4 dies as step 5 of episode 2 begins
    stack = WatchedStack(untimed_config(s, "agree-end", seed=SEED, run=1, record_actions=True, watch=True),
                         seed=2, kill_at=lost)
    got = stack.run()
    assert [v.episode for v in stack.views] == list(range(6))
    replayed = list(replay_positions(s, SEED, 1, got.actions))
    for v, frames in zip(stack.views, replayed):
        assert np.array_equal(v.positions, frames)
        assert v.dx == got.dx[v.episode] and v.rounds == got.rounds[v.episode]
    moved = [v for v in stack.views if (v.positions[-1] != v.positions[0]).any()]
    assert moved, "the robot moved in some episode: the comparison is not of still frames"
    states = np.concatenate([v.states for v in stack.views])
    frames = s.episode.steps + 1
    assert (states[:2 * frames + 5, 4] == ACTING).all() and (states[2 * frames + 5:, 4] == LOST).all()
    assert (np.delete(states, 4, axis=1) == ACTING).all()
    # The exchange: every live module reported (every few rounds, and when it converged), the lost one nothing.
    last = stack.views[-1]
    assert last.values.shape == (last.rounds, 6) and np.isnan(last.values[:, 4]).all()
    assert last.converged[:, [0, 1, 2, 3, 5]].any(axis=0).all()
    assert last.first_round == sum(v.rounds for v in stack.views[:-1])
    assert [e["event"] for v in stack.views for e in v.events] == ["lost"]


def test_a_rejoined_module_is_restarted_in_its_first_episode_back():
    tap = Tap(2, 1)
    from coordinator.core.effects import Frame, Record, Row

    def episode(e, *events):
        for ev in events:
            tap.effect(Record(ev))
        for t in range(2):
            tap.effect(Frame(e, t, np.zeros((2, 2)), 0.0))
        return tap.effect(Row(e, 0.1, 1.0, 0.0, 0, 0))

    a = episode(0, {"event": "injected", "fault": 0, "kind": "hang", "module": 1, "episode": 0, "step": 1},
                {"event": "lost", "fault": 0, "module": 1, "episode": 0, "step": 1, "how": "timeout"})
    b = episode(1)
    c = episode(2, {"event": "continued", "fault": 0, "module": 1, "episode": 2},
                {"event": "rejoined", "module": 1, "episode": 2})
    d = episode(3)
    assert a.states[:, 1].tolist() == [ACTING, telemetry.HUNG] and b.states[:, 1].tolist() == [telemetry.HUNG] * 2
    assert c.states[:, 1].tolist() == [RESTARTED] * 2 and d.states[:, 1].tolist() == [ACTING] * 2


def test_watching_changes_nothing_in_the_run(small):
    s = small(6, 6, fast_learning=True)
    runs = [MemoryStack(untimed_config(s, "agree-rc", seed=SEED, run=0, record_actions=True, watch=w), seed=4).run()
            for w in (False, True)]
    assert_same_run(runs[1], runs[0], theta_tol=0.0)
    assert np.abs(runs[0].theta).max() > 0.05


def test_without_the_sdk_the_error_is_one_line_naming_the_extra(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(MissingSdk, match=r"pip install 'dgaps\[viz\]'"):
        require_sdk()
    assert dgaps(["run", "locomotion-15", "--episodes", "2", "--out", str(tmp_path / "r"), "--rerun-save"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'dgaps[viz]'" in err
    assert not (tmp_path / "r").exists()  # refused before anything was run


# -- recordings, read back ---------------------------------------------------------------
def test_a_local_runs_recording_holds_every_frame_state_and_metric(tmp_path, small):
    s = small(5, 8, fast_learning=True)
    from coordinator.engine.local import run_local

    result = run_local(s, "agree-end", seed=SEED, run=0, record_actions=True)
    path = tmp_path / "local.rrd"
    rec = Recording(Target(save=path), "local", 6)
    for v in views_of_result(s, SEED, 0, result):
        rec.episode(v)
    rec.close()
    back = read(path)
    frames = s.episode.steps + 1
    assert sorted(back.frames) == list(range(5 * frames))
    for e, positions in enumerate(replay_positions(s, SEED, 0, result.actions)):
        for t in range(frames):
            episode, centers, states = back.frames[e * frames + t]
            assert episode == e and np.array_equal(centers, positions[t]) and (states == ACTING).all()
    assert [back.metrics["dx"][e] for e in range(5)] == list(result.dx)
    assert [back.metrics["rounds"][e] for e in range(5)] == list(result.rounds)


def test_dgaps_run_local_rerun_save_then_watch_and_render(tmp_path, capsys):
    out = tmp_path / "r"
    assert dgaps(["run", "locomotion-15", "--modules", "6", "--episodes", "4", "--set", "episode.steps=10",
                  "--out", str(out), "--rerun-save"]) == 0
    own = out / "run-0" / "recording.rrd"
    dx = results.read_metrics(out / "run-0" / "metrics.csv")["dx"]
    assert [read(own).metrics["dx"][e] for e in range(4)] == list(dx)
    # The local engine keeps no actions: a new recording needs them.
    assert dgaps(["watch", str(out), "--save", str(tmp_path / "again.rrd")]) == 2
    assert "actions.npy" in capsys.readouterr().err
    png = tmp_path / "frames.png"
    assert dgaps(["watch", str(out), "--frames", str(png)]) == 0
    assert png.stat().st_size > 10_000
    trials = tmp_path / "trials.rrd"
    assert dgaps(["render", str(out), "--rerun-save", str(trials)]) == 0
    from rerun.chunk import RrdReader

    rows = sum(c.num_rows for c in RrdReader(str(trials)).stream() if c.entity_path == "/policies/run-0/modules"
               and not c.is_static)
    assert rows == 2 * 10 + 1  # a test trial lasts 2T steps: every frame from the start


# -- real processes ------------------------------------------------------------------------
def zenoh_run(tmp_path, name: str, *flags: str) -> tuple:
    out = tmp_path / name
    argv = ["run", "locomotion-15", "--engine", "zenoh", "--modules", "6", "--episodes", "6",
            "--set", "episode.steps=10", "--condition", "agree-end", "--seed", str(SEED), "--out", str(out),
            "--record-actions", "--fault", "kill:module=2,episode=2,step=4,duration=2", *flags]
    assert dgaps(argv) == 0
    return out, results.run_dir(out, 0)


@pytest.mark.slow
def test_a_zenoh_run_with_a_kill_recorded_live_is_what_its_files_say(tmp_path, rerun_env):
    out, run_dir = zenoh_run(tmp_path, "watched", "--rerun-save", str(tmp_path / "live.rrd"))
    path = tmp_path / "live.rrd"
    assert "verified without error" in verify(path, rerun_env)
    back = read(path)
    s = load(run_dir / "scenario.toml")
    frames = s.episode.steps + 1
    for e, positions in enumerate(replay_positions(s, SEED, 0, np.load(run_dir / "actions.npy"))):
        for t in range(frames):
            assert np.array_equal(back.frames[e * frames + t][1], positions[t]), (e, t)
    events = json.loads((run_dir / "faults.json").read_text())["events"]
    lost = next(ev for ev in events if ev["event"] == "lost")
    back_in = next(ev for ev in events if ev["event"] == "rejoined")
    assert lost["module"] == back_in["module"] == 2
    states = {step: k[2] for step, (_, _, k) in back.frames.items()}
    lost_at = lost["episode"] * frames + lost["step"]
    rejoined_at = back_in["episode"] * frames
    assert all(states[g] == ACTING for g in range(lost_at - 1))
    assert all(states[g] == LOST for g in range(lost_at, rejoined_at))
    assert all(states[g] == RESTARTED for g in range(rejoined_at, rejoined_at + frames))
    texts = [(e, text) for e, _, _, text in back.events]
    assert any(e == lost["episode"] and t.startswith("lost, module 2") for e, t in texts)
    assert any(e == back_in["episode"] and t.startswith("rejoined, module 2") for e, t in texts)
    dx = results.read_metrics(run_dir / "metrics.csv")["dx"]
    assert [back.metrics["dx"][e] for e in range(len(dx))] == list(dx)
    assert back.metrics["bytes_per_module"][0] > 0  # the observer counted the exchange's bytes
    # dgaps watch makes the same robot, states and dx from the run's files alone.
    assert dgaps(["watch", str(out), "--save", str(tmp_path / "replayed.rrd")]) == 0
    again = read(tmp_path / "replayed.rrd")
    assert sorted(again.frames) == sorted(back.frames)
    for g, (episode, centers, states) in back.frames.items():
        assert again.frames[g][0] == episode and np.array_equal(again.frames[g][1], centers)
        assert np.array_equal(again.frames[g][2], states), g
    assert again.metrics["dx"] == back.metrics["dx"]
    carried = [int(label.removesuffix(" B")) for label in back.links[0]]
    assert len(carried) >= 5 and min(carried) > 0  # 6 modules face-connected: at least 5 links, each one used
    assert sum(carried) == back.metrics["bytes_per_module"][0] * 6


@pytest.mark.slow
def test_a_watched_zenoh_run_learns_what_the_unwatched_one_does(tmp_path):
    _, watched = zenoh_run(tmp_path, "watched", "--rerun-save")
    _, plain = zenoh_run(tmp_path, "plain")
    assert (watched / "recording.rrd").is_file()
    assert (watched / "metrics.csv").read_text() == (plain / "metrics.csv").read_text()
    assert np.array_equal(np.load(watched / "theta.npy"), np.load(plain / "theta.npy"))


@pytest.mark.slow
def test_a_viewer_that_cannot_be_reached_is_named_and_the_file_beside_it_is_whole(tmp_path, small):
    s = small(3, 8, fast_learning=True)
    stack = WatchedStack(untimed_config(s, "agree-end", seed=SEED, run=0, record_actions=True, watch=True), seed=1)
    stack.run()
    path = tmp_path / "beside.rrd"
    rec = Recording(Target(viewer="rerun+http://127.0.0.1:9/proxy", save=path), "unreachable", 6)
    for v in stack.views:
        rec.episode(v)
    with pytest.raises(ViewerUnreachable, match="viewer could not be reached"):
        rec.close()
    assert [read(path).metrics["dx"][e] for e in range(3)] == [v.dx for v in stack.views]
