"""`qlacs_kernel.trust`: suspect sensors, rooms awaiting re-inspection and the results that
decide a room, as the coordinator and every robot keep them (issue 14 section 2)."""

from __future__ import annotations

from coordinator.records import Inspection
from coordinator.verdicts import duplicates, result_of, room_view, suspect_entry
from qlacs_kernel.entry import DO_NOT_ENTER, NOT_CLEARED, decide
from qlacs_kernel.hazards import disagree
from qlacs_kernel.trust import Result, Trust, third_robots

GOOD = {"rc_mm": 2.0, "ch4": 2.0, "o2": 20.9}
NO_GAS = {"rc_mm": 2.0, "ch4": None, "o2": None}


def test_a_sensor_that_failed_its_checks_is_suspect_from_then_on_and_its_room_awaits():
    t = Trust()
    t.add("A", Result("R1", 0, GOOD))
    t.add("E", Result("R1", 1, NO_GAS, ("tg",)))
    t.add("G", Result("R1", 2, GOOD, ("tg",)))  # suspect already: the robot says so too
    assert t.suspect["R1"]["tg"].step == 1 and t.suspect["R1"]["tg"].room == "E"
    assert "failed its checks in E" in t.suspect["R1"]["tg"].why
    assert t.untrusted(t.results["A"][0]) == []  # before: still trusted
    assert t.pending() == ["E", "G"]
    # Another robot re-inspects E: that result decides, and E waits no more.
    t.add("E", Result("R2", 3, GOOD, recheck=True))
    assert t.reinspected("E") and t.pending() == ["G"]
    assert [r.robot for r in t.counting("E")] == ["R2"]
    assert [r.robot for r in t.counting("A")] == ["R1"]


def test_a_later_reading_of_a_suspect_kind_is_not_trusted_even_if_its_robot_did_not_know():
    t = Trust()
    t.add("E", Result("R1", 1, NO_GAS, ("tg",)))
    late = Result("R1", 4, GOOD)  # the robot had not learnt it (it says nothing)
    t.add("B", late)
    assert t.untrusted(late) == ["tg"] and "B" in t.pending()


def test_the_re_inspection_may_reach_the_coordinator_first():
    t = Trust()
    t.add("E", Result("R4", 0, GOOD, recheck=True))
    t.add("E", Result("R2", 0, NO_GAS, ("tg",)))
    assert t.reinspected("E") and t.pending() == []
    assert [r.robot for r in t.counting("E")] == ["R4"]


def test_a_re_inspection_that_disagrees_beyond_tolerance_makes_the_first_robot_suspect():
    t = Trust()
    t.add("E", Result("R1", 2, {"rc_mm": 2.0, "ch4": None}, ("tg",)))
    t.add("E", Result("R2", 5, {"rc_mm": 40.0, "ch4": 2.0}, recheck=True))
    assert t.suspect["R1"]["rc"].step == 2
    assert "R2's re-inspection" in t.suspect["R1"]["rc"].why
    assert "R2" not in t.suspect
    # Within what two healthy instruments may differ: no suspicion.
    u = Trust()
    u.add("E", Result("R1", 2, {"rc_mm": 2.0, "ch4": None}, ("tg",)))
    u.add("E", Result("R2", 5, {"rc_mm": 2.4, "ch4": 2.0}, recheck=True))
    assert "rc" not in u.suspect.get("R1", {})
    assert not disagree("rc_mm", 2.0, 2.4) and disagree("rc_mm", 2.0, 40.0)


def test_what_a_commit_carries_merges_deterministically():
    a, b = Trust(), Trust()
    a.add("E", Result("R1", 1, NO_GAS, ("tg",)))
    b.merge(*a.export(), by="R2")
    assert b.pending() == ["E"] and b.suspect["R1"]["tg"].step == 1
    a.add("E", Result("R3", 4, GOOD, recheck=True))
    b.merge(*a.export(), by="R3")
    assert b.pending() == [] and a.export()[2] == ["E"]


def test_a_state_heard_before_the_result_says_the_room_awaits_and_the_result_replaces_it():
    a, b = Trust(), Trust()
    a.add("E", Result("R5", 1, NO_GAS, ("tg",)))
    state = a.state_of("R5")
    assert state == {"untrusted": {"E": {"tg": 1}}, "rechecked": {}}
    b.heard_state("R5", **state)
    assert b.pending() == ["E"] and b.suspect["R5"]["tg"].step == 1
    b.add("E", Result("R5", 1, NO_GAS, ("tg",)))  # the result itself, with its readings
    assert b.results["E"][0].readings == NO_GAS and len(b.results["E"]) == 1


def test_the_coordinator_never_shows_safe_from_a_sensor_it_knows_is_suspect():
    t = Trust()
    recs = {
        # R1 called B safe at step 3; its gas sensor failed its checks at step 2 (in E), a
        # result the robot itself may not have taken in yet.
        "B": [Inspection("R1", "safe", [], GOOD, 3.0, 1, 10.0, step=3)],
        "E": [Inspection("R1", "inconclusive", ["gas: failed"], NO_GAS, 2.0, 1, 9.0, step=2,
                         untrusted=["tg"]),
              Inspection("R2", "unsafe", ["methane CH4 2 % >= 1.5 % (unsafe)"], GOOD, 5.0, 2,
                         12.0, step=4, recheck=True)],
    }
    for room, rs in recs.items():
        for rec in rs:
            t.add(room, result_of(rec))
    b = room_view(t, "B", recs["B"])
    assert b["verdict"] == "inconclusive" and "R1's gas sensor is suspect" in b["reasons"][-1]
    assert b["inspections"][0]["untrusted"] == ["tg"]
    e = room_view(t, "E", recs["E"])
    assert e["verdict"] == "unsafe" and e["reinspected"]
    assert [i["counts"] for i in e["inspections"]] == [False, True]
    assert duplicates(t, ["B", "E"], recs) == []
    assert suspect_entry(t, "R1") == {"tg": {"room": "E", "step": 2,
                                             "why": "its gas sensor failed its checks in E"}}


# -- disputes: two robots' results for one room that cannot both be right (issue 17) --------

LOW = {"rc_mm": 2.0, "ch4": 0.12, "o2": 20.9}  # what a stolen identity or a bad head says


def test_two_results_that_disagree_are_a_dispute_that_a_third_robot_decides():
    t = Trust()
    t.add("E", Result("R1", 1, LOW))
    t.add("E", Result("R2", 2, GOOD))  # not a re-inspection: R2 was planned there too
    assert t.suspect == {} and t.disputants("E") == ("R1", "R2")
    assert t.pending() == ["E"] and not t.reinspected("E")
    assert "R1 read methane CH4 0.12 %, R2 2 %" in t.disputes["E"].why
    assert [r.robot for r in t.counting("E")] == ["R1", "R2"]  # both kept
    assert t.export()[3] == {"E": ["R1", "R2"]}
    # The third robot's re-inspection decides; the disputant it disagrees with is suspect.
    t.add("E", Result("R3", 4, {"rc_mm": 2.1, "ch4": 2.05, "o2": 20.9}, recheck=True))
    assert t.reinspected("E") and t.pending() == [] and t.disputants("E") == ()
    assert t.disputes["E"].decider == "R3" and [r.robot for r in t.counting("E")] == ["R3"]
    assert set(t.suspect) == {"R1"} and t.suspect["R1"]["tg"].step == 1
    assert "R3's re-inspection" in t.suspect["R1"]["tg"].why
    assert t.export()[3] == {}


def test_a_dispute_needs_readings_both_trusted_and_apart_beyond_tolerance():
    near = Trust()
    near.add("E", Result("R1", 1, {"rc_mm": 2.0, "ch4": 0.12, "o2": 20.9}))
    near.add("E", Result("R2", 2, {"rc_mm": 2.2, "ch4": 0.15, "o2": 20.9}))
    assert not near.disputes and near.pending() == [] and near.suspect == {}
    doubt = Trust()  # R2's gas sensor failed its checks: its readings decide nothing
    doubt.add("E", Result("R1", 1, LOW))
    doubt.add("E", Result("R2", 2, GOOD, ("tg",)))
    assert not doubt.disputes and "R1" not in doubt.suspect


def test_a_re_inspection_that_disagrees_keeps_the_rule_the_first_robot_is_suspect():
    t = Trust()
    t.add("E", Result("R1", 1, LOW))
    t.add("E", Result("R2", 2, GOOD, recheck=True))
    assert not t.disputes and set(t.suspect) == {"R1"}
    assert [r.robot for r in t.counting("E")] == ["R2"]


def test_a_disputant_never_decides_and_commits_carry_the_dispute():
    t = Trust()
    t.add("E", Result("R1", 1, LOW))
    t.add("E", Result("R2", 2, GOOD))
    t.add("E", Result("R2", 5, GOOD, recheck=True))  # a repeat of R2's result: ignored
    assert t.disputants("E") == ("R1", "R2") and t.pending() == ["E"]
    u = Trust()  # a robot that heard neither result learns the dispute from a commit
    u.merge(*t.export(), by="R2")
    assert u.pending() == ["E"] and u.disputants("E") == ("R1", "R2") and u.suspect == {}
    assert u.disputed() == {"E": ("R1", "R2")}


def test_third_robots_keeps_disputants_off_their_rooms():
    assert third_robots({"R1", "R2", "R3"}, {"E": ["R1", "R2"]}) == ({"R3"}, {"E"})
    # Nobody else lives: everyone plans, the disputed room is planned for no one.
    assert third_robots({"R1", "R2"}, {"E": ["R1", "R2"]}) == ({"R1", "R2"}, set())
    assert third_robots({"R1", "R2"}, {}) == ({"R1", "R2"}, set())


def _view(recs: list[Inspection]) -> tuple[Trust, dict]:
    t = Trust()
    for rec in recs:
        t.add("E", result_of(rec))
    return t, room_view(t, "E", recs)


SAFE_LOW = Inspection("R1", "safe", [], LOW, 2.0, 1, 9.0, step=1)
UNSAFE_E = Inspection("R2", "unsafe", ["methane CH4 2 % >= 1.5 % (unsafe)"], GOOD, 3.0, 2,
                      12.0, step=2)


def test_a_disputed_room_stands_at_the_worse_verdict_and_is_never_cleared_until_decided():
    for recs in ([SAFE_LOW, UNSAFE_E], [UNSAFE_E, SAFE_LOW]):  # whichever came first
        t, e = _view(recs)
        assert e["verdict"] == "unsafe" and e["readings"] == GOOD
        assert sorted(e["disputed"]["by"]) == ["R1", "R2"] and e["disputed"]["decided_by"] is None
        assert all(i["counts"] for i in e["inspections"]) and t.suspect == {}
        assert decide({"E": e}, {}).decision == DO_NOT_ENTER
    # "safe" against a warning whose readings cannot both be right: not cleared (inconclusive).
    warn = Inspection("R2", "warning", ["methane CH4 1.2 % >= 1 % (warning)"],
                      {"rc_mm": 2.0, "ch4": 1.2, "o2": 20.9}, 3.0, 2, 12.0, step=2)
    _, e = _view([SAFE_LOW, warn])
    assert e["verdict"] == "inconclusive" and "disputed by R1 and R2" in e["reasons"][-1]
    entry = decide({"E": e}, {})
    assert entry.decision == NOT_CLEARED and "disputed by R1 and R2" in entry.inconclusive["E"][-1]
    # The third robot decides: its verdict stands, R1 (which disagreed with it) is suspect.
    third = Inspection("R3", "unsafe", ["methane CH4 2 % >= 1.5 % (unsafe)"], GOOD, 4.0, 2,
                       14.0, step=3, recheck=True)
    t, e = _view([SAFE_LOW, UNSAFE_E, third])
    assert e["verdict"] == "unsafe" and e["disputed"]["decided_by"] == "R3" and e["reinspected"]
    assert [i["counts"] for i in e["inspections"]] == [False, False, True]
    assert set(t.suspect) == {"R1"}


def test_a_re_inspection_heard_first_makes_the_original_that_disagrees_suspect_not_itself():
    t = Trust()
    t.add("E", Result("R3", 4, GOOD, recheck=True))
    t.add("E", Result("R1", 1, LOW))
    assert set(t.suspect) == {"R1"} and "R3's re-inspection" in t.suspect["R1"]["tg"].why
    assert not t.disputes and [r.robot for r in t.counting("E")] == ["R3"]


def test_would_dispute_says_whether_a_result_not_taken_in_yet_makes_a_dispute():
    t = Trust()
    assert not t.would_dispute("E", Result("R2", 2, GOOD))  # nothing to dispute
    t.add("E", Result("R1", 1, LOW))
    assert t.would_dispute("E", Result("R2", 2, GOOD))
    assert not t.would_dispute("E", Result("R2", 2, LOW))  # agrees
    assert not t.would_dispute("E", Result("R2", 2, GOOD, recheck=True))  # decides instead
    assert not t.would_dispute("E", Result("R1", 2, GOOD))  # R1's own again
    assert t.disputes == {} and t.suspect == {}  # asking changes nothing
