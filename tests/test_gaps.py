"""The GAPS learner against numbers worked by hand, and the sampling rule's edges."""

import math

import numpy as np
import pytest

from module_node.gaps import Schedule, gaps_update, policy, sample


def test_update_from_a_uniform_policy_by_hand():
    theta = np.zeros((256, 9))
    counts = np.zeros((256, 9))
    counts[5, 3] = 2
    counts[5, 0] = 1  # C[5] = 3, pi = 1/9 everywhere
    new = gaps_update(theta, counts, reward=2.0, alpha=0.1, beta=1.0)
    # alpha R (C[o,a] - C[o] pi) = 0.2 (2 - 1/3), 0.2 (1 - 1/3), 0.2 (0 - 1/3)
    assert new[5, 3] == pytest.approx(0.2 * (2 - 1 / 3))
    assert new[5, 0] == pytest.approx(0.2 * (1 - 1 / 3))
    assert new[5, 1] == pytest.approx(-0.2 / 3)
    assert new[5].sum() == pytest.approx(0.0, abs=1e-15)
    assert not new[np.arange(256) != 5].any()
    assert not theta.any()  # the input is not changed


def test_update_with_a_skewed_policy_by_hand():
    theta = np.zeros((256, 9))
    theta[7, 0] = 1.0
    counts = np.zeros((256, 9))
    counts[7, 4] = 1.5  # fractional, as averaged counters are
    beta = 2.0
    z = math.exp(2.0) + 8.0
    pi0, pi_other = math.exp(2.0) / z, 1.0 / z
    new = gaps_update(theta, counts, reward=-1.0, alpha=0.5, beta=beta)
    assert new[7, 0] == pytest.approx(1.0 - 0.5 * (0 - 1.5 * pi0))
    assert new[7, 4] == pytest.approx(-0.5 * (1.5 - 1.5 * pi_other))
    assert new[7, 2] == pytest.approx(-0.5 * (0 - 1.5 * pi_other))


def test_zero_reward_changes_nothing():
    theta = np.random.default_rng(1).normal(size=(256, 9))
    counts = np.ones((256, 9))
    assert np.array_equal(gaps_update(theta, counts, 0.0, 0.1, 1.0), theta)


def test_shape_mismatch_is_our_misuse():
    with pytest.raises(ValueError, match="shape"):
        gaps_update(np.zeros((256, 9)), np.zeros((9, 256)), 1.0, 0.1, 1.0)


def test_policy_is_stable_for_large_parameters():
    theta = np.zeros((2, 9))
    theta[0, 2] = 1000.0
    pi = policy(theta, 3.0)
    assert np.allclose(pi.sum(axis=1), 1.0)
    assert pi[0, 2] == pytest.approx(1.0)
    assert np.allclose(pi[1], 1 / 9)


def test_sampling_boundaries():
    probs = np.array([0.5, 0.5, 0, 0, 0, 0, 0, 0, 0])
    assert sample(probs, 0.0) == 0
    assert sample(probs, np.nextafter(0.5, 0)) == 0
    assert sample(probs, 0.5) == 1  # u < cumsum is strict
    assert sample(probs, np.nextafter(1.0, 0)) == 1
    # Rounding leaves the cumulative sum short of 1: the last action is taken.
    short = np.array([0.3, 0.3, 0.3999999, 0, 0, 0, 0, 0, 0])
    assert sample(short, 0.99999999) == 8
    uniform = np.full(9, 1 / 9)
    assert [sample(uniform, (k + 0.5) / 9) for k in range(9)] == list(range(9))


def test_linear_schedule():
    s = Schedule(0.01, 0.001, 7000)
    assert s(0) == 0.01
    assert s(3500) == pytest.approx(0.0055)
    assert s(7000) == pytest.approx(0.001)
    assert s(100000) == pytest.approx(0.001)
    assert np.array_equal(s.values(6998, 4), np.array([s(e) for e in range(6998, 7002)]))
    assert Schedule(1.0, 3.0, 0)(0) == 3.0
