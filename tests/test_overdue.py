"""The overdue rule (`qlacs_kernel.overdue`): when a robot out of contact is suspected."""

from __future__ import annotations

import pytest

import qlacs_kernel.overdue as rules
from qlacs_kernel import defaults
from qlacs_kernel.overdue import (
    Progress,
    StuckWatch,
    due_at,
    next_check,
    overdue,
    stuck,
    walk_time,
)

WALK = [("A", 2.0), ("B", 5.0), ("C", 9.0), ("H", 12.0)]


def test_the_first_plan_counts_the_whole_walk_a_re_plan_from_its_commit_point():
    assert walk_time(WALK, 1, 0.5) == 6.0
    assert walk_time(WALK, 2, 0.5) == 5.0  # from A (cost 2), where the robot committed
    assert walk_time([], 1, 0.5) == 0.0
    assert walk_time([("H", 7.0)], 3, 0.1) == 0.0


def test_due_is_the_plan_time_plus_the_factor_times_the_walk_plus_readings_and_margin():
    rooms = len({room for room, _ in WALK})
    assert due_at(100.0, WALK, 1, 0.5) == pytest.approx(
        100.0 + defaults.OVERDUE_FACTOR * 6.0 + defaults.READ_ALLOWANCE_S * rooms
        + defaults.OVERDUE_MARGIN_S)
    assert due_at(100.0, WALK, 1, 0.5, factor=1.0, margin_s=0.0, read_s=0.0) == 106.0
    assert due_at(0.0, WALK, 2, 1.0, factor=3.0, margin_s=4.0, read_s=0.0) == 34.0
    # In a re-plan, the commit point is where the robot stands: its rooms after it only.
    assert due_at(0.0, WALK, 2, 1.0, factor=0.0, margin_s=0.0, read_s=1.0) == len(
        {room for room, _ in WALK[1:]})


@pytest.mark.parametrize(("in_contact", "now", "last", "expected"), [
    (False, 120.0, 0.0, True),  # past due, silent long enough
    (False, 119.9, 0.0, False),  # not due yet
    (True, 500.0, 0.0, False),  # in contact: never overdue
    (False, 120.0, 100.0, False),  # heard 20 s ago: alive, late
    (False, 160.0, 100.0, True),  # and silent a margin since
])
def test_overdue_needs_out_of_contact_past_due_and_silent_a_margin(in_contact, now, last,
                                                                     expected):
    assert overdue(120.0, last, in_contact, now, margin_s=60.0) is expected


def test_next_check_is_when_overdue_first_turns_true():
    for due, last in ((120.0, 0.0), (120.0, 100.0), (50.0, 80.0)):
        t = next_check(due, last, margin_s=60.0)
        assert overdue(due, last, False, t, margin_s=60.0)
        assert not overdue(due, last, False, t - 1e-6, margin_s=60.0)


def test_alive_but_stuck_needs_past_due_and_no_sign_of_work_for_a_margin():
    margin = defaults.OVERDUE_MARGIN_S
    assert stuck(100.0, 50.0, 110.0)  # past due, nothing for 60 s
    assert not stuck(100.0, 50.0, 99.9)  # not due yet
    assert not stuck(100.0, 80.0, 139.9)  # it worked 59.9 s ago
    assert stuck(100.0, 80.0, 80.0 + margin)
    assert next_check(100.0, 80.0) == 80.0 + margin


def test_progress_counts_a_new_step_and_once_the_walk_is_done_any_message():
    seen = Progress()
    assert seen.since("R1", False) is None  # never seen
    seen.saw("R1", 2, 10.0)
    seen.saw("R1", 2, 30.0)  # the same step: no progress
    assert seen.since("R1", False) == 10.0
    seen.heard_from("R1", 40.0)  # a state, say, at the same step
    assert seen.since("R1", False) == 10.0  # walking: a message is not progress
    assert seen.since("R1", True) == 40.0  # walk done (in reserve): it is
    seen.saw("R1", 3, 60.0)  # a visit decided
    assert seen.since("R1", False) == 60.0


# A walk of (room, cumulative cost): base range is the rooms named "in*".
TRIP = [["H", 0], ["in1", 1], ["out1", 3], ["out2", 5], ["in2", 7], ["out3", 9], ["out4", 12],
        ["in3", 14], ["H", 15]]


def _reach(room: str) -> bool:
    return room.startswith(("in", "H"))


@pytest.mark.parametrize("step,window,want", [
    (2, 0.5, (6.0, 3)),  # at in1 (2 visits decided), on its way to out1: back at in2
    (2, 6.0, (13.0, 6)),  # the window reaches out3: back at in3 at the latest
    (5, 0.5, (7.0, 3)),  # in in2, on its way to out3: back at in3
    (6, 0.5, (5.0, 2)),  # at out3: back at in3
    (0, 100.0, (15.0, 8)),  # the whole walk in the window: its end
    (9, 0.5, (0.0, 1)),  # at the end
])
def test_next_contact_is_the_latest_way_back_into_reach_within_the_window(step, window, want):
    assert rules.next_contact(TRIP, step, _reach, window) == want


def test_next_contact_when_every_room_of_the_window_is_in_reach_is_the_window_end():
    walk = [["H", 0], ["in1", 1], ["in2", 2], ["out1", 4]]
    assert rules.next_contact(walk, 1, _reach, 1.0) == (2.0, 2)  # H..in2: in2 is the end
    assert rules.next_contact([], 0, _reach, 1.0) is None


def test_a_promise_counts_only_if_fresh_and_under_the_plan_followed():
    plan_due = 500.0
    words = rules.promise_of([10.0, 2.0], 100.0, 3)
    assert words == (100.0, 10.0, 2, 3)
    by_word = 100.0 + 2 * 10.0 * 0.5 + 2 * defaults.READ_ALLOWANCE_S + defaults.OVERDUE_MARGIN_S
    assert rules.promised(100.0, 10.0, 2, 0.5) == by_word
    assert rules.away_due(plan_due, words, 104.0, 3, 0.5) == by_word
    assert rules.away_due(50.0, words, 104.0, 3, 0.5) == 50.0  # never later than the plan's
    # Vanished too long after its word: it may be further than it spoke for.
    assert rules.away_due(plan_due, words, 100.0 + defaults.PROMISE_WINDOW_S + 0.1, 3,
                            0.5) == plan_due
    assert rules.away_due(plan_due, words, 104.0, 4, 0.5) == plan_due  # a newer plan since
    # Its word is for a newer plan than ours: ours is for a route it left.
    assert rules.away_due(50.0, words, 104.0, 2, 0.5) == by_word
    assert rules.away_due(None, words, 104.0, 2, 0.5) == by_word
    assert rules.away_due(plan_due, None, 104.0, 3, 0.5) == plan_due
    assert rules.away_due(None, words, 104.0, 3, 0.5) is None


@pytest.mark.parametrize("words", [None, [], [1.0], [1.0, 2.0, 3.0], [-1.0, 2.0],
                                   [float("nan"), 1.0], [1.0, float("inf")]])
def test_a_malformed_promise_is_no_promise(words):
    assert rules.promise_of(words, 1.0, 1) is None


def test_the_stuck_watch_names_a_robot_once_its_wake_up_has_passed_in_the_plans_order():
    w = StuckWatch()
    w.reset(["R1", "R2", "R3"])
    assert w.take_dirty() == ["R1", "R2", "R3"] and w.take_dirty() == []
    w.schedule("R3", 5.0)
    w.schedule("R1", 7.0)
    w.schedule("R2", None)  # never seen: only when touched
    assert w.due(4.9) == []
    w.schedule("R1", 5.0)  # looked at again: its older wake-up no longer counts
    assert w.due(6.0) == ["R1", "R3"] and w.due(100.0) == []  # each once
    w.touch("R2")
    w.touch("R9")  # not of the plan
    assert w.take_dirty() == ["R2"]
    w.touch_all()
    assert w.take_dirty() == ["R1", "R2", "R3"]
