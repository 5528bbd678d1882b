"""Alive but stuck is overdue (issue 15, RACER's issue #53: liveliness is not progress): a
robot whose loop hangs while its session keeps its token up (`hang:R2`) is counted dead past
its due time, by the coordinator and the survivors alike, its rooms are re-planned, and the
mission ends long before its timeout. Before, such a robot held the mission to its timeout."""

from __future__ import annotations

from deploy.sim import invariants, schedule
from deploy.sim.mission import WALL0, SimSpec, simulate
from qlacs_kernel import defaults
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.mine_gen import generate_mine
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.overdue import due_at

MINE = load_mine("2ee")


def _run(fault: str, mine=MINE, **kw):
    out = simulate(SimSpec(mine=mine, robots=3, **kw), [schedule.parse(fault)], seed=1,
                   keep_log=True)
    assert invariants.check(out, mine, 1) == []
    return out


def test_a_robot_hung_in_the_middle_of_its_walk_is_re_planned_once_overdue():
    out = _run("hang:R2:at=0.2")
    r = out.report
    assert r["complete"] and not r["missed"] and r["entry_decision"] == "clear"
    assert {x["id"]: x["status"] for x in r["robots"]}["R2"] == "dead"
    (failure,) = [f for f in r["failures"] if f["robot"] == "R2"]
    due = WALL0 + due_at(out.plan_t, out.adopted[1]["R1"]["R2"], 1, defaults.TIME_SCALE)
    assert due - 1e-6 <= failure["detected_at"] < due + 5.0  # not before it is overdue
    assert failure["replan_epoch"] >= 2 and failure["taken_over"]  # its rooms re-planned
    assert out.end_s < 120.0 < defaults.MISSION_TIMEOUT_S
    logs = [(node, text) for _, node, _, text in out.logs]
    assert any(node == "coordinator" and "R2 overdue: alive but stuck" in text
               for node, text in logs)
    assert any(node in ("R1", "R3") and "R2 overdue: alive but stuck" in text
               for node, text in logs)  # the survivors apply the same rule


def test_a_robot_hung_on_its_way_out_does_not_hold_the_mission():
    """R1 hangs after its last room, before its shutdown: nothing is left to re-plan, and
    the mission ends once it is overdue (it sends nothing, not even its state)."""
    out = _run("hang:R1:at=0.3")
    assert out.report["complete"] and out.end_s < 120.0


def test_a_hang_shorter_than_the_due_time_is_no_death():
    out = _run("hang:R2:at=0.2,for=20")
    assert {x["status"] for x in out.report["robots"]} == {"shutdown"}


def test_under_visibility_a_hung_robot_in_contact_is_overdue_too():
    tunnel = generate_mine(kind="tunnel", rooms=30, exits=1, seed=3)
    out = _run("hang:R2:at=3", mine=tunnel, comms=parse_comms("visibility:max=5"),
               time_scale=1.0)
    r = out.report
    assert r["complete"] and {x["id"]: x["status"] for x in r["robots"]}["R2"] == "dead"
    assert out.end_s < 600.0
    stuck = {node for _, node, _, text in out.logs if "R2 overdue: alive but stuck" in text}
    assert stuck == {"coordinator", "R1", "R3"}  # in base's range: its token stays up
