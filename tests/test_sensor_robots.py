"""Sensors carried by robots with real processes over Zenoh (issue 14 section 2's check): the
robot that inspects E carries a gas sensor reading a tenth of the truth; the sensors process
knows it from who asks. The protocol's twins, over many seeds, are in tests/test_sim_sensors.py;
this one shows the same on real processes, real queries and the real store."""

from __future__ import annotations

import json

import pytest
from conftest import REPO

from deploy.render import headline
from deploy.render_sensors import sensor_lines

pytestmark = pytest.mark.processes

METHANE_IN_E = REPO / "docs" / "examples" / "2ee-methane-in-E.json"


def test_a_robot_whose_gas_sensor_reads_low_is_suspect_and_e_is_re_inspected_unsafe(qlacs):
    # With 5 robots on 2EE, R5's one room is E (the plan is the seed's: as in the simulator).
    run = qlacs.run("--mine", str(METHANE_IN_E), "--robots", "5", "--time-scale", "0",
                    "--fault", "robot-sensor:R5:tg:low:factor=0.1")
    r = run.report
    assert r is not None, run.stderr
    assert run.code == 4, run.stderr  # do-not-enter: E, from the re-inspection
    assert r["entry"]["decision"] == "do-not-enter" and list(r["entry"]["unsafe"]) == ["E"]
    e = r["rooms"]["E"]
    assert len(e["inspections"]) == 2, (e, r["robots"], r["failures"])
    first, second = e["inspections"]
    assert first["robot"] == "R5" and first["untrusted"] == ["tg"] and not first["counts"]
    assert second["robot"] != "R5" and second["recheck"] and second["counts"]
    assert e["verdict"] == "unsafe" and e["reinspected"] and r["unsafe"] == ["E"]
    assert r["duplicates"] == [] and r["missed"] == []
    robots = {x["id"]: x for x in r["robots"]}
    assert list(robots["R5"]["sensor_suspect"]) == ["tg"]
    assert [x for x in robots if robots[x]["sensor_suspect"]] == ["R5"]
    since = robots["R5"]["sensor_suspect"]["tg"]["step"]
    for room, info in r["rooms"].items():
        for i in info["inspections"]:
            if i["robot"] == "R5" and i["step"] >= since:
                assert not i["counts"] or info["verdict"] != "safe", room
    # The store kept both inspections: replay rebuilds the same rooms and suspects.
    replayed = qlacs.call("replay", str(run.run_dir), "--json")
    assert replayed.returncode == 0, replayed.stderr
    again = json.loads(replayed.stdout)
    assert again["rooms"]["E"]["inspections"] == e["inspections"]
    assert {x["id"]: x["sensor_suspect"] for x in again["robots"]} == {
        x: robots[x]["sensor_suspect"] for x in robots}
    # What the summary says.
    lines = sensor_lines(r)
    assert any(x.startswith("R5 sensor_suspect for tg: its gas sensor failed its checks in E")
               for x in lines)
    assert any(x.startswith(f"E re-inspected by {second['robot']}") for x in lines)
    assert "exactly once" not in headline(r).plain
