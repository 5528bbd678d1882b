"""Sensors carried by robots (issue 14 section 2), in the simulator: a robot whose own gas
sensor reads low is caught by its bump test, becomes sensor_suspect, clears no more rooms, and
its room is re-inspected once by a healthy robot, whose result decides. The process twin is in
tests/test_sensor_robots.py."""

from __future__ import annotations

import pytest
from conftest import REPO

from deploy.sim import invariants
from deploy.sim.mission import SimSpec, simulate
from deploy.sim.schedule import parse
from qlacs_kernel.entry import entry_of, exit_code
from qlacs_kernel.mine_io import load_mine

METHANE_IN_E = load_mine(str(REPO / "docs" / "examples" / "2ee-methane-in-E.json"))


def simulated(robots: int, *faults: str, seed: int = 1, time_scale: float = 0.0) -> dict:
    spec = SimSpec(mine=METHANE_IN_E, robots=robots, time_scale=time_scale)
    out = simulate(spec, [parse(f) for f in faults], seed=seed)
    assert out.report is not None and out.ended, out.codes
    assert invariants.check(out, METHANE_IN_E, spec.seed) == []
    codes = dict(out.codes)
    assert codes.pop("coordinator") == exit_code(entry_of(out.report)), out.codes
    assert set(codes.values()) == {0}, out.codes
    return out.report


def robot(report: dict, rid: str) -> dict:
    return next(x for x in report["robots"] if x["id"] == rid)


def inspector_of_e(robots: int) -> str:
    (rid,) = simulated(robots)["rooms"]["E"]["inspected_by"]
    return rid


def no_safe_from(report: dict, rid: str, kind_step: int) -> None:
    """No room is reported safe on `rid`'s readings taken after it became suspect."""
    for room, info in report["rooms"].items():
        for i in info["inspections"]:
            if i["robot"] == rid and i["step"] >= kind_step:
                assert i["verdict"] != "safe" and not i["counts"] or info["verdict"] != "safe", \
                    (room, info)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_robot_that_inspects_e_reads_gas_low_e_is_re_inspected_and_stands_unsafe(seed):
    # With 5 robots on 2EE one robot's only room is E (the plan is the seed's, the same here).
    rid = inspector_of_e(5)
    r = simulated(5, f"robot-sensor:{rid}:tg:low:factor=0.1", seed=seed)
    e = r["rooms"]["E"]
    first, second = e["inspections"]
    assert first["robot"] == rid and first["untrusted"] == ["tg"] and not first["counts"]
    assert first["verdict"] == "inconclusive" and first["readings"]["ch4"] is None
    assert any("failed its reference check" in why for why in first["reasons"])
    assert second["robot"] != rid and second["recheck"] and second["counts"]
    assert e["verdict"] == "unsafe" and e["reinspected"] and e["readings"]["ch4"] > 1.5
    assert e["inspected_by"] == [rid, second["robot"]]
    assert r["duplicates"] == [] and r["missed"] == [] and r["unsafe"] == ["E"]
    assert r["entry"]["decision"] == "do-not-enter" and list(r["entry"]["unsafe"]) == ["E"]
    suspect = robot(r, rid)["sensor_suspect"]
    assert list(suspect) == ["tg"] and suspect["tg"]["room"] == "E"
    assert all(not robot(r, x["id"])["sensor_suspect"] for x in r["robots"] if x["id"] != rid)
    no_safe_from(r, rid, suspect["tg"]["step"])


def test_a_suspect_robot_clears_no_more_rooms_its_work_goes_to_the_healthy_ones():
    # R1 (3 robots) enters by F and goes on to E: its bump test fails in F.
    r = simulated(3, "robot-sensor:R1:tg:low:factor=0.1", time_scale=0.1)
    r1 = robot(r, "R1")
    assert r1["inspected"] == ["F"] and r1["sensor_suspect"]["tg"]["room"] == "F"
    assert r["rooms"]["F"]["reinspected"] and r["rooms"]["F"]["verdict"] == "safe"
    assert r["rooms"]["E"]["inspected_by"] != ["R1"] and r["rooms"]["E"]["verdict"] == "unsafe"
    assert r["missed"] == [] and r["duplicates"] == []
    assert r["plan_epochs"] == 2  # the round that gave R1's rooms to the healthy robots
    no_safe_from(r, "R1", 0)


def test_a_room_form_fault_makes_each_robot_that_reads_there_suspect_and_the_second_stands():
    # Decided (docs/decisions.md): the robot cannot tell its sensor from the room; a failed
    # bump test makes it suspect whatever the cause. The re-inspection fails too and stands.
    r = simulated(3, "sensor:E:tg:low:factor=0.1")
    e = r["rooms"]["E"]
    assert len(e["inspections"]) == 2 and e["reinspected"] and e["verdict"] == "inconclusive"
    assert all(robot(r, i["robot"])["sensor_suspect"] for i in e["inspections"])
    assert r["duplicates"] == [] and r["missed"] == []


def test_with_every_gas_sensor_failing_every_room_is_still_inspected_and_none_is_safe():
    r = simulated(3, "sensor:*:tg:nan")
    assert r["missed"] == [] and r["duplicates"] == []
    assert {info["verdict"] for info in r["rooms"].values()} == {"inconclusive"}
    assert r["entry"]["decision"] == "not-cleared"
    assert all(x["sensor_suspect"] for x in r["robots"])


def test_a_low_factor_near_one_passes_the_bump_test_and_the_margins_hold_the_truth():
    rid = inspector_of_e(5)
    r = simulated(5, f"robot-sensor:{rid}:tg:low:factor=0.97")
    assert r["rooms"]["E"]["verdict"] == "unsafe" and not r["rooms"]["E"]["reinspected"]
    assert not robot(r, rid)["sensor_suspect"]


def test_silence_is_ambiguous_the_room_is_inconclusive_and_nobody_is_suspect():
    rid = inspector_of_e(5)
    r = simulated(5, f"robot-sensor:{rid}:tg:dropout")
    e = r["rooms"]["E"]
    assert e["verdict"] == "inconclusive" and not e["reinspected"]
    assert not robot(r, rid)["sensor_suspect"]
