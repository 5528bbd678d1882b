"""Equations 9-11 against values worked out by hand, and the deterministic decision rule."""

from __future__ import annotations

import pytest

from robot_agent.brain import Brain
from robot_agent.qlearning import IGNORE, INSPECT, SHUTDOWN, QTable, decide, gamma


def test_gamma_is_eq_9():
    assert gamma(0) == 0.5
    assert gamma(1) == 0.25
    assert gamma(3) == 0.125




def test_q_updates_worked_example():
    t = QTable()
    # First visits: Q(s, a) = R(a) + 0.5 * max_a' Q(s', a'), Q(s') still 0.
    assert t.update("F", INSPECT, "G") == 50.0
    assert t.update("G", INSPECT, "C") == 50.0
    # C ignored on the way; next state G already has Q(G, inspect) = 50: 100 + 0.5 * 50 = 125.
    assert t.update("C", IGNORE, "G") == 125.0
    # Back in G, now ignored (first ignore there): 100 + 0.5 * max Q(H) = 100.
    assert t.update("G", IGNORE, "H") == 100.0
    # C ignored a second time: frequency 1 -> gamma 0.25; max Q(G) = max(50, 100) = 100.
    assert t.update("C", IGNORE, "G") == 100.0 + 0.25 * 100.0
    # The goal: 150 + gamma * 0 (nothing after the outside).
    assert t.update("H", SHUTDOWN, None) == 150.0
    assert t.frequency[("C", IGNORE)] == 2
    assert t.q["G"] == {INSPECT: 50.0, IGNORE: 100.0}


def test_eq_11_decision():
    assert decide(0.0, at_goal=False) == INSPECT
    assert decide(50.0, at_goal=False) == IGNORE
    assert decide(0.0, at_goal=True) == SHUTDOWN
    assert decide(150.0, at_goal=True) == SHUTDOWN


PAPER_ROUTES = {
    # The paper planner's full-coverage routes on 2EE (DESIGN.md), with arrival costs.
    "R1": [("F", 0), ("E", 1), ("D", 3), ("A", 5), ("B", 7), ("C", 8), ("G", 9), ("C", 10),
           ("H", 11)],
    "R2": [("C", 0), ("B", 1), ("A", 3), ("D", 5), ("F", 6), ("E", 7), ("G", 9), ("F", 10),
           ("H", 11)],
}


def simulate(routes, order):
    """Run brains that see each other's decisions at once, stepping robots in `order`
    (a list of robot ids, repeated): a stand-in for any interleaving of wall-clock arrivals."""
    brains = {r: Brain(r, "H") for r in routes}
    for b in brains.values():
        b.set_plan(1, routes)
    inspected = {r: [] for r in routes}
    steps = {r: 0 for r in routes}
    pending = list(order)
    stalls = 0
    while any(steps[r] < len(routes[r]) for r in routes):
        r = pending.pop(0)
        pending.append(r)
        if steps[r] >= len(routes[r]):
            continue
        b = brains[r]
        action = b.next_action(steps[r])
        if action is None:
            stalls += 1
            assert stalls < 1000, "deadlock"
            continue
        q = b.act(steps[r], action)
        room = routes[r][steps[r]][0]
        if action == INSPECT:
            inspected[r].append(room)
        for other in brains.values():
            if other is not b:
                if action in (INSPECT, IGNORE):
                    other.heard_q(r, room, q, inspected=action == INSPECT)
                other.heard_progress(r, steps[r] + 1)
        steps[r] += 1
    return inspected


@pytest.mark.parametrize("order", [["R1", "R2"], ["R2", "R1"], ["R1", "R1", "R1", "R2"],
                                   ["R2", "R2", "R2", "R2", "R1"]])
def test_paper_split_whatever_the_interleaving(order):
    got = simulate(PAPER_ROUTES, order)
    assert sorted(got["R1"]) == ["D", "E", "F", "G"]  # G: tie at cost 9, lower id wins
    assert sorted(got["R2"]) == ["A", "B", "C"]


def test_dead_robot_is_not_waited_for():
    b = Brain("R2", "H")
    b.set_plan(1, PAPER_ROUTES)
    # R2 at G (step 6, cost 9) must wait for R1's visit of G at the same cost...
    for step in range(6):
        b.act(step, INSPECT)
    assert b.next_action(6) is None
    assert [v.robot for v in b.blockers(6)] == ["R1"]
    # ...unless R1 died.
    b.heard_dead("R1", 0.0)
    assert b.next_action(6) == INSPECT


def test_a_room_the_store_acknowledged_is_not_inspected_again():
    """A dead robot's result reached the store, but reached us after we saw it die, and we
    refused it (`claims.FROM_DEAD`): the store's ack for it says the room is done. (CI of
    2026-12-18: R3 inspected C again after R2's kill.)"""
    b = Brain("R1", "H")
    b.set_plan(1, PAPER_ROUTES)
    b.heard_dead("R2", 0.0)
    assert b.next_action(0) == INSPECT  # F: nobody's result yet
    assert b.heard_stored(["F"], "R2")  # news
    assert b.next_action(0) == IGNORE and b.inspected_by["F"] == "R2"
    assert not b.heard_stored(["F"], "R2")


def test_stale_plan_is_ignored():
    b = Brain("R1", "H")
    assert b.set_plan(2, PAPER_ROUTES)
    assert not b.set_plan(1, {"R1": [("F", 0), ("H", 1)]})
    assert b.route[0] == ("F", 0.0)


@pytest.mark.parametrize("walk", [
    [],
    [["F", 1.0], ["H", 2.0]],           # does not start at cost 0
    [["F", 0], ["G", 2], ["E", 1], ["H", 3]],  # cost goes down
    [["F", 0], ["G", 1]],               # does not end outside
    [["F", 0], ["H", float("nan")]],
    [["F", 0], ["H", True]],
    [["F", 0, 1], ["H", 1]],
])
def test_a_malformed_route_in_a_plan_is_refused(walk):
    from qlacs_kernel.errors import ProtocolError
    from robot_agent.plans import walk as _walk

    with pytest.raises(ProtocolError):
        _walk("R1", walk, "H")
    assert _walk("R1", [["F", 0], ["G", 1], ["H", 2.5]], "H") == [("F", 0.0), ("G", 1.0),
                                                               ("H", 2.5)]
