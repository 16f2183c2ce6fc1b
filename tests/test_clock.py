"""The coordinator's deadlines are on the monotonic clock: a step of the wall clock neither fires nor holds back one.

The sans-IO core takes ``now`` with every event and the wall clock's time
once, at its start, to date what it records. Its driver
(``coordinator.core.zenoh_coordinator.ZenohCoordinator``) is run here over
a transport that delivers nothing, with the ``time`` module it reads
replaced by a clock whose wall time jumps an hour forward or back while
the monotonic time runs on: the start timeout must fire after exactly the
start timeout of monotonic time either way.
"""

import types

import pytest

from coordinator.core import zenoh_coordinator
from coordinator.core.coordinator_core import CoordinatorConfig, CoordinatorCore
from coordinator.core.effects import Frame, Received, RunAborted, Timer
from coordinator.core.zenoh_coordinator import ZenohCoordinator
from module_node.parent import CHECK_EVERY
from protocol import messages as m

WALL = 1_800_000_000.0  # the wall clock's time at the start
START = 500.0  # the monotonic clock's
HOUR = 3600.0


def config(small, **kw) -> CoordinatorConfig:
    return CoordinatorConfig(run_id="0123456789abcdef0123456789abcdef", scenario=small(2, 4, modules=3, width=3),
                             condition="dgaps", seed=1, run=0, **kw)


@pytest.mark.parametrize("wall", [WALL, WALL - 10 * HOUR, None])
def test_the_core_times_out_on_now_and_dates_events_by_the_wall_clock(small, wall):
    core = CoordinatorCore(config(small, start_timeout=10.0, reply_timeout=3.0, watch=True))
    core.start(START, wall=wall)
    assert core.deadline == START + 10.0
    effects = []
    for i in range(3):
        effects += core.handle(Received(m.Hello(module=i, pid=100 + i, episodes_done=0)), START + 1.0)
    first = next(e for e in effects if isinstance(e, Frame))
    offset = 0.0 if wall is None else wall - START
    assert first.at == START + 1.0 + offset  # the wall clock's start, plus the monotonic time since
    for i in (0, 1):
        core.handle(Received(m.Act(episode=0, step=0, module=i, action=0)), START + 2.0)
    assert core.deadline == START + 1.0 + 3.0  # the reply timeout from the ObserveAll, on now's clock
    core.handle(Timer(), START + 3.99)
    assert core.members.lost == {}
    core.handle(Timer(), START + 4.0)
    assert set(core.members.lost) == {2}
    [lost] = [ev for ev in core.events if ev["event"] == "lost"]
    assert (lost["how"], lost["at"]) == ("timeout", START + 4.0 + offset)


class SteppedClock:
    """time.monotonic runs with the waits; time.time runs with it, plus `step` from the `at`-th wait on."""

    def __init__(self, step: float, at: int = 1):
        self.mono, self.step, self.at, self.waits = START, step, at, 0

    def monotonic(self) -> float:
        return self.mono

    def time(self) -> float:
        return WALL + (self.mono - START) + (self.step if self.waits >= self.at else 0.0)

    def wait(self, seconds: float) -> None:
        self.mono += seconds
        self.waits += 1


class Silent:
    """A transport on which nothing arrives: each recv waits its timeout out on the clock."""

    def __init__(self, clock: SteppedClock):
        self.clock = clock

    def recv(self, timeout):
        self.clock.wait(CHECK_EVERY if timeout is None else timeout)
        return None

    def send(self, key, data):
        pass


@pytest.mark.parametrize("step", [HOUR, -HOUR], ids=["forward", "back"])
def test_a_wall_clock_step_neither_fires_nor_holds_back_the_start_timeout(small, tmp_path, monkeypatch, step):
    clock = SteppedClock(step)
    monkeypatch.setattr(zenoh_coordinator, "time", types.SimpleNamespace(monotonic=clock.monotonic, time=clock.time))
    coordinator = ZenohCoordinator(config(small, start_timeout=10.0), tmp_path, Silent(clock))
    coordinator.prepare()
    with pytest.raises(RunAborted, match="timed out waiting for Hello"):
        coordinator.run()
    assert 10.0 <= clock.mono - START <= 10.0 + CHECK_EVERY
    assert clock.waits > 1  # the step came while it waited
