"""The random-number streams of a run (docs/explanation/model.md, "Random streams"), one place for the spawn keys.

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
- gossip partner choices of module i in run r: ``(r, 3, i)``;
- test trial k of run r's learned policy (``dgaps evaluate`` / ``dgaps
  render``): module i's decisions ``(r, 4, k, 1, i)`` and the coordinator's
  order keys ``(r, 4, k, 0)``, consumed as in learning (one double per
  decision; N doubles per step), so a trial never reuses a learning draw.
- injected message impairment on module i's outgoing exchanges in run r:
  ``(r, 5, i)``;
- a lying module's random counters in run r: ``(r, 6)``: T doubles per
  episode from episode 0 on, whether it lies then or not.
"""

import numpy as np

ORDER_KEYS, DECISIONS, FAULT_DRAWS, GOSSIP_CHOICES, EVALUATION, IMPAIRMENT, LIE_DRAWS = 0, 1, 2, 3, 4, 5, 6
"""The second element of every spawn key: which kind of draws the stream gives."""


def _stream(seed: int, key: tuple[int, ...]) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=key)))


def module_stream(seed: int, run: int, module: int) -> np.random.Generator:
    return _stream(seed, (run, DECISIONS, module))


def module_streams(seed: int, run: int, n: int) -> list[np.random.Generator]:
    return [module_stream(seed, run, i) for i in range(n)]


def coordinator_stream(seed: int, run: int) -> np.random.Generator:
    return _stream(seed, (run, ORDER_KEYS))


def fault_stream(seed: int, run: int) -> np.random.Generator:
    return _stream(seed, (run, FAULT_DRAWS))


def gossip_stream(seed: int, run: int, module: int) -> np.random.Generator:
    return _stream(seed, (run, GOSSIP_CHOICES, module))


def evaluation_streams(seed: int, run: int, trial: int, n: int) -> tuple[list[np.random.Generator], np.random.Generator]:
    """Test trial `trial` of run `run`'s policy: the n modules' decision streams and the coordinator's."""
    modules = [_stream(seed, (run, EVALUATION, trial, DECISIONS, i)) for i in range(n)]
    return modules, _stream(seed, (run, EVALUATION, trial, ORDER_KEYS))


def impairment_stream(seed: int, run: int, module: int) -> np.random.Generator:
    """Message loss, duplication, delay and reordering on module `module`'s outgoing exchanges."""
    return _stream(seed, (run, IMPAIRMENT, module))


def lie_stream(seed: int, run: int) -> np.random.Generator:
    """A lying module's random counters (the run has at most one liar)."""
    return _stream(seed, (run, LIE_DRAWS))
