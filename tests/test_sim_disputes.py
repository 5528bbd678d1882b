"""Disputed rooms (issue 17), in the simulator: two robots' results for one room that cannot
both be right are both kept, the worse verdict stands until a third robot re-inspects the
room, and the robot whose reading disagrees with that re-inspection is suspect after.

The liar is R5's gas sensor with a leaking sample line (`leak`: it reads a tenth of the mine's
methane, and passes every check); E (2 % methane) is R5's only room. R5 is frozen, or cut off
with R3, just after it read E, before anyone heard its result: the others re-plan E, an honest
robot reads it unsafe, and R5's "safe" comes late. Only the coordinator takes it (robots refuse
a result sent after they saw its robot die); its acks tell the robots the room is disputed."""

from __future__ import annotations

import numpy as np
import pytest
from test_sim_sensors import inspector_of_e, robot, simulated

from coordinator.mission import Inspection
from coordinator.verdicts import result_of, room_view
from deploy.render import headline
from deploy.render_sensors import sensor_lines
from qlacs_kernel.sensor_faults import parse_sensor_fault
from qlacs_kernel.trust import Trust
from sensor_sim.corruption import FaultBox
from sensor_sim.truth import Output

LEAK = "robot-sensor:{rid}:tg:leak:factor=0.1"
LATE = {
    "frozen": ("drop:{rid}:at=0,for=5.5", "pause:{rid}:at=1.05,for=3"),
    "cut off": ("cut:{rid}+R3:at=0.5,for=4",),
}


@pytest.mark.parametrize("how", sorted(LATE))
def test_a_late_result_that_disagrees_is_kept_the_worse_stands_and_a_third_robot_decides(how):
    rid = inspector_of_e(5)
    r = simulated(5, *(f.format(rid=rid) for f in (LEAK, *LATE[how])), time_scale=1.0)
    e = r["rooms"]["E"]
    honest, late, third = e["inspections"]
    assert late["robot"] == rid and late["verdict"] == "safe" and late["readings"]["ch4"] < 0.5
    assert honest["verdict"] == "unsafe" and not honest["recheck"]
    assert third["recheck"] and third["robot"] not in (honest["robot"], rid)
    assert [i["counts"] for i in e["inspections"]] == [False, False, True]
    assert e["disputed"]["by"] == [honest["robot"], rid]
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
    assert seen == [("unsafe", None), ("unsafe", None), ("unsafe", third["robot"])]
    # R5 disagreed with the re-inspection: suspect. The honest robot is not.
    assert "re-inspection" in robot(r, rid)["sensor_suspect"]["tg"]["why"]
    assert not robot(r, honest["robot"])["sensor_suspect"]
    assert not robot(r, third["robot"])["sensor_suspect"]
    lines = sensor_lines(r)
    assert f"E disputed by {honest['robot']} and {rid}" in "\n".join(lines)
    assert f"{third['robot']}'s re-inspection decides (unsafe)" in "\n".join(lines)
    assert "(E disputed)" in headline(r).plain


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
