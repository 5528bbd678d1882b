"""The coordinator's bookkeeping, without a bus: results only grow, duplicates are counted, a
dead robot is never revived, the report says what happened."""

from __future__ import annotations

from coordinator.mission import Mission
from coordinator.routes import make_plan
from qlacs_kernel import protocol as p
from qlacs_kernel.mine_io import load_mine

MINE = load_mine("2ee")


def _mission() -> Mission:
    m = Mission("m1", MINE, expected=2, planner="minmax", seed=1)
    for rid, room in (("R1", "F"), ("R2", "C")):
        m.on_state(p.RobotState(robot=rid, pid=10, entrance=room, status="waiting", epoch=0,
                                room=room, step=0, cost=0.0, inspected=[], ignored=[], q={}))
    m.plan = make_plan(MINE, {"R1": "F", "R2": "C"})
    m.phase = "running"
    return m


def _inspected(rid: str, room: str, verdict: str = "safe") -> p.RoomInspected:
    return p.RoomInspected(robot=rid, room=room, epoch=1, step=0, cost=1.0, verdict=verdict,
                           reasons=[], readings={"ch4": 0.1}, q=50.0)


def test_resent_result_is_stored_once_and_duplicates_counted():
    m = _mission()
    assert m.on_inspected(_inspected("R1", "E"))
    assert not m.on_inspected(_inspected("R1", "E"))  # a re-send
    assert m.on_inspected(_inspected("R2", "E", "unsafe"))  # a second robot: a duplicate
    assert m.duplicates() == ["E"]
    room = m.room_view("E")
    assert room["inspected_by"] == ["R1", "R2"] and room["verdict"] == "unsafe"  # worst wins
    assert m.stored_rooms("R1") == ["E"]


def test_dead_robot_stays_dead_and_mission_ends_incomplete():
    m = _mission()
    for room in "FGEDAB":
        m.on_inspected(_inspected("R1", room))
    assert m.on_lost("R2")
    assert not m.on_lost("R2")
    m.on_state(p.RobotState(robot="R2", pid=10, entrance="C", status="moving", epoch=1,
                            room="B", step=2, cost=1.0, inspected=["C"], ignored=[], q={}))
    assert m.robots["R2"].status == "dead"  # a late state does not revive it
    assert not m.finished()
    m.on_shutdown(p.RobotShutdown(robot="R1", pid=10, entrance="F", exit="F",
                                  path=["F", "G", "E", "F", "H"], inspected=list("FGEDAB"),
                                  ignored=[], cost=5.0, q_values={}, rss_bytes=1,
                                  learning_bytes=1))
    assert m.finished() and not m.complete()
    report = m.report({"malformed": 2})
    assert report["complete"] is False and report["missed"] == ["C"]
    assert [r["status"] for r in report["robots"]] == ["shutdown", "dead"]
    assert report["robots"][1]["died_at"] is not None
    assert report["makespan"] == 5.0 and report["rejected_messages"]["by_kind"] == {"malformed": 2}


def test_inspected_sets_only_grow():
    m = _mission()
    state = {"robot": "R1", "pid": 10, "entrance": "F", "status": "moving", "epoch": 1,
             "room": "G", "step": 2, "cost": 1.0, "ignored": [], "q": {}}
    m.on_state(p.RobotState(**state, inspected=["F", "G"]))
    m.on_state(p.RobotState(**state, inspected=["F"]))  # an older state arriving late
    assert m.robots["R1"].inspected == ["F", "G"]



def test_a_robot_that_shut_down_is_never_a_failure():
    """Survivors that took its token's withdrawal for a death commit a re-plan naming it: it
    shut down, so it is neither dead nor a failure in the report (a fault-free 12-robot run
    ended "R7 lost ... lower bound 47 before the failures")."""
    m = _mission()
    commit = p.ReplanCommit(robot="R2", base_epoch=1, step=1, room="B", cost=1.0,
                            dead=["R1"], detected={"R1": 5.0}, inspected=[])
    m.on_commit(commit)  # before its shutdown is in
    m.on_shutdown(p.RobotShutdown(robot="R1", pid=10, entrance="F", exit="F",
                                  path=["F", "H"], inspected=["F"], ignored=[], cost=1.0,
                                  q_values={}, rss_bytes=1, learning_bytes=1))
    m.on_commit(commit)  # and after
    assert m.failure_entries() == []
    report = m.report({})
    assert report["failures"] == [] and report["robots"][0]["status"] == "shutdown"


def test_a_robot_is_where_its_newest_word_puts_it_decision_or_state_whichever_came_first():
    """States and decisions are separate subscriptions: a robot killed just after a decision
    sends no state saying so (CI: the report put a robot killed after inspecting B at C)."""
    m = _mission()
    m.on_inspected(p.RoomInspected(robot="R2", room="B", epoch=1, step=1, cost=1.0,
                                   verdict="safe", reasons=[], readings={}, q=50.0))
    m.on_state(p.RobotState(robot="R2", pid=10, entrance="C", status="moving", epoch=1,
                            room="C", step=1, cost=0.0, inspected=["C"], ignored=[],
                            q={"C": {"inspect": 50.0}}))  # older, arriving later
    v = m.robots["R2"]
    assert (v.room, v.step, v.cost) == ("B", 2, 1.0)
    assert v.q_values == {"B": {"inspect": 50.0}}  # the older state's table did not replace it
    m.on_state(p.RobotState(robot="R2", pid=10, entrance="C", status="moving", epoch=1,
                            room="A", step=2, cost=2.0, inspected=["C", "B"], ignored=[],
                            q={"C": {"inspect": 50.0}, "B": {"inspect": 50.0}}))
    assert (v.room, v.step, v.q_values["C"]) == ("A", 2, {"inspect": 50.0})  # newer: taken
    m.on_ignored(p.RoomIgnored(robot="R2", room="B", epoch=1, step=1, cost=1.0, q=100.0))
    assert (v.room, v.step) == ("A", 2)  # a late decision does not move it back
