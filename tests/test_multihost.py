"""A mission over several hosts: network namespaces on one bridge (see `netns.py`), each
process started the way the README's "Each process on its own" section says."""

from __future__ import annotations

import json
import os
import signal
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
    # The sensors and the rendezvous serve until stopped; a SIGTERM stops them cleanly.
    for proc in (sensors, h.procs[0]):
        assert proc.poll() is None
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(timeout=10) == 0

