"""What a module process is told: the run's settings as one JSON text, read back equal or refused by name."""

import argparse
import json

import pytest

from module_node.config import LATEST, ModuleSettings, add_arguments, config_from_args
from scenarios.loader import load, replace


def flags(*more: str):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(["--run-id", "abcdef0123456789", "--module", "3", "--run-dir", "/tmp/x", *more])


def test_the_settings_of_a_run_travel_as_one_json_text_and_come_back_equal():
    scenario = replace(load("locomotion-15"), "faults", loss=0.25, delay_ms=3.0, events=[{"kind": "kill"}])
    scenario = replace(scenario, "agreement", update="pairwise", tolerance=1e-9)
    settings = ModuleSettings.of_run(scenario, "agree-rc", seed=3, run=1, start_timeout=60.0, checkpoint_every=2)
    assert settings.impairment.loss == 0.25 and settings.impairment.events == ()  # the events are the launcher's
    text = settings.to_json()
    assert "\n" not in text and len(text) < 1000  # one flag, well inside a HostRun's text limit
    assert ModuleSettings.from_json(text) == settings
    cfg = config_from_args(flags("--settings", text, "--from-checkpoint", "latest"))
    assert cfg.settings == settings and cfg.module == 3 and cfg.from_checkpoint == LATEST


@pytest.mark.parametrize("settings, error", [
    ({"seed": -1, "condition": "dgaps"}, "seed must be non-negative, got -1"),
    ({"seed": 1, "condition": "nonsense"}, "condition 'nonsense' is not one of"),
    ({"seed": 1.5, "condition": "dgaps"}, "seed must be int, got float 1.5"),
    ({"condition": "dgaps"}, "no 'seed' setting"),
    ({"seed": 1, "condition": "dgaps", "colour": "red"}, "unknown setting 'colour'"),
    ({"seed": 1, "condition": "dgaps", "idle_timeout": 0}, "idle_timeout must be positive"),
    ({"seed": 1, "condition": "dgaps", "agreement": {"tolerance": "small"}}, "agreement.tolerance must be float"),
    ({"seed": 1, "condition": "dgaps", "agreement": {"max_rounds": 0}}, "agreement.max_rounds = 0 outside"),
    ({"seed": 1, "condition": "dgaps", "impairment": {"loss": 2}}, "impairment.loss = 2.0 outside 0.0..1.0"),
    ({"seed": 1, "condition": "dgaps", "impairment": {"events": []}}, "impairment must be an object of loss"),
])
def test_bad_settings_are_refused_naming_the_setting(settings, error):
    with pytest.raises(ValueError, match=f"^--settings: {error}"):
        config_from_args(flags("--settings", json.dumps(settings)))


def test_settings_that_are_no_json_object_are_refused():
    for text, error in (("{", "not JSON"), ("[1]", "a JSON object expected, got list")):
        with pytest.raises(ValueError, match=f"^--settings: {error}"):
            config_from_args(flags("--settings", text))
