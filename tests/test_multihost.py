"""A mission over several hosts: network namespaces on one bridge (see `netns.py`), each
process started the way the README's "Each process on its own" section says."""

from __future__ import annotations

import json
import os
import signal
import time
import uuid

import pytest
from conftest import wait_for
from netns import Hosts, available

pytestmark = pytest.mark.processes

_WHY = available()


@pytest.fixture
def hosts(tmp_path):
    if _WHY is not None:
        pytest.skip(_WHY)
    made: list[Hosts] = []

    def make(names: list[str]) -> Hosts:
        h = Hosts(names, tmp_path)
        made.append(h)
        return h

    yield make
    for h in made:
        left = h.close()
        assert not h.running()
        assert not left, f"processes left running in the namespaces: {left}"


def _mission(h: Hosts, tmp_path, robots: dict[str, str], time_scale: float = 0.1,
             lease_ms: int = 1000):
    """Rendezvous on `rdv`, coordinator and sensors on `surface`, robot id -> host."""
    mission = f"t-{uuid.uuid4().hex[:10]}"
    rdv = h.endpoint("rdv", 7447)
    common = ["--connect", rdv, "--mission", mission, "--lease-ms", str(lease_ms)]
    h.start("rdv", "router", "-m", "deploy", "router", "--listen", rdv)
    wait_for(lambda: "router ready on" in (tmp_path / "router.log").read_text(), 20,
             "the rendezvous")
    report = tmp_path / "report.json"
    coordinator = h.start("surface", "coordinator", "-m", "coordinator", *common,
                          "--listen", h.endpoint("surface"), "--mine", "2ee",
                          "--robots", str(len(robots)), "--report", str(report))
    sensors = h.start("surface", "sensors", "-m", "sensor_sim", *common,
                      "--listen", h.endpoint("surface"), "--mine", "2ee")
    agents = {rid: h.start(host, rid, "-m", "robot_agent", *common, "--id", rid,
                           "--listen", h.endpoint(host), "--time-scale", str(time_scale))
              for rid, host in robots.items()}
    return coordinator, sensors, agents, report


def test_a_mission_across_four_hosts_completes(hosts, tmp_path):
    h = hosts(["rdv", "surface", "a", "b"])
    coordinator, sensors, agents, report = _mission(
        h, tmp_path, {"R1": "a", "R2": "a", "R3": "b"})
    assert coordinator.wait(timeout=120) == 0, (tmp_path / "coordinator.log").read_text()
    for rid, proc in agents.items():
        assert proc.wait(timeout=30) == 0, (tmp_path / f"{rid}.log").read_text()
    r = json.loads(report.read_text())
    assert r["complete"] and r["duplicates"] == [] and r["missed"] == []
    assert all(len(v["inspected_by"]) == 1 for v in r["rooms"].values())
    assert {x["id"]: x["status"] for x in r["robots"]} == dict.fromkeys(agents, "shutdown")
    # The sensors end with the mission (the coordinator's report); the rendezvous serves
    # until stopped, and a SIGTERM stops it cleanly.
    assert sensors.wait(timeout=10) == 0, (tmp_path / "sensors.log").read_text()
    rendezvous = h.procs[0]
    assert rendezvous.poll() is None
    os.killpg(rendezvous.pid, signal.SIGTERM)
    assert rendezvous.wait(timeout=10) == 0



def _clock(t: float) -> float:
    """Seconds since local midnight, as the processes' log lines stamp them."""
    lt = time.localtime(t)
    return lt.tm_hour * 3600 + lt.tm_min * 60 + lt.tm_sec + t % 1


def _when(line: str) -> float:
    hms, ms = line.split()[0].split(".")
    h, m, sec = map(int, hms.split(":"))
    return h * 3600 + m * 60 + sec + int(ms) / 1000


def _lines(path, text: str) -> list[str]:
    return [line for line in path.read_text().splitlines() if text in line]


def test_a_cut_robot_host_is_replanned_and_on_healing_does_no_duplicate_work(hosts, tmp_path):
    """R2 alone on host `b`: its link is cut after its second inspection. The others notice
    within the lease and take over its rooms; when the link heals, R2 finds its work was
    reassigned and is recalled, having decided nothing while cut off."""
    h = hosts(["rdv", "surface", "a", "b"])
    coordinator, sensors, agents, report = _mission(
        h, tmp_path, {"R1": "a", "R2": "b", "R3": "a"}, time_scale=1.0)
    coord_log = tmp_path / "coordinator.log"
    wait_for(lambda: len(_lines(coord_log, "R2 inspected")) >= 2, 60, "R2's second result")
    h.cut("b")
    cut_at = _clock(time.time())
    wait_for(lambda: _lines(tmp_path / "R1.log", "R2 lost"), 10, "the survivors to notice")
    wait_for(lambda: _lines(tmp_path / "R1.log", "plan epoch 2"), 20, "the survivors' re-plan")
    wait_for(lambda: _lines(tmp_path / "R2.log", "cut off"), 20, "R2 to find itself cut off")
    h.heal("b")
    assert coordinator.wait(timeout=120) == 0, coord_log.read_text()
    for rid, proc in agents.items():
        assert proc.wait(timeout=60) == 0, (tmp_path / f"{rid}.log").read_text()
    assert sensors.wait(timeout=10) == 0  # they end with the mission's report
    os.killpg(h.procs[0].pid, signal.SIGTERM)
    assert h.procs[0].wait(timeout=10) == 0
    r = json.loads(report.read_text())
    # The survivors, who re-plan, notice within the lease (1 s; a little for the log line).
    for rid in ("R1", "R3"):
        noticed = _when(_lines(tmp_path / f"{rid}.log", "R2 lost")[0]) - cut_at
        assert noticed < 1.5, (rid, noticed)
    assert r["complete"] and r["duplicates"] == [] and r["missed"] == [], r
    assert all(len(v["inspected_by"]) == 1 for v in r["rooms"].values()), r["rooms"]
    assert all(v["verdict"] != "inconclusive" for v in r["rooms"].values()), r["rooms"]
    robots = {x["id"]: x for x in r["robots"]}
    assert robots["R2"]["recalled"], robots["R2"]
    assert r["plan_epochs"] >= 2
    # What R2 had inspected before the cut stays its own; its other rooms went to the others.
    taken = {room for room, v in r["rooms"].items() if v["inspected_by"] != ["R2"]}
    assert taken and set(robots["R2"]["inspected"]).isdisjoint(taken)
