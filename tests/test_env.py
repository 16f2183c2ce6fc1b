"""The PettingZoo env: PettingZoo's own checks, determinism, the engine's runs through it, its pictures."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test

from coordinator.engine.local import run_local
from coordinator.env import LatticeRobotEnv, env, parallel_env
from coordinator.env_check import engine_equivalence_test, play_learners
from coordinator.physics import rules
from scenarios.loader import load, replace

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
def test_pettingzoos_parallel_api_test_passes(schedule, recwarn):
    parallel_api_test(parallel_env(schedule=schedule), num_cycles=200)
    assert not [w for w in recwarn if "agent" in str(w.message).lower()]


@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
def test_the_aec_form_is_pettingzoos_wrapper_and_passes_its_api_test(schedule):
    aec = env(schedule=schedule, modules=6)
    assert type(aec.unwrapped) is LatticeRobotEnv
    api_test(aec, num_cycles=60)


def _random_play(seed: int, schedule: str, reward: str = "own"):
    e = parallel_env(schedule=schedule, reward=reward, modules=8, max_cycles=30)
    rng = np.random.default_rng(99)
    trace = []
    for episode in range(2):
        obs, infos = e.reset(seed=seed if episode == 0 else None)
        trace.append(sorted(obs.items()))
        while e.agents:
            actions = {a: int(rng.integers(9)) for a in e.agents}
            obs, rew, term, trunc, infos = e.step(actions)
            trace.append((sorted(obs.items()), sorted(rew.items()), sorted(infos.items())))
        trace.append(e.positions.tolist())
    return trace


@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
def test_same_seed_twice_same_trajectory_other_seed_other(schedule):
    a = _random_play(7, schedule)
    assert a == _random_play(7, schedule)
    assert a != _random_play(8, schedule)


@pytest.mark.parametrize("condition", ["dgaps", "dgaps-mean"])
@pytest.mark.parametrize("schedule", ["sequential", "synchronous"])
def test_gaps_learners_through_the_env_compute_the_engines_run(condition, schedule):
    # locomotion-15's own schedule is sequential; synchronous is the one-step-per-time-step form.
    f = engine_equivalence_test(load("locomotion-15"), condition, schedule=schedule, seed=0, episodes=20)
    assert np.array_equal(f.dx_env, f.dx_engine) and len(f.dx_env) == 20
    assert f.theta_error <= 1e-12 and f.moved > 0.01
    assert np.abs(f.dx_engine).max() > 0


def test_the_sequential_schedule_needs_its_turns():
    # Asking every module at the start of the step (the synchronous form) is another run
    # than the sequential engine's: the turns are what make the env equal to it.
    sc = load("locomotion-15")
    sync_env = LatticeRobotEnv(sc, schedule="synchronous")
    dx, _, _ = play_learners(sync_env, "dgaps", seed=0, episodes=20)
    assert not np.array_equal(dx, run_local(sc, "dgaps", seed=0, episodes=20).dx)


def test_sequential_steps_are_turns_in_the_engines_order():
    e = parallel_env(modules=5, max_cycles=3)
    obs, infos = e.reset(seed=4)
    turns = []
    while e.agents:
        active = infos["module_0"]["active_agent"]
        assert all(info["active_agent"] == active for info in infos.values())
        turns.append(active)
        obs, rew, term, trunc, infos = e.step({active: 0})
    assert len(turns) == 15 and e.cycle == 3
    assert all(sorted(turns[k:k + 5]) == sorted(e.possible_agents) for k in range(0, 15, 5))
    assert all(trunc.values()) and not any(term.values()) and e.agents == []


def test_illegal_moves_stay_put_and_rewards_are_displacements():
    e = parallel_env(modules=6, schedule="synchronous", max_cycles=10)
    e.reset(seed=0)
    start = e.positions
    # Module 1 sits between 0 and 2 on the ground: E and W are into occupied cells, S into ground.
    for a in (rules.E, rules.W, rules.S, rules.SE):
        obs, rew, *_ = e.step({**dict.fromkeys(e.agents, rules.NOP), "module_1": a})
        assert np.array_equal(e.positions, start) and set(rew.values()) == {0.0}
    # Module 5 (top right, at (2, 1)) rolls round the corner of module 2 below it: SE to (3, 0).
    obs, rew, *_ = e.step({**dict.fromkeys(e.agents, rules.NOP), "module_5": rules.SE})
    assert e.positions[5].tolist() == [3, 0] and np.array_equal(np.delete(e.positions, 5, 0), np.delete(start, 5, 0))
    assert rew == {**dict.fromkeys(e.agents, 0.0), "module_5": 1.0}


def test_mean_reward_is_the_robots_mean_displacement():
    e = parallel_env(modules=6, schedule="synchronous", reward="mean", max_cycles=40)
    e.reset(seed=2)
    rng = np.random.default_rng(0)
    total, x0 = 0.0, e.positions[:, 0]
    while e.agents:
        _, rew, *_ = e.step({a: int(rng.integers(9)) for a in e.agents})
        assert len(set(rew.values())) == 1
        total += rew["module_0"]
    assert abs(total - (e.positions[:, 0] - x0).mean()) < 1e-12


def test_renders_rgb_frames_and_text():
    e = parallel_env(modules=6, render_mode="rgb_array")
    e.reset(seed=0)
    frame = e.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 5
    t = parallel_env(modules=6, render_mode="ansi")
    t.reset(seed=0)
    text = t.render().splitlines()
    assert text[-1] == "=" * 5 and text[-2] == ".012." and text[-3] == ".345."


@pytest.mark.parametrize("kwargs, names", [
    ({"schedule": "lockstep"}, "schedule"),
    ({"reward": "team"}, "reward"),
    ({"max_cycles": 0}, "max_cycles"),
    ({"render_mode": "human"}, "render_mode"),
    ({"modules": 0}, "modules"),
])
def test_bad_keywords_are_one_clear_error(kwargs, names):
    with pytest.raises(ValueError, match=names):
        parallel_env(**kwargs)


def test_bad_actions_are_one_clear_error():
    e = parallel_env(modules=4, schedule="synchronous")
    e.reset(seed=0)
    with pytest.raises(ValueError, match="no action for module_3"):
        e.step({"module_0": 0, "module_1": 0, "module_2": 0})
    with pytest.raises(ValueError, match="action 9 outside"):
        e.step(dict.fromkeys(e.agents, 9))
    with pytest.raises(TypeError):
        e.step(dict.fromkeys(e.agents, 1.5))


def test_a_scenario_object_and_its_resizing_are_the_env():
    sc = replace(load("locomotion-15"), "robot", width=2)
    e = parallel_env(scenario=sc, modules=4)
    e.reset(seed=0)
    assert e.possible_agents == [f"module_{i}" for i in range(4)]
    assert e.positions.tolist() == [[0, 0], [1, 0], [0, 1], [1, 1]]


@pytest.mark.slow
def test_the_independent_q_example_trains_through_the_env(tmp_path):
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "independent_q.py"), "--episodes", "6",
                          "--modules", "6", "--every", "3"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("episode 3") and lines[1].startswith("episode 6")
    assert "Q-table entries changed" in lines[-1] and not lines[-1].startswith("0 ")


def test_bench_prints_the_envs_steps_beside_the_engines(capsys):
    from coordinator.cli.main import main

    assert main(["bench", "engine", "--episodes", "20", "--condition", "dgaps", "--env-episodes", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = {line.split()[0]: line.split()[1:] for line in lines if line.split() and line.split()[0] in
            ("dgaps", "sequential", "synchronous")}
    assert set(rows) == {"dgaps", "sequential", "synchronous"}
    seq, sync = (float(v.replace(",", "")) for v in (rows["sequential"][0], rows["synchronous"][0]))
    assert seq > 0 and sync > 0
    # A sequential env step is one module-step; a synchronous one is N.
    assert rows["sequential"][0] == rows["sequential"][1]
    assert float(rows["synchronous"][1].replace(",", "")) > sync
