"""A module hung for longer than zenoh's lease: the run goes on, the others stay, the hung one rejoins.

Real processes and real zenoh on loopback (docs/explanation/faults.md, "A hang longer
than the lease"): a router on a free port, every process given a zenoh
config file with a 2 s lease (so the test does not wait out the default
10 s) and told to connect to the router; the processes then also link to
each other directly (gossip), as in the embedded default.
"""

import json

import pytest

from coordinator.processes.launcher import LaunchOptions, launch_run
from coordinator.results import read_metrics
from protocol.router import Router

pytestmark = pytest.mark.slow

LEASE_MS = 2000
HANG_EPISODES = 80
"""Episodes the module stays stopped: at 0.08 s or more an episode (T = 30, six modules), over the lease thrice."""


def test_a_module_hung_past_the_lease_rejoins_and_no_other_is_lost(tmp_path, small, assert_gone, out):
    config = tmp_path / "zenoh.json5"
    config.write_text(json.dumps({
        "mode": "peer", "scouting": {"multicast": {"enabled": False}},
        "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
        "transport": {"link": {"tx": {"lease": LEASE_MS}}},
    }))
    episodes = HANG_EPISODES + 20
    scenario = small(episodes, 30, max_rounds=8, events=[
        {"kind": "hang", "module": 2, "episode": 2, "step": 3, "duration": HANG_EPISODES}])
    with Router(("tcp/127.0.0.1:0",), config_file=str(config)) as router:
        options = LaunchOptions(zenoh_config=str(config), connect=router.endpoints, reply_timeout=1.0,
                                start_timeout=60.0, checkpoint_every=1)
        result = launch_run(scenario, "central", seed=3, run=0, out=out, options=options)
    events = result.faults["events"]
    at = {ev["event"]: ev["at"] for ev in events if ev.get("module") == 2 and "at" in ev}
    assert at["continued"] - at["injected"] > 2 * LEASE_MS / 1e3  # the hang outlasted the lease
    log = (out / "run-0" / "logs" / "module-2.log").read_text()
    # Mostly the stopped module's links lapse and the coordinator's token goes and comes back (seen by the
    # watch, or by a new session); now and then (about 1 run in 25 here) its links hold through the stop.
    went = "the coordinator's token went away" in log
    assert ("the coordinator's token is back" in log) if went else (
        "the coordinator's token stayed through the stop" in log), log[-2000:]
    lost = [(ev["module"], ev["how"]) for ev in events if ev["event"] == "lost"]
    assert lost[0] == (2, "timeout") and {m for m, _ in lost} == {2}  # no other module was lost
    rejoined = [ev for ev in events if ev["event"] == "rejoined"]
    assert len(rejoined) == len(lost) and {ev["module"] for ev in rejoined} == {2}
    assert rejoined[-1]["episode"] > 2 + HANG_EPISODES - 1
    assert result.faults["lost_at_end"] == []
    assert list(read_metrics(out / "run-0" / "metrics.csv")["episode"]) == list(range(episodes))
    assert_gone(result.pids, str(tmp_path))
