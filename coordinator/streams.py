"""The random-number streams of a run (DESIGN.md 2), one place for the spawn keys.

Core objects: ``module_stream`` / ``module_streams`` (a module's decision
uniforms), ``coordinator_stream`` (the step order keys) and ``fault_stream``
(fault draws). Every stream is ``Generator(PCG64(SeedSequence(seed,
spawn_key=key)))`` with these keys:

- module i of run r, decisions: ``(r, 1, i)``: one double per decision, in
  time order (T per episode for a live module);
- coordinator of run r, order keys: ``(r, 0)``: N doubles per time step; the
  live modules act in ascending order of their key (a random permutation);
- faults of run r: ``(r, 2)``, kept apart so that injecting faults does not
  change the order keys of the steps;
- gossip partner choices of module i in run r: ``(r, 3, i)``.
"""

import numpy as np

COORDINATOR, MODULE, FAULTS, GOSSIP = 0, 1, 2, 3


def _stream(seed: int, key: tuple[int, ...]) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


def module_stream(seed: int, run: int, module: int) -> np.random.Generator:
    return _stream(seed, (run, MODULE, module))


def module_streams(seed: int, run: int, n: int) -> list[np.random.Generator]:
    return [module_stream(seed, run, i) for i in range(n)]


def coordinator_stream(seed: int, run: int) -> np.random.Generator:
    return _stream(seed, (run, COORDINATOR))


def fault_stream(seed: int, run: int) -> np.random.Generator:
    return _stream(seed, (run, FAULTS))


def gossip_stream(seed: int, run: int, module: int) -> np.random.Generator:
    return _stream(seed, (run, GOSSIP, module))
