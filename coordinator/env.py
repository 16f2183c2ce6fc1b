"""The lattice robot as a PettingZoo environment: every module is an agent.

Core objects: ``LatticeRobotEnv`` (a ``pettingzoo.ParallelEnv``),
``parallel_env(**kwargs)`` (one) and ``env(**kwargs)`` (its AEC form through
PettingZoo's own ``parallel_to_aec``). Agents are ``"module_0"`` ...; each
observes its 8-neighbour byte (``Discrete(256)``) and acts in ``Discrete(9)``
(NOP and the eight moves, docs/explanation/model.md); an illegal move leaves it in place.

It is the engine's world, not a copy: the moves are
``coordinator.physics.rules``, the start grid is ``coordinator.engine.local``'s
``initial_state``, and the order of the modules in a step is drawn from
``protocol.streams.coordinator_stream(seed, run)`` as the engine draws it (N
order keys per step, the modules act in ascending key order, a block of
``max_cycles * N`` keys per episode). ``reset(seed=s)`` starts that stream;
a reset without a seed goes on to the next episode's block, so episode e of
an env seeded once is episode e of the engine's run.

Schedules (docs/how-to/pettingzoo.md):
- ``synchronous``: one ``step`` is one time step. Every module observed the
  state at its start; the moves are applied one at a time in the step's order,
  each checked against the state at that moment.
- ``sequential``: a module observes the state at its own turn, after the
  moves of the modules before it in that step, so its choice cannot be asked
  for at the start of the step. One ``step`` is one module's turn (PettingZoo's
  turn-based form in the parallel API, as ``turn_based_aec_to_parallel``):
  ``infos[agent]["active_agent"]`` names the module whose action is applied
  next; the other agents' actions are ignored. N turns make one time step;
  ``max_cycles`` counts time steps.

Rewards (``reward=``): ``"own"``: each module's own x displacement in the
step; ``"mean"``: the robot's mean displacement in the step (the thesis's
common reward). An episode's own rewards add up to R_i = x_i(T) - x_i(0).
"""

import operator
from pathlib import Path

import numpy as np
from gymnasium.spaces import Discrete
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from coordinator.engine.local import grid_origin, initial_state
from coordinator.physics import rules
from protocol.streams import coordinator_stream
from scenarios.loader import SCHEDULES, Scenario, load, resized

REWARDS = ("own", "mean")
"""own: each module's x displacement in the step; mean: the robot's mean displacement."""
ANSI_GLYPHS = "0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
"""Module i's character in the "ansi" picture (``#`` beyond these)."""
FRAME_INCHES = (4.0, 3.0)
FRAME_DPI = 80
"""Size of an "rgb_array" frame: 320 x 240 pixels."""


def _agent_name(i: int) -> str:
    return f"module_{i}"


class LatticeRobotEnv(ParallelEnv):
    """N sliding-square modules on the lattice, each an agent of a PettingZoo parallel env."""

    metadata = {"name": "dgaps_lattice_v0", "render_modes": ["rgb_array", "ansi"], "is_parallelizable": True}

    def __init__(self, scenario: str | Path | Scenario = "locomotion-15", modules: int | None = None,
                 schedule: str | None = None, reward: str = "own", max_cycles: int | None = None,
                 render_mode: str | None = None, run: int = 0):
        sc = scenario if isinstance(scenario, Scenario) else load(scenario)
        if modules is not None:
            if modules < 1:
                raise ValueError(f"modules must be at least 1, got {modules}")
            sc = resized(sc, modules)
        schedule = sc.episode.schedule if schedule is None else schedule
        if schedule not in SCHEDULES:
            raise ValueError(f"schedule {schedule!r}: not one of {', '.join(SCHEDULES)}")
        if reward not in REWARDS:
            raise ValueError(f"reward {reward!r}: not one of {', '.join(REWARDS)}")
        if max_cycles is not None and max_cycles < 1:
            raise ValueError(f"max_cycles must be at least 1, got {max_cycles}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r}: not one of {', '.join(self.metadata['render_modes'])}")
        if run < 0:
            raise ValueError(f"run must be non-negative, got {run}")
        self.scenario = sc
        self.schedule = schedule
        self.reward = reward
        self.max_cycles = sc.episode.steps if max_cycles is None else max_cycles
        self.render_mode = render_mode
        self.run = run
        n = sc.robot.modules
        self.possible_agents = [_agent_name(i) for i in range(n)]
        self.agents = []
        self._observation_space = Discrete(rules.N_OBSERVATIONS)
        self._action_space = Discrete(rules.N_ACTIONS)
        self._rng: np.random.Generator | None = None
        self._start: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._obs = np.empty(n, dtype=np.int64)
        self._figure = None

    # -- spaces: one object per env, the same for every agent ------------------
    def observation_space(self, agent: str) -> Discrete:
        return self._observation_space

    def action_space(self, agent: str) -> Discrete:
        return self._action_space

    # -- the episode -------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None or self._rng is None:
            # Unseeded, the stream gets fresh entropy, as gymnasium environments do.
            root = np.random.SeedSequence().entropy if seed is None else seed
            self._rng = coordinator_stream(root, self.run)
        n, cycles = len(self.possible_agents), self.max_cycles
        if self._start is None or self._start[0] != cycles:
            # The engine's start grid has a margin of T + 2 cells: no module reaches the border in T steps.
            robot = self.scenario.robot
            grid, pos = initial_state(n, robot.width, cycles, robot.ground)
            self._start = (cycles, grid, pos, grid_origin(cycles, robot.ground))
        _, grid, pos, self._origin = self._start
        self._grid, self._pos = grid.copy(), pos.copy()
        self._keys = self._rng.random(cycles * n).reshape(cycles, n)
        self._t = 0
        self._turn = 0
        self._order = np.argsort(self._keys[0], kind="mergesort")
        self.agents = self.possible_agents[:]
        return self._observations(), self._infos()

    def _action(self, actions: dict, i: int) -> int:
        agent = self.possible_agents[i]
        if agent not in actions:
            raise ValueError(f"no action for {agent}")
        a = operator.index(actions[agent])
        if not 0 <= a < rules.N_ACTIONS:
            raise ValueError(f"{agent}: action {a} outside 0..{rules.N_ACTIONS - 1}")
        return a

    def step(self, actions: dict):
        if not self.agents:
            return {}, {}, {}, {}, {}
        grid, pos = self._grid, self._pos
        n = len(self.possible_agents)
        before = pos[:, 0].copy()
        if self.schedule == "synchronous":
            chosen = [self._action(actions, i) for i in range(n)]
            for i in self._order:
                rules.apply_move(grid, pos, i, chosen[i])
            self._t += 1
        else:
            i = int(self._order[self._turn])
            rules.apply_move(grid, pos, i, self._action(actions, i))
            self._turn += 1
            if self._turn == n:
                self._turn = 0
                self._t += 1
        moved = (pos[:, 0] - before).tolist()
        if self.reward == "own":
            rewards = dict(zip(self.agents, map(float, moved)))
        else:
            rewards = dict.fromkeys(self.agents, sum(moved) / n)
        done = self._t == self.max_cycles
        if not done and self._turn == 0:
            self._order = np.argsort(self._keys[self._t], kind="mergesort")
        observations = self._observations()
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, done)
        infos = {a: {} for a in self.agents} if done else self._infos()
        if done:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _observations(self) -> dict[str, np.int64]:
        # numpy int64 scalars: the dtype of the Discrete space, as PettingZoo's checks want.
        rules.observe_all(self._grid, self._pos, self._obs)
        return dict(zip(self.agents, self._obs))

    def _infos(self) -> dict[str, dict]:
        if self.schedule == "synchronous":
            return {a: {} for a in self.agents}
        active = self.possible_agents[self._order[self._turn]]
        return {a: {"active_agent": active} for a in self.agents}

    # -- looking at it -------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        """N x 2 lattice coordinates of the modules now (a copy)."""
        return self._pos - self._origin

    @property
    def cycle(self) -> int:
        """Time steps completed in this episode."""
        return self._t

    def render(self) -> np.ndarray | str | None:
        if self.render_mode == "ansi":
            return self._ansi()
        if self.render_mode == "rgb_array":
            return self._rgb()
        return None

    def _ansi(self) -> str:
        cells = self.positions
        ground = self.scenario.robot.ground
        x0, x1 = int(cells[:, 0].min()) - 1, int(cells[:, 0].max()) + 1
        y0, y1 = (-1 if ground else int(cells[:, 1].min()) - 1), int(cells[:, 1].max()) + 1
        rows = [["." if y >= 0 or not ground else "=" for _ in range(x0, x1 + 1)] for y in range(y0, y1 + 1)]
        for i, (x, y) in enumerate(cells):
            rows[y - y0][x - x0] = ANSI_GLYPHS[i] if i < len(ANSI_GLYPHS) else "#"
        lines = ["".join(r) for r in reversed(rows)]
        return "\n".join([f"t = {self._t}, x {x0}..{x1}", *lines]) + "\n"

    def _rgb(self) -> np.ndarray:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from coordinator.analysis.drawing import draw_frame

        if self._figure is None:
            self._figure = Figure(figsize=FRAME_INCHES, dpi=FRAME_DPI, layout="constrained")
            FigureCanvasAgg(self._figure)
            self._figure.subplots()
        cells = self.positions
        ground = self.scenario.robot.ground
        xlim = (int(cells[:, 0].min()) - 2, int(cells[:, 0].max()) + 3)
        ylim = (-1 if ground else int(cells[:, 1].min()) - 2, int(cells[:, 1].max()) + 3)
        draw_frame(self._figure.axes[0], cells, self._t, xlim, ylim, ground)
        self._figure.canvas.draw()
        return np.asarray(self._figure.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self._figure = None


def parallel_env(**kwargs) -> LatticeRobotEnv:
    """The robot as a PettingZoo ParallelEnv (keywords: see ``LatticeRobotEnv``)."""
    return LatticeRobotEnv(**kwargs)


def env(**kwargs):
    """The robot as a PettingZoo AEC env, through PettingZoo's parallel_to_aec."""
    return parallel_to_aec(parallel_env(**kwargs))
