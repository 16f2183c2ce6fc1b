"""The agreement cores and the clock over the in-memory bus, messages on the full wire form."""

import numpy as np
import pytest

from coordinator.checks import assert_same_run
from coordinator.engine.local import run_local
from coordinator.core.exchange_clock import ClockTiming, ExchangeClock, clock_for
from coordinator.physics.lattice import Lattice
from protocol.streams import gossip_stream
from module_node.agreement_math import partner_face
from module_node.averaging import REPORT_EVERY
from module_node.cores import CORES, make_core
from module_node.exchange import END_ROUND
from protocol.messages import COORDINATOR_ID
from module_node.gaps import gaps_update
from protocol import messages as m
from protocol.errors import MisuseError
from scenarios.conditions import CONDITIONS
from scenarios.loader import Agreement, load, replace
from coordinator.simulation.memory_bus import BUS_TIMING, Bus, exchange, faces

L_SHAPE = [(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (0, 2), (0, 3)]
# A 2 x 5 block with a 5-long arm along the ground: the tip has one neighbour.
PROTRUSION = [(x, y) for y in range(2) for x in range(5)] + [(5 + k, 0) for k in range(5)]


def table(rng, entries=12):
    c = np.zeros((256, 9))
    for _ in range(entries):
        c[rng.integers(256), rng.integers(9)] += 1
    return c


def setup(cells, condition, seed=0, **agreement):
    lat = Lattice(cells)
    ag = Agreement(**agreement)
    cores = {i: make_core(condition, i, ag, gossip_rng=gossip_stream(seed, 0, i), gossip_interval=1.0)
             for i in range(lat.n)}
    return lat, cores, clock_for(condition, ag, BUS_TIMING)


def degrees(lat):
    return np.array([len(lat.neighbours(i)) for i in range(lat.n)])


# ---------------------------------------------------------------------------
# The registry


@pytest.mark.parametrize("condition", CONDITIONS)
def test_the_core_of_a_condition_is_its_exchanges_and_only_a_per_step_one_takes_steps(condition):
    rule = CONDITIONS[condition]
    core = make_core(condition, 0, Agreement(), gossip_rng=gossip_stream(0, 0, 0), gossip_interval=1.0)
    if not rule.module_exchange:
        assert core is None
        return
    assert type(core) is CORES[rule.exchange]
    faces = (1, None, None, None)
    if rule.per_step:
        assert core.step(0, 0, 1.0, faces, (0, 0), 0.0) == []
    else:
        with pytest.raises(MisuseError, match="episode's end"):
            core.step(0, 0, 1.0, faces, (0, 0), 0.0)


# ---------------------------------------------------------------------------
# What the averaging converges to


def test_neighbour_averaging_converges_to_the_degree_weighted_mean():
    lat, cores, clock = setup(L_SHAPE, "agree-end", tolerance=1e-12, max_rounds=5000)
    rewards = np.array([0.0, 1.0, 6.0, 2.0, 0.0, 0.0, 4.0])
    counts = [table(np.random.default_rng(i)) for i in range(lat.n)]
    got = exchange(Bus(1), cores, clock, 0, lat, rewards, counts)
    w = 1 + degrees(lat)
    weighted = (w * rewards).sum() / w.sum()
    assert abs(weighted - rewards.mean()) > 0.2  # the two means differ here
    for i, (r, c) in got.items():
        assert abs(r - weighted) < 1e-9
        assert np.array_equal(c, counts[i])  # agree-end: own counters
    assert clock.ended_by == "converged" and 1 < clock.rounds < 5000


def test_pairwise_averaging_converges_to_the_exact_mean():
    lat, cores, clock = setup(L_SHAPE, "agree-rc", update="pairwise", tolerance=1e-12, max_rounds=5000)
    rng = np.random.default_rng(5)
    rewards = rng.integers(-3, 8, lat.n).astype(float)
    counts = [table(rng) for _ in range(lat.n)]
    got = exchange(Bus(2), cores, clock, 0, lat, rewards, counts)
    mean_counts = np.mean(counts, axis=0)
    for r, c in got.values():
        assert abs(r - rewards.mean()) < 1e-9
        assert np.abs(c - mean_counts).max() < 1e-9
    # Each pairwise step keeps the sum: the total is the start's, to rounding.
    assert abs(sum(r for r, _ in got.values()) - rewards.sum()) < 1e-9


def test_protrusion_agrees_far_below_the_plain_mean():
    """The thesis's figure 5-4 effect: the arm's few links weigh little in neighbour averaging."""
    lat, cores, clock = setup(PROTRUSION, "agree-end", tolerance=1e-10, max_rounds=20000)
    rewards = np.zeros(lat.n)
    rewards[-1] = 15.0  # only the tip moved; the plain mean is 1
    got = exchange(Bus(3), cores, clock, 0, lat, rewards, [np.zeros((256, 9))] * lat.n)
    agreed = np.array([got[i][0] for i in range(lat.n)])
    w = 1 + degrees(lat)
    assert degrees(lat)[-1] == 1
    assert np.abs(agreed - 15.0 * w[-1] / w.sum()).max() < 1e-6
    assert agreed.max() < 0.6 * rewards.mean()  # 30 / 51 = 0.59 against 1.0

    # Pairwise averaging keeps the sum and agrees on the plain mean instead.
    lat, cores, clock = setup(PROTRUSION, "agree-end", update="pairwise", tolerance=1e-10, max_rounds=20000)
    got = exchange(Bus(3), cores, clock, 0, lat, rewards, [np.zeros((256, 9))] * lat.n)
    assert max(abs(r - 1.0) for r, _ in got.values()) < 1e-6


def test_pairwise_matchings_are_symmetric_and_cover_every_edge():
    rng = np.random.default_rng(8)
    for _ in range(20):
        lat = Lattice([(0, 0)])
        cells = {(0, 0)}
        while len(cells) < 12:  # a random face-connected blob
            x, y = list(cells)[rng.integers(len(cells))]
            dx, dy = ((0, 1), (1, 0), (0, -1), (-1, 0))[rng.integers(4)]
            if y + dy >= 0:
                cells.add((x + dx, y + dy))
        lat = Lattice(sorted(cells))
        f, pos = faces(lat), lat.positions
        covered = set()
        for r in range(4):
            for i in range(lat.n):
                side = partner_face(r, pos[i][0] & 1, pos[i][1] & 1)
                j = f[i][side]
                if j is not None:
                    assert f[j][partner_face(r, pos[j][0] & 1, pos[j][1] & 1)] == i
                    covered.add(frozenset((i, j)))
        edges = {frozenset((i, j)) for i in range(lat.n) for j in lat.neighbours(i)}
        assert covered == edges


# ---------------------------------------------------------------------------
# Flooding (Algorithm 3)


@pytest.mark.parametrize("clock_first", [True, False])
def test_flooding_without_loss_is_the_central_update(clock_first):
    lat, cores, clock = setup(PROTRUSION, "flood-id", flood_timeout=2)
    rng = np.random.default_rng(4)
    rewards = rng.integers(-2, 6, lat.n).astype(float)
    counts = [table(rng, 30) for _ in range(lat.n)]
    got = exchange(Bus(4, clock_first=clock_first), cores, clock, 0, lat, rewards, counts)
    theta = rng.normal(size=(256, 9))
    central = gaps_update(theta, np.sum(counts, axis=0), rewards.mean(), 0.01, 2.0)
    for r, c in got.values():
        assert np.abs(gaps_update(theta, c, r, 0.01, 2.0) - central).max() < 1e-12
    assert clock.ended_by == "quiet"
    if clock_first:  # every tick lands before the round's floods: the diameter's rounds, then the quiet ones
        assert clock.rounds == 10 + 2


def test_flood_id_learns_exactly_what_central_learns():
    s = load("locomotion-15")
    s = replace(s, "robot", modules=8, width=2)
    s = replace(s, "episode", steps=12)
    s = replace(s, "learning", alpha_start=0.5, alpha_end=0.2, alpha_decay=20)
    flood = run_local(s, "flood-id", seed=2, episodes=40)
    central = run_local(s, "central", seed=2, episodes=40)
    # the same policy in every episode: dx and moves (rounds: central has none; theta: N copies against one)
    assert_same_run(flood, central, ignore=("rounds", "theta"))
    assert np.abs(flood.theta - central.theta[None]).max() < 1e-12
    assert np.abs(central.theta).max() > 0.1


def test_a_cut_off_module_floods_alone_and_the_flood_ends_by_timeout():
    lat, cores, clock = setup(L_SHAPE, "flood-id", flood_timeout=3, max_rounds=50)
    rng = np.random.default_rng(6)
    rewards = rng.integers(0, 5, lat.n).astype(float)
    counts = [table(rng) for _ in range(lat.n)]
    cut = 6  # the top of the L's long arm: its one link is lost both ways
    bus = Bus(5, drop=lambda src, dst, msg: COORDINATOR_ID not in (src, dst) and cut in (src, dst))
    got = exchange(bus, cores, clock, 0, lat, rewards, counts)
    assert bus.dropped > 0
    assert clock.ended_by == "quiet" and clock.rounds < 50
    assert got[cut][0] == rewards[cut] and np.array_equal(got[cut][1], counts[cut])
    rest = [i for i in range(lat.n) if i != cut]
    for i in rest:
        assert got[i][0] == pytest.approx(rewards[rest].mean())
        assert np.array_equal(got[i][1], np.sum([counts[j] for j in rest], axis=0))


# ---------------------------------------------------------------------------
# Gossip (Algorithm 4)


def test_gossip_conserves_mass_and_approaches_the_mean():
    lat, cores, clock = setup(L_SHAPE, "gossip", gossip_rounds=150)
    rng = np.random.default_rng(7)
    rewards = rng.integers(-2, 9, lat.n).astype(float)
    counts = [table(rng) for _ in range(lat.n)]
    got = exchange(Bus(6), cores, clock, 0, lat, rewards, counts)
    assert clock.ended_by == "reported" and clock.rounds == 150
    sums, weights = zip(*(c.mass for c in cores.values()))
    assert abs(sum(weights) - lat.n) < 1e-12 and abs(sum(sums) - rewards.sum()) < 1e-12
    mean_counts = np.mean(counts, axis=0)
    for r, c in got.values():
        assert abs(r - rewards.mean()) < 1e-3
        assert np.abs(c - mean_counts).max() < 1e-3


# ---------------------------------------------------------------------------
# Bad, stale and repeated messages change nothing


@pytest.mark.parametrize("condition,update", [("agree-end", "neighbors"), ("agree-rc", "pairwise"),
                                              ("flood-id", "neighbors"), ("gossip", "neighbors")])
def test_duplicated_messages_change_nothing(condition, update):
    rng = np.random.default_rng(9)
    rewards = rng.integers(0, 6, len(L_SHAPE)).astype(float)
    counts = [table(rng) for _ in L_SHAPE]
    results = []
    for dup in (None, lambda src, dst, msg: src != COORDINATOR_ID and dst != COORDINATOR_ID):
        lat, cores, clock = setup(L_SHAPE, condition, update=update, tolerance=1e-6, gossip_rounds=40)
        bus = Bus(7, duplicate=dup, clock_first=True)
        results.append((exchange(bus, cores, clock, 0, lat, rewards, counts), clock.rounds, cores))
    (plain, rounds, _), (doubled, rounds2, cores) = results
    assert rounds == rounds2
    for i in plain:
        assert plain[i][0] == doubled[i][0] and np.array_equal(plain[i][1], doubled[i][1])
    if condition == "flood-id":
        assert sum(c.repeats for c in cores.values()) > 0
    else:
        assert sum(c.rejected["duplicate"] + c.rejected["stale round"] for c in cores.values()) > 0


def test_stale_foreign_and_early_messages():
    ag = Agreement(tolerance=1e-9)
    a, b, c = (make_core("agree-end", i, ag) for i in range(3))
    zero = np.zeros((256, 9))
    # b's share of episode 4 reaches a before a's own episode has begun: kept, used once a starts.
    b.start(4, 3.0, zero, (None, None, None, 0), (1, 0), 0.0)
    b_share = b.tick(m.RoundTick(episode=4, round=0), 0.0)
    assert a.handle(b_share[0][1], 0.0) == []
    out = a.start(4, 1.0, zero, (None, 1, None, None), (0, 0), 0.0)  # b's share says round 0 is open
    kinds = [msg.kind for _, msg in out]
    # Round 0 done (x = 2) and not converged: a opened round 1 by itself (rounds paced by the shares),
    # and does not report round 0 (its next report says it).
    assert kinds == ["reward_share", "reward_share"] and a.value == 2.0
    assert a.tick(m.RoundTick(episode=4, round=0), 0.0) == []  # the clock's tick of a round already open
    for bad in (
        m.RewardShare(episode=4, round=0, sender=1, value=99.0),  # duplicate of round 0
        m.RewardShare(episode=3, round=0, sender=1, value=99.0),  # an old episode
        m.RewardShare(episode=4, round=5, sender=1, value=99.0),  # far ahead of the clock
        m.Flood(episode=4, sender=1, origin=1, reward=1.0, experience=b''),  # wrong kind
    ):
        assert a.handle(bad, 0.0) == []
    assert a.handle(m.RewardShare(episode=4, round=1, sender=2, value=99.0), 0.0) == []  # c is no neighbour
    a.tick(m.RoundTick(episode=4, round=1), 0.0)
    assert a.rejected["not a partner this round"] == 1
    assert sum(a.rejected.values()) == 5
    a.tick(m.RoundTick(episode=4, round=END_ROUND), 0.0)
    assert a.done and a.handle(m.RewardShare(episode=4, round=2, sender=1, value=99.0), 0.0) == []
    assert a.rejected["after the end"] == 1
    assert a.result()[0] == 2.0  # round 1 closed at the end with no share: unchanged
    with pytest.raises(MisuseError):
        c.result()


def test_a_lost_share_closes_the_round_by_the_clock_timeout():
    timing = ClockTiming(round_timeout=0.5)
    lat, cores, _ = setup(L_SHAPE, "agree-end", tolerance=1e-9, max_rounds=6)
    clock = ExchangeClock("converge", max_rounds=6, timing=timing)
    lost = lambda src, dst, msg: isinstance(msg, m.RewardShare) and (src, dst) == (6, 5)  # noqa: E731
    rewards = np.arange(lat.n, dtype=float)
    bus = Bus(8, drop=lost)
    got = exchange(bus, cores, clock, 0, lat, rewards, [np.zeros((256, 9))] * lat.n)
    assert clock.ended_by == "max_rounds" and clock.rounds == 6
    assert bus.now == 6 * 0.5  # every round waited for its timeout
    # Module 5 never hears 6, closes each round at the next tick with what it has.
    assert all(c.done for c in cores.values()) and cores[5].rounds == 6
    assert got[6][0] != got[5][0]


def test_clock_flood_mode_counts_quiet_rounds_and_the_max():
    clock = ExchangeClock("flood", max_rounds=4, flood_timeout=10, timing=ClockTiming(flood_period=1.0))
    out = clock.start(0, [0, 1], 0.0)
    assert [t.round for _, t in out] == [0, 0]
    for now in (1.0, 2.0, 3.0):
        ticks = clock.poll(now)
        r = ticks[0][1].round
        for i in (0, 1):
            clock.handle(m.RoundDone(episode=0, round=r - 1, module=i, converged=False, value=0.0), now)
    end = clock.poll(4.0)
    assert clock.done and clock.ended_by == "max_rounds" and clock.rounds == 4
    assert {t.round for _, t in end} == {END_ROUND}
    assert clock.handle(m.RoundDone(episode=0, round=3, module=0, converged=True, value=0.0), 4.0) == []
    assert clock.rejected["not the running exchange"] == 1


def test_agree_step_waits_for_its_step_and_averages_k_rounds():
    ag = Agreement(step_exchanges=2)
    a, b = (make_core("agree-step", i, ag) for i in range(2))
    zero = np.zeros((256, 9))
    a.step(0, 0, 1.0, (None, 1, None, None), (0, 0), 0.0)
    b.step(0, 0, 0.0, (None, None, None, 0), (1, 0), 0.0)
    tick = m.RoundTick(episode=0, round=0)
    share_a, share_b = a.tick(tick, 0.0)[0][1], b.tick(tick, 0.0)[0][1]
    # Two exchanges: (1 + 0) / 2, then unchanged. Every round of a step runs: each opens round 1 by itself.
    ((_, done_a), (_, next_a)), ((_, done_b), (_, next_b)) = a.handle(share_b, 0.0), b.handle(share_a, 0.0)
    share_a, share_b = next_a, next_b
    assert (done_a.round, done_b.round, share_a.round, share_b.round) == (0, 0, 1, 1)
    assert a.tick(m.RoundTick(episode=0, round=1), 0.0) == []  # the clock's tick of a round already open
    b.handle(share_a, 0.0)
    assert [msg.kind for _, msg in a.handle(share_b, 0.0)] == ["round_done"]  # the step's last round
    assert a.value == b.value == 0.5
    # Step 1's first tick comes before a hears of step 1: it waits for the step.
    assert a.tick(m.RoundTick(episode=0, round=2), 0.0) == []
    out = a.step(0, 1, 2.0, (None, 1, None, None), (0, 0), 0.0)
    assert [msg.value for _, msg in out] == [2.5]
    a.start(0, 99.0, zero, (None, 1, None, None), (0, 0), 0.0)
    assert a.done and a.result()[0] == 2.5  # the open round closed unheard; the reward argument is unused



def test_a_module_reports_converged_rounds_and_every_few_others_and_the_clock_infers_the_rest():
    clock = ExchangeClock("converge", max_rounds=40)
    assert [t.round for _, t in clock.start(0, [0, 1], 0.0)] == [0, 0]

    def report(i, r, converged):
        msg = m.RoundDone(episode=0, round=r, module=i, converged=converged, value=0.0)
        return [(j, t.round) for j, t in clock.handle(msg, 0.0)]

    assert report(0, REPORT_EVERY - 1, False) == [] and clock.open_round == 0  # module 1 not heard of yet
    # Module 1 converged in round 2 and said nothing of rounds 0 and 1: they close, not converged. Module 0's
    # report said it did not converge in round 2 either: round 3 opens, ticked to module 1 only (it waits).
    assert report(1, 2, True) == [(1, 3)] and clock.open_round == 3 and clock.rounds == 3
    assert report(1, 2, True) == [] and clock.rejected["not the open round"] == 1
    assert report(0, 9, True) == []  # round 3 still waits for module 1
    assert report(0, 9, True) == [] and clock.rejected["duplicate"] == 1
    assert sorted(report(1, 9, True)) == [(0, END_ROUND), (1, END_ROUND)]
    assert clock.done and clock.ended_by == "converged" and clock.rounds == 10 and clock.timeouts == 0


def test_an_unconverged_round_is_reported_every_few_rounds_and_at_the_last():
    ag = Agreement(tolerance=1e-300, max_rounds=2 * REPORT_EVERY + 3)  # no module converges
    cores = [make_core("agree-end", i, ag) for i in range(3)]
    row = [(None, 1, None, None), (None, 2, None, 0), (None, None, None, 1)]  # 0 - 1 - 2
    zero = np.zeros((256, 9))
    for i, core in enumerate(cores):
        core.start(0, (0.0, 1.0, 3.0)[i], zero, row[i], (i, 0), 0.0)
    pending = [(i, to, msg) for i, core in enumerate(cores) for to, msg in core.tick(m.RoundTick(episode=0, round=0), 0.0)]
    reports = {0: [], 1: [], 2: []}
    while pending:
        src, to, msg = pending.pop(0)
        if to == COORDINATOR_ID:
            reports[src].append((msg.round, msg.converged))
        else:
            pending += [(to, dst, out) for dst, out in cores[to].handle(msg, 0.0)]
    every = [(REPORT_EVERY - 1, False), (2 * REPORT_EVERY - 1, False), (ag.max_rounds - 1, False)]
    assert reports == {0: every, 1: every, 2: every}
    assert all(c.rounds == ag.max_rounds for c in cores)
