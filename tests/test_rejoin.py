"""The rejoin's rules (``module_node.rejoin.Rejoin``), sans-IO: Hellos held after a stop, the wait for the token."""

import math

from module_node.rejoin import ASK, ASK_EVERY, GIVE_UP, HELLO, REOPEN_AFTER, SETTLE, Rejoin


def test_a_short_gap_changes_nothing_and_a_stop_holds_hellos_until_settle_if_the_token_stays():
    r = Rejoin(stop_gap=1.0, return_timeout=10.0)
    assert not r.ran(0.9, 5.0) and r.quiet and r.wait(5.0) == math.inf
    assert r.ran(6.0, 10.0) and not r.quiet
    assert not r.ran(6.0, 10.1)  # already held
    assert r.due(10.0 + SETTLE - 0.01) is None and r.wait(10.0) == SETTLE
    assert r.due(10.0 + SETTLE) == HELLO and r.quiet
    assert r.due(20.0) is None


def test_a_token_that_goes_is_asked_for_reopened_once_and_given_up_on():
    r = Rejoin(stop_gap=1.0, return_timeout=10.0)
    r.ran(6.0, 0.0)
    assert r.token_gone(0.01) and not r.token_gone(0.02)  # a second word of the same loss is no new wait
    assert r.held_until is None and not r.quiet  # the Hello now waits for the token, not for SETTLE
    assert r.due(0.5) is None and r.wait(0.5) == ASK_EVERY + 0.01 - 0.5
    assert r.due(ASK_EVERY + 0.01) == ASK and not r.not_found(ASK_EVERY + 0.01)
    assert r.due(ASK_EVERY + 0.02) is None  # the next question a second later
    assert r.due(REOPEN_AFTER + 0.5) == ASK and r.not_found(REOPEN_AFTER + 0.5)
    assert r.due(REOPEN_AFTER + 1.6) == ASK and not r.not_found(REOPEN_AFTER + 1.6)  # once a wait
    assert r.due(10.02) == GIVE_UP


def test_the_token_back_ends_the_wait_and_a_new_loss_starts_a_new_one():
    r = Rejoin(stop_gap=1.0, return_timeout=10.0)
    r.token_gone(0.0)
    r.token_back()
    assert r.quiet and r.due(100.0) is None
    assert r.token_gone(200.0) and r.due(200.0 + ASK_EVERY) == ASK
    assert r.due(200.0 + REOPEN_AFTER + 0.1) == ASK and r.not_found(200.0 + REOPEN_AFTER + 0.1)  # a fresh reopen
