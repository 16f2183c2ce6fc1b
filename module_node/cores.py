"""The exchange cores by the conditions table's ``exchange`` field, and the core of a condition.

Core objects: ``CORES`` (exchange -> core class, one per value of
``scenarios.conditions.MODULE_EXCHANGES``) and ``make_core``. Every core
imports only the base (``module_node.exchange``); this registry imports the
cores, so a new exchange is its module and one row here.
"""

import math
from types import MappingProxyType

import numpy as np

from module_node.averaging import AveragingCore
from module_node.exchange import ExchangeCore
from module_node.flooding import FloodingCore
from module_node.gossip import GossipCore
from module_node.step_agreement import StepAgreementCore
from protocol import experience
from protocol.constants import GOSSIP_INTERVAL
from protocol.errors import MisuseError
from scenarios.conditions import CONDITIONS, MODULE_EXCHANGES
from scenarios.loader import Agreement

CORES: MappingProxyType = MappingProxyType({
    "averaging": AveragingCore,
    "step-averaging": StepAgreementCore,
    "flooding": FloodingCore,
    "gossip": GossipCore,
})
"""The core class of each exchange among the modules (the table's ``exchange`` field)."""
assert tuple(CORES) == MODULE_EXCHANGES, "every exchange among the modules has one core"


def make_core(condition: str, module: int, agreement: Agreement, *,
              gossip_rng: np.random.Generator | None = None,
              gossip_interval: float = GOSSIP_INTERVAL, steps: int | None = None) -> ExchangeCore | None:
    """The exchange core of ``module`` under ``condition`` (None: the condition exchanges nothing).

    gossip needs ``gossip_rng``, the module's ``protocol.streams.gossip_stream``
    (it draws 2 * gossip_rounds doubles per episode), and ``gossip_interval``,
    the seconds one unit of activation delay lasts; ``agreement.bounds`` needs
    ``steps`` (T: no episode allows |R| > T).
    """
    if agreement.bounds and steps is None:
        raise MisuseError("agreement.bounds needs the episode's steps (the largest plausible reward)")
    rule = CONDITIONS.get(condition)
    if rule is None:
        raise MisuseError(f"unknown condition {condition!r}")
    if not rule.module_exchange:
        return None
    if rule.counters_travel:
        experience.warm_kernels()  # the core sends counters: load the codec now, not in the first exchange
    return CORES[rule.exchange].for_condition(rule, module, agreement, gossip_rng=gossip_rng,
                                             gossip_interval=gossip_interval,
                                             reward_bound=float(steps) if agreement.bounds else math.inf)
