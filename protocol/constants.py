"""The runtime's defaults and limits, one home each: timeouts, intervals, logging limits, the actions on processes.

Core objects: the timeouts and intervals of a run over zenoh (``START_TIMEOUT``
... ``GOSSIP_INTERVAL``), their virtual-time counterpart
(``VIRTUAL_GOSSIP_INTERVAL``), ``LOGGED_REJECTS`` and the action vocabularies
(``PROCESS_ACTIONS``, ``HOST_ACTIONS``, ``FAULT_ACTIONS``). Every config
dataclass (the launcher's ``LaunchOptions``, the coordinator's
``CoordinatorConfig`` and ``ClockTiming``, a module's ``ModuleSettings``, the
host agent's ``HostAgentConfig``) and every command line takes its default
from here, so a default is changed in one place. Times are seconds.
"""

# -- waiting for processes -------------------------------------------------------
START_TIMEOUT = 120.0
"""Seconds for the coordinator to open its session and for every module to say Hello (a module's wait for the
coordinator's first answer, counted from its start)."""
REPLY_TIMEOUT = 5.0
"""Seconds a module may take to answer (or, during an exchange, stay silent) before the coordinator counts it lost."""
STOP_TIMEOUT = 5.0
"""Seconds a child process gets to exit (at the end, or after SIGTERM) before it is killed."""
HOST_START_TIMEOUT = 300.0
"""Seconds a host agent waits for the launcher to answer its HostHello."""

# -- the exchange clock ------------------------------------------------------------
ROUND_TIMEOUT = 1.0
"""converge/fixed clocks: a round closes after this long even if some RoundDone is missing."""
FLOOD_PERIOD = 0.02
"""flood clock: the length of one flooding round (a flood later than that lands in the next round)."""
GOSSIP_SETTLE = 0.05
"""gossip clock: wait after the last module's report, for pushes in flight."""
GOSSIP_LIMIT = 30.0
"""gossip clock: the exchange ends this long after its start at the latest."""

# -- a module process --------------------------------------------------------------
HELLO_INTERVAL = 0.2
"""Seconds between Hellos (a module's, a host agent's) until the other side answers."""
IDLE_TIMEOUT = 300.0
"""A module gives up when nothing arrives for this many seconds (a hung coordinator)."""
RETURN_TIMEOUT = 10.0
"""A module gives up when the coordinator's liveliness token, once gone, has not come back within this many seconds."""
GOSSIP_INTERVAL = 0.001
"""Wall-clock seconds per unit of gossip activation delay in a run over zenoh (mean 0.5 ms between a module's
pushes)."""
VIRTUAL_GOSSIP_INTERVAL = 1.0
"""Virtual seconds per unit of gossip activation delay in memory (``coordinator.simulation``), where time moves
only when nothing is in flight, so the unit changes no result."""

# -- logging -------------------------------------------------------------------------
LOGGED_REJECTS = 20
"""Rejected messages (or envelopes that did not open) each process logs one by one; after that only counted."""

# -- actions on processes -----------------------------------------------------------
PROCESS_ACTIONS = ("kill", "stop", "cont", "restart")
"""What can be done to a module's process: SIGKILL, SIGSTOP, SIGCONT (or a restart if none is stopped), a new
process from its latest checkpoint."""
HOST_ACTIONS = ("start", *PROCESS_ACTIONS)
"""What a host agent does to one of its modules (``protocol.messages.HostOrder.action``;
docs/how-to/several-hosts.md)."""
FAULT_ACTIONS = (*PROCESS_ACTIONS, "kill-coordinator")
"""What the coordinator asks its launcher to do when a planned fault is due (``coordinator.faults.fault_control``)."""
