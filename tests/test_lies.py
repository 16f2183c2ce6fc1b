"""A lying module (fault kind ``lie``) and the defences (``agreement.bounds``, ``agreement.trim``).

The whole stack in memory (coordinator core, module nodes, their cores) must be the engine's run for
every lie under every scheme, with and without each defence: the engine and the processes lie alike
(``module_node.lies``) and defend alike. Then what the lies and the defences do.
"""

import numpy as np
import pytest

from coordinator.checks import assert_same_run
from coordinator.cli.fault_flags import parse_fault
from coordinator.engine.local import run_local
from coordinator.simulation.memory_stack import MemoryStack, untimed_config
from module_node.agreement_math import trim_keep
from module_node.lies import INFLATE_STEPS, Lie
from scenarios.conditions import LIES
from scenarios.loader import ScenarioError, load, replace

EPISODES, SEED, LIAR = 10, 11, 4
DEFENCES = {"none": {}, "bounds": {"bounds": True}, "trim": {"trim": True}}


def scenario(what: str | None, defence: str = "none"):
    s = replace(load("locomotion-15"), "robot", modules=9, width=3)
    s = replace(s, "episode", steps=8, episodes=EPISODES, schedule="sequential")
    s = replace(s, "learning", alpha_start=0.5, alpha_end=0.2, alpha_decay=20)
    s = replace(s, "agreement", tolerance=1e-3, max_rounds=60, gossip_rounds=12, **DEFENCES[defence])
    if what is None:
        return s
    return replace(s, "faults", events=[{"kind": "lie", "module": LIAR, "episode": 2, "duration": 6, "what": what}])


def _stack(s, condition):
    stack = MemoryStack(untimed_config(s, condition, seed=SEED, run=2, record_actions=True), seed=5,
                        clock_first=condition == "flood-id")
    return stack, stack.run()


CASES = ([(c, w, d) for c in ("agree-end", "agree-rc", "flood-id", "params-agree") for w in LIES for d in DEFENCES]
         + [(c, w, "none") for c in ("central", "gossip", "params") for w in LIES])


@pytest.mark.parametrize(("condition", "what", "defence"), CASES)
def test_a_lie_in_the_stack_in_memory_is_the_engine(condition, what, defence):
    s = scenario(what, defence)
    stack, got = _stack(s, condition)
    want = run_local(s, condition, seed=SEED, run=2, record_actions=True)
    assert_same_run(got, want, theta_tol=1e-9, agreed_tol=1e-9,
                    ignore=("rounds",) if condition == "gossip" else ())
    rejected = sum(n.core.rejected["implausible reward"] for n in stack.nodes.values() if n.core is not None)
    assert (rejected > 0) == (what == "inflate" and defence == "bounds" and condition not in ("gossip", "params"))


@pytest.mark.parametrize("condition", ["agree-end", "agree-rc", "flood-id", "params-agree", "central"])
def test_a_lie_changes_learning_and_an_honest_run_is_untouched_by_the_defences(condition):
    honest = run_local(scenario(None), condition, seed=SEED, run=2)
    lied = run_local(scenario("counters" if condition == "central" else "flip"), condition, seed=SEED, run=2)
    assert not np.array_equal(honest.theta, lied.theta)
    assert np.array_equal(honest.dx[:3], lied.dx[:3])  # the lie begins at the end of episode 2
    if condition != "central":
        bounded = run_local(scenario(None, "bounds"), condition, seed=SEED, run=2)
        assert np.array_equal(honest.theta, bounded.theta)  # honest rewards are always plausible


def test_bounds_cut_an_inflating_liar_off_and_the_run_is_the_one_without_its_reward():
    """agree-end with bounds: every neighbour leaves the liar out, so the others agree on their own rewards."""
    s = scenario("inflate", "bounds")
    run = run_local(s, "agree-end", seed=SEED, run=2, record_actions=True)
    honest = np.delete(run.agreed[2:8], LIAR, axis=1)
    assert np.abs(honest).max() < 8  # no inflated value reached anyone but the liar
    assert run.agreed[2:8, LIAR].min() > INFLATE_STEPS * 8 - 8  # the liar itself holds its lie
    loose = run_local(scenario("inflate"), "agree-end", seed=SEED, run=2, record_actions=True)
    assert np.abs(np.delete(loose.agreed[2:8], LIAR, axis=1)).max() > 8  # without bounds it spreads


def test_the_trimmed_rule_drops_one_outlier_each_side_only_beyond_its_own_value():
    keep = np.ones(4, dtype=np.bool_)
    assert trim_keep(0.0, np.array([1.0, -2.0, 0.5, 9.0]), 4, keep, False) == 2 and keep.tolist() == [True, False, True, False]
    assert trim_keep(10.0, np.array([1.0, -2.0, 0.5, 9.0]), 4, keep, False) == 3 and keep.tolist() == [True, False, True, True]
    assert trim_keep(0.0, np.array([1.0, 2.0]), 2, keep, False) == 2  # fewer than 3: nothing trimmed
    assert trim_keep(5.0, np.array([3.0, 3.0, 1.0]), 3, keep, True) == 1 and keep[:3].tolist() == [False, True, False]


def test_a_lie_draws_its_counters_from_its_own_stream_and_a_stale_liar_repeats_itself():
    history = np.array([[3, 1], [4, 2]])
    stale = Lie("stale", 2, None, seed=1, run=0, steps=2)
    assert stale.apply(1, 0.5, history) == (0.5, history)  # not yet
    r, h = stale.apply(2, 0.7, history)
    assert r == 0.7 and (h == history).all()
    r, h = stale.apply(5, -3.0, np.array([[9, 9], [9, 9]]))
    assert r == 0.7 and (h == history).all()
    a, b = Lie("counters", 0, None, seed=1, run=0, steps=2), Lie("counters", 0, None, seed=1, run=0, steps=2)
    a.apply(0, 0.0, history)
    assert (a.apply(3, 0.0, history)[1] == b.apply(3, 0.0, history)[1]).all()  # the same doubles, skipped or not
    assert Lie("inflate", 0, None, seed=1, run=0, steps=50).apply(0, 1.5, history)[0] == 1.5 + INFLATE_STEPS * 50


def test_a_lie_is_one_named_module_from_a_given_episode():
    assert parse_fault("lie:module=3,episode=0,what=flip") == {"kind": "lie", "module": 3, "episode": 0, "what": "flip"}
    with pytest.raises(ScenarioError, match="what = 'nonsense' is not one of"):
        replace(scenario(None), "faults", events=[{"kind": "lie", "module": 1, "episode": 0, "what": "nonsense"}])
    with pytest.raises(ScenarioError, match="must be given"):
        replace(scenario(None), "faults", events=[{"kind": "lie", "module": -1, "episode": 0, "what": "flip"}])
    with pytest.raises(ScenarioError, match="at most one lie"):
        replace(scenario(None), "faults", events=[{"kind": "lie", "module": m, "episode": 0, "what": "flip"}
                                                  for m in (1, 2)])
    with pytest.raises(ScenarioError, match="what is for a lie"):
        replace(scenario(None), "faults", events=[{"kind": "kill", "module": 1, "episode": 0, "what": "flip"}])


ZENOH_CELLS = [("agree-end", "inflate", "bounds"), ("agree-rc", "flip", "trim"), ("flood-id", "stale", "trim"),
               ("central", "counters", "none"), ("params-agree", "inflate", "trim")]
"""One cell of the lie study per scheme over zenoh (gossip is asynchronous in real time: only its first episode,
before any lie is learned from, is the engine's anywhere)."""


@pytest.mark.slow
@pytest.mark.parametrize(("condition", "what", "defence"), ZENOH_CELLS)
def test_a_lie_over_zenoh_is_the_engine(tmp_path, condition, what, defence):
    from coordinator.checks import run_of_dir
    from coordinator.processes.launcher import LaunchOptions, launch_run, processes_mentioning

    s = replace(scenario(what, defence), "agreement", max_rounds=30)
    options = LaunchOptions(record_actions=True, start_timeout=60.0, reply_timeout=30.0, flood_period=0.1)
    launch_run(s, condition, seed=SEED, run=2, out=tmp_path, options=options)
    want = run_local(s, condition, seed=SEED, run=2, record_actions=True)
    assert_same_run(run_of_dir(tmp_path / "run-2"), want, theta_tol=1e-9,
                    ignore=("rounds",) if condition == "flood-id" else ())
    assert processes_mentioning(str(tmp_path)) == []
