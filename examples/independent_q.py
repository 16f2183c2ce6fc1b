"""Independent tabular Q-learning on the lattice robot, through its PettingZoo env.

Every module is its own epsilon-greedy Q-learner over (observation byte,
action), learning from its own eastward displacement: a plug-in for your own
algorithm in about forty lines. With dgaps and its env extra installed
(pip install -e '.[env]'):

    python examples/independent_q.py --episodes 300

Under the sequential schedule (locomotion-15's) one env step is one module's
turn: only ``infos[agent]["active_agent"]`` acts, and a module's transition
runs from one of its turns to its next, with the rewards it got in between.
Under ``--schedule synchronous`` every module acts at every step.
"""

import argparse
import sys

import numpy as np

from coordinator.env import parallel_env


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="locomotion-15")
    p.add_argument("--modules", type=int, help="resize the robot (default: the scenario's)")
    p.add_argument("--schedule", choices=("sequential", "synchronous"), help="default: the scenario's")
    p.add_argument("--episodes", type=int, default=300)
    p.add_argument("--every", type=int, default=50, help="print a line every K episodes")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--alpha", type=float, default=0.1, help="Q-learning step size")
    p.add_argument("--gamma", type=float, default=0.95, help="discount per turn")
    p.add_argument("--epsilon", type=float, default=0.1, help="exploration rate")
    args = p.parse_args(argv)

    env = parallel_env(scenario=args.scenario, modules=args.modules, schedule=args.schedule, reward="own")
    agents = env.possible_agents
    n_obs, n_act = env.observation_space(agents[0]).n, env.action_space(agents[0]).n
    q = {a: np.zeros((n_obs, n_act)) for a in agents}
    rng = np.random.default_rng(args.seed)
    dxs = []
    for episode in range(args.episodes):
        obs, infos = env.reset(seed=args.seed if episode == 0 else None)
        start = env.positions[:, 0].mean()
        pending = {}  # agent -> (observation, action) of its last turn
        gained = dict.fromkeys(agents, 0.0)  # reward since that turn
        while env.agents:
            acting = [infos[env.agents[0]]["active_agent"]] if "active_agent" in infos[env.agents[0]] else env.agents
            actions = {}
            for a in acting:
                o = obs[a]
                if a in pending:
                    po, pa = pending[a]
                    q[a][po, pa] += args.alpha * (gained[a] + args.gamma * q[a][o].max() - q[a][po, pa])
                act = int(rng.integers(n_act)) if rng.random() < args.epsilon else int(q[a][o].argmax())
                pending[a], gained[a], actions[a] = (o, act), 0.0, act
            obs, rewards, _, _, infos = env.step(actions)
            for a, r in rewards.items():
                gained[a] += r
        for a, (po, pa) in pending.items():  # the episode's end: no next state
            q[a][po, pa] += args.alpha * (gained[a] - q[a][po, pa])
        dxs.append(env.positions[:, 0].mean() - start)
        if (episode + 1) % args.every == 0:
            print(f"episode {episode + 1}: dx {dxs[-1]:.2f}, mean of the last {args.every}: "
                  f"{np.mean(dxs[-args.every:]):.2f}", flush=True)
    changed = sum(int(np.count_nonzero(t)) for t in q.values())
    k = max(1, len(dxs) // 10)
    print(f"{changed} Q-table entries changed; mean dx of the first {k} episodes {np.mean(dxs[:k]):.2f}, "
          f"of the last {k} {np.mean(dxs[-k:]):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
