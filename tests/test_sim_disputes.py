"""Disputed rooms (issue 17), in the simulator: two robots' results for one room that cannot
both be right are both kept, the worse verdict stands until a third robot re-inspects the
room, and the robot whose reading disagrees with that re-inspection is suspect after.

The liar is a gas sensor with a leaking sample line (`leak`: it reads a tenth of the mine's
methane, and passes every check). E (2 % methane) is R5's only room; R5 is frozen, or cut off
with R3, just after it read E, before anyone heard its result: the others re-plan E, another
robot reads it, and R5's result comes late. Only the coordinator takes it (robots refuse
a result sent after they saw its robot die); its acks tell the robots the room is disputed."""

from __future__ import annotations

import numpy as np
import pytest
from test_sim_sensors import inspector_of_e, robot, simulated

from coordinator.mission import Inspection
from coordinator.verdicts import result_of, room_view
from deploy.render import headline
from deploy.render_sensors import inspectors, sensor_lines
from deploy.sim import invariants
from qlacs_kernel.sensor_faults import parse_sensor_fault
from qlacs_kernel.trust import Trust
from sensor_sim.corruption import FaultBox
from sensor_sim.truth import Output

LEAK = "robot-sensor:{liar}:tg:leak:factor=0.1"
LATE = {
    "frozen": ("drop:{late}:at=0,for=5.5", "pause:{late}:at=1.05,for=3"),
    "cut off": ("cut:{late}+R3:at=0.5,for=4",),
}


@pytest.mark.parametrize("how, liar", [("frozen", "late"), ("cut off", "late"),
                                       ("frozen", "R1"), ("cut off", "R4")])
def test_a_late_result_that_disagrees_is_kept_the_worse_stands_and_a_third_robot_decides(
        how, liar):
    """The late result is the liar's (the old rule made the honest first robot suspect), or
    the honest one's, after the robot that took E over (R1, or R4 after the cut) read it
    through a leak. (A cut-off robot's late result comes on its own key before its token is
    back: the coordinator keeps it because it disputes what it holds; settled unheard, the
    leaky "safe" stood alone and the entry was clear.)"""
    late = inspector_of_e(5)
    liar = late if liar == "late" else liar
    faults = (f.format(liar=liar, late=late) for f in (LEAK, *LATE[how]))
    r = simulated(5, *faults, time_scale=1.0)
    e = r["rooms"]["E"]
    first, second, third = e["inspections"]
    assert second["robot"] == late and not first["recheck"] and not second["recheck"]
    lie, truth = (second, first) if liar == late else (first, second)
    assert lie["robot"] == liar and lie["verdict"] == "safe" and lie["readings"]["ch4"] < 0.5
    assert truth["verdict"] == "unsafe"
    assert third["recheck"] and third["robot"] not in (first["robot"], late)
    assert [i["counts"] for i in e["inspections"]] == [False, False, True]
    assert e["disputed"]["by"] == [first["robot"], late]
    assert e["disputed"]["decided_by"] == third["robot"] and e["reinspected"]
    assert e["verdict"] == "unsafe" and r["entry_decision"] == "do-not-enter"
    # The worse verdict stood from the dispute until the third robot's result.
    # (The report's inspections, taken in the order they came, as the coordinator took them.)
    t, recs, seen = Trust(), [], []
    for i in e["inspections"]:
        recs.append(_inspection(i))
        t.add("E", result_of(recs[-1]))
        view = room_view(t, "E", recs)
        seen.append((view["verdict"], view["disputed"] and view["disputed"]["decided_by"]))
    assert seen[1:] == [("unsafe", None), ("unsafe", third["robot"])]
    # The liar disagreed with the re-inspection: suspect. The honest robot is not.
    assert "re-inspection" in robot(r, liar)["sensor_suspect"]["tg"]["why"]
    assert not robot(r, truth["robot"])["sensor_suspect"]
    assert not robot(r, third["robot"])["sensor_suspect"]
    lines = "\n".join(sensor_lines(r))
    assert f"E disputed by {first['robot']} and {late}" in lines
    assert f"{third['robot']}'s re-inspection decides (unsafe)" in lines
    assert "(E re-inspected; E disputed)" in headline(r).plain


def _inspection(i: dict) -> Inspection:
    return Inspection(i["robot"], i["verdict"], i["reasons"], i["readings"], i["cost"], 1,
                      i["at"], i.get("t"), i["step"], list(i["untrusted"]), i["recheck"])


def test_a_leak_dilutes_the_samples_with_fresh_air_and_leaves_the_bump_test_true():
    box = FaultBox(np.random.default_rng(1))
    box.add(parse_sensor_fault("robot-sensor:R5:tg:leak:factor=0.1"))
    healthy = Output({"ch4": [2.0, 2.02], "o2": [19.0, 19.1]}, {"ch4": 2.5, "o2": 18.0})
    out = box.apply("E", "tg", healthy, robot="R5").output
    assert out is not None and out.reference == healthy.reference
    assert out.samples["ch4"] == pytest.approx([0.2, 0.202])
    assert out.samples["o2"] == pytest.approx([0.1 * 19.0 + 0.9 * 20.9, 0.1 * 19.1 + 0.9 * 20.9])
    assert box.apply("E", "tg", healthy, robot="R4").output == healthy  # R5's sensor only


def test_the_simulators_invariant_catches_a_disputant_deciding_or_an_undecided_safe():
    def report(verdict: str, decided_by: str | None) -> dict:
        room = {"verdict": verdict, "readings": {}, "inspections": [], "reinspected": False,
                "disputed": {"by": ["R1", "R2"], "why": "", "decided_by": decided_by}}
        return {"robots": [], "rooms": {"E": room}}

    class Out:
        faults: list = []

    def found(r: dict) -> list[str]:
        return [v.invariant for v in invariants._trust(r, Out())]

    assert found(report("unsafe", None)) == found(report("safe", "R3")) == []
    assert found(report("inconclusive", None)) == []
    assert found(report("safe", None)) == found(report("warning", None)) == ["disputes"]
    assert found(report("unsafe", "R2")) == ["disputes"]


def test_the_live_view_says_a_room_is_disputed_until_the_third_robot_decides():
    waiting = {"disputed": {"by": ["R4", "R5"], "why": "", "decided_by": None}}
    decided = {"disputed": {"by": ["R4", "R5"], "why": "", "decided_by": "R2"}}
    assert inspectors(waiting, ["R4", "R5"]) == "R4,R5 (disputed)"
    assert inspectors(decided, ["R4", "R5", "R2"]) == "R4,R5,R2"
    assert inspectors({}, ["R1"]) == "R1"  # a report from before disputes
