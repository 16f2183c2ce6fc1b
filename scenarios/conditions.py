"""The learning conditions as one table: what each one learns from, how it exchanges, when.

Core objects: ``Condition`` (one row), ``ConditionName`` (the names, one
member per row: code that names a condition uses a member, never a string),
``CONDITIONS`` (name -> row, in the
order of docs/explanation/model.md, "The conditions"; the engine's kernel code of a condition is its
``code``, its position here) and the vocabularies of the columns
(``REWARDS``, ``COUNTERS``, ``EXCHANGES`` and its ``MODULE_EXCHANGES``,
``WHEN``, ``CLOCKS``), and ``LIES``, what a lying module may share (the
engine's code of a lie is its position there).

Every consumer reads this table rather than naming conditions: the loader
validates names against it, the module node picks its reward and its
exchange core from it (``module_node.node``, ``module_node.cores``), the
coordinator its clock (``coordinator.core.exchange_clock``), alpha scaling
and central's sum, and the engine its kernel code and alpha scaling
(``coordinator.engine``). A new condition is one row here plus its
algorithm.
"""

# numba: compiled kernels read this file's constants.
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType


class ConditionName(StrEnum):
    """The name of each row of ``CONDITIONS``, in its order (a member equals its string)."""

    DGAPS = "dgaps"
    DGAPS_MEAN = "dgaps-mean"
    AGREE_STEP = "agree-step"
    AGREE_END = "agree-end"
    AGREE_RC = "agree-rc"
    FLOOD_ID = "flood-id"
    GOSSIP = "gossip"
    PARAMS = "params"
    PARAMS_AGREE = "params-agree"
    CENTRAL = "central"


REWARDS = ("own", "mean", "exchange")
"""The reward in the update: own R_i, the oracle mean dx, or the exchange's result."""
COUNTERS = ("own", "summed", "exchange")
"""The counters in the update: own, the sum over every module (the coordinator's), or the exchange's result."""
MODULE_EXCHANGES = ("averaging", "step-averaging", "flooding", "gossip")
"""The algorithms by which the modules exchange among themselves (a core each, ``module_node.cores``)."""
EXCHANGES = ("none", "central", *MODULE_EXCHANGES)
"""Who exchanges: nobody, the coordinator (central's sum), or the modules by one of the algorithms."""
WHEN = ("never", "episode end", "every step")
"""When the exchange runs."""
CLOCKS = ("none", "converge", "fixed", "flood", "gossip")
"""The mode of the coordinator's exchange clock (coordinator.core.exchange_clock)."""
PARAMETERS = ("own", "averaged")
"""What becomes of theta after the update: kept, or averaged with the face neighbours for k rounds."""


@dataclass(frozen=True, slots=True)
class Condition:
    """One learning condition's rules."""

    name: str
    """The condition's name on the command line and in files."""
    code: int
    """Its code in the engine's kernels (its position in CONDITIONS)."""
    reward: str
    """The reward in the update, one of REWARDS."""
    counters: str
    """The counters in the update, one of COUNTERS."""
    exchange: str
    """Who exchanges, one of EXCHANGES."""
    when: str
    """When the exchange runs, one of WHEN."""
    clock: str
    """The coordinator's clock mode for the modules' exchange, one of CLOCKS."""
    scaled: bool
    """alpha is multiplied by the scenario's alpha_scale (the counters are averaged)."""
    shared: bool
    """Every module holds one shared theta (the result is one 256 x 9 table)."""
    parameters: str
    """After the update, one of PARAMETERS: theta kept, or averaged ``agreement.parameter_rounds`` rounds."""
    summary: str
    """One line for people: what the condition does."""

    @property
    def module_exchange(self) -> bool:
        """The modules exchange among themselves (each needs an exchange core)."""
        return self.exchange in MODULE_EXCHANGES

    @property
    def per_step(self) -> bool:
        """The exchange runs after every time step (the module's core is told each step's displacement)."""
        return self.when == "every step"

    @property
    def counters_travel(self) -> bool:
        """Counters go on the wire (a module process needs the compiled experience codec)."""
        return self.counters != "own"

    @property
    def averages_parameters(self) -> bool:
        """Every update is followed by rounds of theta averaging with the face neighbours (``module_node.parameters``)."""
        return self.parameters == "averaged"


def _rows(*rows: tuple) -> MappingProxyType:
    table = {}
    assert tuple(row[0] for row in rows) == tuple(ConditionName), "one row per name, in the names' order"
    for code, row in enumerate(rows):
        c = Condition(str(row[0]), code, *row[1:])  # plain strings: argparse and messages show them as such
        for value, allowed in ((c.reward, REWARDS), (c.counters, COUNTERS), (c.exchange, EXCHANGES),
                               (c.when, WHEN), (c.clock, CLOCKS), (c.parameters, PARAMETERS)):
            assert value in allowed, (c.name, value)
        assert (c.clock == "none") != c.module_exchange, c.name
        assert not (c.averages_parameters and (c.shared or c.counters != "own")), c.name
        table[c.name] = c
    return MappingProxyType(table)


CONDITIONS = _rows(
    # name, reward, counters, exchange, when, clock, scaled, shared, parameters, summary
    (ConditionName.DGAPS, "own", "own", "none", "never", "none", False, False, "own",
     "each module learns from its own displacement and its own counters; nothing is exchanged"),
    (ConditionName.DGAPS_MEAN, "mean", "own", "none", "never", "none", False, False, "own",
     "each module learns from the robot's true mean displacement (an oracle) and its own counters"),
    (ConditionName.AGREE_STEP, "exchange", "own", "step-averaging", "every step", "fixed", False, False, "own",
     "neighbours average a running displacement estimate k rounds after every time step"),
    (ConditionName.AGREE_END, "exchange", "own", "averaging", "episode end", "converge", False, False, "own",
     "neighbours average their rewards to convergence at the episode's end; own counters"),
    (ConditionName.AGREE_RC, "exchange", "exchange", "averaging", "episode end", "converge", True, False, "own",
     "neighbours average rewards and counters together at the episode's end (alpha scaled)"),
    (ConditionName.FLOOD_ID, "exchange", "exchange", "flooding", "episode end", "flood", False, False, "own",
     "every module floods its reward and counters by id; each sums what it collects (equals central without loss)"),
    (ConditionName.GOSSIP, "exchange", "exchange", "gossip", "episode end", "gossip", True, False, "own",
     "asynchronous push-sum gossip of rewards and counters with random neighbours (alpha scaled)"),
    (ConditionName.PARAMS, "own", "own", "none", "episode end", "none", False, False, "averaged",
     "each module learns from its own reward and counters, then averages its theta with its neighbours k rounds"),
    (ConditionName.PARAMS_AGREE, "exchange", "own", "averaging", "episode end", "converge", False, False, "averaged",
     "neighbours agree on the reward as agree-end; each learns, then averages its theta with its neighbours k rounds"),
    (ConditionName.CENTRAL, "mean", "summed", "central", "episode end", "none", False, True, "own",
     "one shared policy learns from the mean displacement and every module's counters, summed by the coordinator"),
)


LIES = ("inflate", "flip", "counters", "stale")
"""What a lying module (fault kind 'lie') shares: its reward + 2T, its reward negated, random counters of T
steps, or the reward and counters of the episode its lie began, again and again (module_node.lies)."""
