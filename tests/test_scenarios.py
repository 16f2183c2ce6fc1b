"""The shipped scenarios hold the thesis's settings, and the loader names what is wrong."""

import pytest

from scenarios.conditions import CONDITIONS
from scenarios.loader import ScenarioError, load, load_text, with_overrides


def test_locomotion_15_is_the_thesis_setting():
    s = load("scenarios/locomotion-15.toml")
    assert (s.robot.modules, s.robot.width, s.episode.steps, s.episode.episodes) == (15, 3, 50, 100000)
    lr = s.learning
    assert (lr.alpha_start, lr.alpha_end, lr.alpha_decay) == (0.01, 0.001, 7000)
    assert (lr.beta_start, lr.beta_end, lr.beta_decay) == (1.0, 3.0, 7000)
    assert s.scenario.condition in CONDITIONS


def test_locomotion_20_is_figure_5_6b():
    s = load("locomotion-20")
    assert (s.robot.modules, s.robot.width, s.episode.steps) == (20, 4, 100)
    assert (s.learning.alpha_start, s.learning.alpha_end, s.learning.alpha_decay) == (0.2, 0.02, 1500)


def test_overrides_are_typed_and_validated():
    s = with_overrides(load("locomotion-15"), ["episode.schedule=synchronous", "learning.alpha_scale=3"])
    assert s.episode.schedule == "synchronous" and s.learning.alpha_scale == 3.0
    with pytest.raises(ScenarioError, match="episode.schedule"):
        with_overrides(s, ["episode.schedule=sideways"])


def test_fault_events_are_validated():
    s = load_text('[faults]\nloss = 0.2\n[[faults.events]]\nkind = "partition"\ngroup = [0, 1]\nepisode = 4\n')
    assert s.faults.loss == 0.2 and s.faults.events[0].group == (0, 1)
    assert with_overrides(s, ["faults.loss=0.1"]).faults.events == s.faults.events
    for text, key in [
        ('[[faults.events]]\nkind = "boom"\n', "faults.events[0].kind"),
        ('[[faults.events]]\nkind = "partition"\n', "faults.events[0].group"),
        ("[faults]\nloss = 1.5\n", "faults.loss"),
        ("[faults]\nevents = 3\n", "faults.events"),
    ]:
        with pytest.raises(ScenarioError, match=key.replace("[", r"\[").replace("]", r"\]")):
            load_text(text, "f.toml")


def test_width_larger_than_the_robot_is_refused():
    with pytest.raises(ScenarioError, match="robot.width"):
        load_text("[robot]\nmodules = 2\nwidth = 3\n", "w.toml")
