"""The `qlacs` command as a user meets it: plans, clear one-line errors, status, Ctrl-C."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from contextlib import contextmanager

import pytest
from conftest import processes_mentioning, wait_for

pytestmark = pytest.mark.processes  # every test here runs the real command in a subprocess

BAD_MINES = [
    ("empty.json", "", "is empty"),
    ("syntax.json", '{"edges": [["A", "H", 1],]}', "line 1"),
    ("syntax.toml", "edges = [[", "toml"),
    ("noedges.json", '{"edges": []}', "has no edges"),
    ("cost.json", '{"edges": [["A", "H", "abc"]]}', "cost must be a positive number"),
    ("negative.json", '{"edges": [["A", "H", -1]]}', "cost must be a positive number"),
    ("noexit.json", '{"edges": [["A", "B", 1]]}', "no exit"),
    ("badname.json", '{"edges": [["A*", "H", 1]]}', "names must"),
    ("twice.json", '{"edges": [["A", "H", 1], ["A", "H", 2]]}', "given twice"),
    ("unknown.json", '{"edges": [["A", "H", 1]], "exits": ["Z"]}', "unknown room 'Z'"),
    ("typo.json", '{"edgse": [["A", "H", 1]]}', "edgse"),
    ("island.json", '{"edges": [["A", "H", 1], ["B", "C", 1]]}', "not reachable"),
    ("truth.json", '{"edges": [["A", "H", 1]], "rooms": {"A": {"truth": {"ch4": "x"}}}}',
     "ch4"),
    ("digraph.dot", "digraph { 0 -> 1 }", "dot"),
    ("nobase.dot", 'graph { 1 [label="1::tile::t1"]; 1 -- 2 [label=3]; }', "base"),
    ("mine.yaml", "edges: []", "unknown format"),
]


@pytest.mark.parametrize("name, content, expected", BAD_MINES, ids=[b[0] for b in BAD_MINES])
@pytest.mark.parametrize("command", ["plan", "run"])
def test_malformed_mine_one_line_exit_2(qlacs, tmp_path, command, name, content, expected):
    path = tmp_path / name
    path.write_text(content)
    out = qlacs.call(command, "--mine", str(path))
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert str(path) in lines[0] and expected.lower() in lines[0].lower(), lines[0]
    assert "Traceback" not in out.stderr and out.stdout == ""


def test_missing_mine_file(qlacs, tmp_path):
    out = qlacs.call("plan", "--mine", str(tmp_path / "nowhere.json"))
    assert out.returncode == 2 and "no such file" in out.stderr


@pytest.mark.parametrize("args, expected", [
    (["--robots", "0"], "at least 1 robot"),
    (["--entrances", "F,Z"], "'Z' is not a room"),
    (["--entrances", "F"], "1 room(s) for 2 robot(s)"),
    (["--planner", "greedy"], "--planner 'greedy'"),
])
def test_bad_options_one_line(qlacs, args, expected):
    for command in ("plan", "run"):
        out = qlacs.call(command, *args)
        assert out.returncode == 2, out.stderr
        assert expected in out.stderr and "Traceback" not in out.stderr


def test_plan_json_fields_and_same_seed_same_plan(qlacs):
    first = json.loads(qlacs.call("plan", "--robots", "3", "--seed", "5", "--json").stdout)
    again = json.loads(qlacs.call("plan", "--robots", "3", "--seed", "5", "--json").stdout)
    for key in ("routes", "costs", "makespan", "lower_bound", "planning_time_s"):
        assert key in first
    first.pop("planning_time_s"), again.pop("planning_time_s")
    assert first == again
    assert first["makespan"] == 7 and first["lower_bound"] == 7
    assert first["entrances"] == {"R1": "F", "R2": "C", "R3": "F"}
    covered = {room for walk in first["routes"].values() for room in walk}
    assert covered == set("ABCDEFGH")


def test_plan_human_output(qlacs):
    out = qlacs.call("plan", "--robots", "2", "--entrances", "F,C")
    assert out.returncode == 0
    assert "R1 from F" in out.stdout and "makespan 7, lower bound 7 (optimal)" in out.stdout


def test_status_once_json_during_a_mission(qlacs):
    run, mission, endpoint, log = qlacs.spawn_run("--robots", "2", "--time-scale", "1",
                                                  "--quiet")
    try:
        def snapshot():
            out = qlacs.call("status", "--connect", endpoint, "--mission", mission, "--once",
                             "--json", timeout=30)
            if out.returncode != 0:
                return None
            snap = json.loads(out.stdout)
            return snap if snap["phase"] == "running" and len(snap["robots"]) == 2 else None

        snap = wait_for(snapshot, 30, "a running mission's snapshot", every=0.2)
        ids = [r["id"] for r in snap["robots"]]
        assert ids == ["R1", "R2"]
        for r in snap["robots"]:
            assert r["status"] == "active" and r["pid"] > 0 and r["room"] in set("ABCDEFG")
            assert isinstance(r["inspected"], list)
        assert set(snap["rooms"]) == set("ABCDEFG")
        for info in snap["rooms"].values():
            assert set(info) == {"inspected_by", "verdict", "reinspected"}
        assert run.wait(timeout=60) == 0
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    # Once the mission is over, status says so in one line.
    out = qlacs.call("status", "--connect", endpoint, "--mission", mission, "--once")
    assert out.returncode == 1 and "is the mission running?" in out.stderr


@contextmanager
def _mission_under_way(qlacs, robots: int, time_scale: float):
    """`qlacs run` in the background, once its first room is inspected: (process, mission,
    endpoint, log). The process is killed on the way out if the test left it running."""
    run, mission, endpoint, log = qlacs.spawn_run("--robots", str(robots),
                                                  "--time-scale", str(time_scale))
    try:
        wait_for(lambda: " inspected " in log.read_text(), 30, "a first inspection")
        yield run, mission, endpoint, log
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()


def test_ctrl_c_stops_everything(qlacs):
    with _mission_under_way(qlacs, robots=3, time_scale=1) as (run, mission, endpoint, log):
        assert len(processes_mentioning(mission)) >= 5  # coordinator, sensors, 3 robots
        run.send_signal(signal.SIGINT)
        assert run.wait(timeout=30) == 130
    assert "interrupted" in log.read_text()
    assert processes_mentioning(mission) == [] and processes_mentioning(endpoint) == []
    # What was gathered before Ctrl-C is kept: the coordinator wrote its (aborted) report.
    report = json.loads((qlacs.tmp / mission / "report.json").read_text())
    assert report["complete"] is False and "signal" in report["aborted"]
    assert any(info["inspected_by"] for info in report["rooms"].values())


def test_json_and_ctrl_c_print_the_partial_report_within_3_s(qlacs, tmp_path):
    """Issue 14: `--json` with Ctrl-C prints what was gathered as JSON on stdout, marked
    `complete: false`, `interrupted: true`, and every process is stopped within 3 s."""
    mission, endpoint = qlacs.mission_id(), qlacs.endpoint()
    err = tmp_path / "stderr.log"
    with open(err, "wb") as e:
        run = subprocess.Popen(qlacs.cmd("run", "--json", "--robots", "3", "--time-scale", "1",
                                         "--mission", mission, "--listen", endpoint,
                                         "--run-dir", str(tmp_path / mission)),
                               stdout=subprocess.PIPE, stderr=e, stdin=subprocess.DEVNULL,
                               start_new_session=True)
    try:
        wait_for(lambda: " inspected " in err.read_text(), 30, "a first inspection")
        t0 = time.monotonic()
        run.send_signal(signal.SIGINT)
        out, _ = run.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 130, err.read_text()
    report = json.loads(out)
    assert report["interrupted"] is True and report["complete"] is False
    assert any(info["inspected_by"] for info in report["rooms"].values())
    assert took < 3.0, f"{took:.2f} s"
    assert processes_mentioning(mission) == []


def test_a_fleet_that_does_not_fit_is_refused_at_once(qlacs, tmp_path):
    """`--robots 1000`: one line, exit 2, in under 5 s, nothing started (no run directory);
    `--force` is how to start it anyway."""
    t0 = time.monotonic()
    out = qlacs.call("run", "--robots", "1000", "--run-dir", str(tmp_path / "run"))
    assert time.monotonic() - t0 < 5.0
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert "--robots 1000" in out.stderr and "--force" in out.stderr
    assert not (tmp_path / "run").exists()


def test_a_killed_launcher_takes_its_processes_with_it(qlacs):
    """SIGKILL leaves the launcher no chance to clean up: its processes must stop anyway."""
    # --time-scale 5: the mission would last 35 s, far beyond the wait below
    with _mission_under_way(qlacs, robots=2, time_scale=5) as (run, mission, _, _log):
        children = processes_mentioning(mission)
        assert len(children) >= 4  # coordinator, sensors, 2 robots
        run.kill()
        run.wait(timeout=10)
        wait_for(lambda: not processes_mentioning(mission), 30,
                 f"the launcher's processes {children} to stop")


def test_each_process_on_its_own(qlacs, tmp_path):
    """The roles started one by one, as on several hosts: router, coordinator, sensors, agents."""
    mission, endpoint = qlacs.mission_id(), qlacs.endpoint()
    report = tmp_path / "report.json"
    procs = []
    try:
        procs.append(qlacs.spawn("router", "--listen", endpoint, log=tmp_path / "router.log"))
        wait_for(lambda: "ready" in (tmp_path / "router.log").read_text(), 20, "the router")
        common = ["--connect", endpoint, "--mission", mission]
        coord = qlacs.spawn("coordinator", *common, "--robots", "2", "--report", str(report),
                            log=tmp_path / "coordinator.log")
        procs.append(coord)
        procs.append(qlacs.spawn("sensors", *common, log=tmp_path / "sensors.log"))
        procs.append(qlacs.spawn("agent", "--id", "north", "--entrance", "F", "--time-scale",
                                 "0", *common, log=tmp_path / "north.log"))
        procs.append(qlacs.spawn("agent", "--id", "south", "--time-scale", "0", *common,
                                 log=tmp_path / "south.log"))
        assert coord.wait(timeout=60) == 0, (tmp_path / "coordinator.log").read_text()
        data = json.loads(report.read_text())
        assert data["complete"] and data["missed"] == [] and data["duplicates"] == []
        assert [r["id"] for r in data["robots"]] == ["north", "south"]
        assert data["robots"][0]["entrance"] == "F"
        assert data["robots"][1]["entrance"] == "C"  # assigned: the exit not taken... in turn
        for p in procs[3:]:
            assert p.wait(timeout=30) == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
