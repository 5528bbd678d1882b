"""Failures with real processes over Zenoh: robots killed or frozen, the coordinator killed and
restarted, garbage on the bus. The survivors finish; nothing is missed or lost.

These keep what only processes show: SIGKILL and SIGSTOP noticed on real Zenoh links and
leases, the launcher restarting a killed coordinator (on its SQLite store) or the sensors,
garbage bytes on real keys, timings measured on the machine. The protocol logic of each (who
takes which room, re-plans, recall, results kept), with the scenarios that were process tests
only (all robots but one killed, a claimed room re-inspected, the example scenario file, more
random kill schedules), runs in the simulator: tests/test_sim_failures.py, same test names."""

from __future__ import annotations

import json
import random
import time

import msgpack
import pytest
import zenoh
from conftest import REPO, wait_for
from invariants import check_survived_mission

from qlacs_kernel import protocol as p
from qlacs_kernel.io.bus import BusSettings, close_session, open_session
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine_io import load_mine

pytestmark = pytest.mark.processes

MINE_2EE = load_mine("2ee")


def test_robot_killed_after_its_first_inspection_survivors_take_its_rooms(qlacs):
    run = qlacs.run("--robots", "3", "--time-scale", "0.3", "--fault", "kill:R2:after=1")
    assert run.code == 0, run.stderr
    r = run.report
    check_survived_mission(r, MINE_2EE, dead={"R2"})
    r2 = next(x for x in r["robots"] if x["id"] == "R2")
    assert r2["inspected"] == ["C"]  # its one inspection is kept
    (failure,) = r["failures"]
    assert failure["robot"] == "R2" and failure["replan_epoch"] == 2
    assert 0 <= failure["detection_latency_s"] < 0.1  # SIGKILL on one host: within 100 ms
    assert failure["taken_over"]  # its remaining rooms were inspected by the survivors
    assert set(failure["taken_over"].values()) <= {"R1", "R3"}
    assert r["wall_time_s"] >= 2.0  # the mission lasted long enough for this to mean something
    assert r["launcher"]["faults"][0]["action"] == "kill"


def test_coordinator_killed_then_a_robot_restarted_coordinator_reports_everything(qlacs):
    # R2 dies 0.1 s after the coordinator, well before a new one can start: the survivors
    # re-plan among themselves.
    run = qlacs.run("--robots", "3", "--time-scale", "0.3", "--fault",
                    "kill:coordinator:at=0.9", "--fault", "kill:R2:at=1.0")
    assert run.code == 0, run.stderr
    r = run.report
    check_survived_mission(r, MINE_2EE, dead={"R2"})
    assert r["launcher"]["restarts"]["coordinator"] == 1
    (failure,) = r["failures"]
    assert failure["replan_by"] in ("R1", "R3")
    # The report is the restarted coordinator's, and holds every result of every robot,
    # including those the dead robot reported while the coordinator was down.
    assert r["coordinator_pid"] != run.report["launcher"]["processes"]["coordinator"]
    reported = {(room, rid) for room, info in r["rooms"].items() for rid in info["inspected_by"]}
    for robot in r["robots"]:
        assert {(room, robot["id"]) for room in robot["inspected"]} <= reported


def test_sensors_killed_are_restarted_and_no_room_comes_out_falsely_safe(qlacs):
    run = qlacs.run("--robots", "2", "--time-scale", "0.3", "--fault", "kill:sensors:at=0.3")
    assert run.report is not None, run.stderr
    r = run.report
    assert r["launcher"]["restarts"]["sensors"] == 1
    assert r["missed"] == [] and r["duplicates"] == []
    for room, info in r["rooms"].items():  # no reading while they were down: inconclusive
        assert info["verdict"] in ("safe", "inconclusive"), (room, info)
    assert set(r["reinspect"]) == set(r["inconclusive"])
    # Inconclusive rooms, none unsafe: not cleared, exit 5 (the coordinator's too). Whether a
    # reading was under way when the sensors died depends on the machine's timing: when none
    # was, every room was read whole, and safe is the truth of 2EE (exit 0).
    codes = r["launcher"]["exit_codes"]
    want = ("not-cleared", 5) if r["inconclusive"] else ("clear", 0)
    assert (r["entry_decision"], run.code, codes["coordinator"]) == (*want, want[1]), codes
    assert all(code == 0 for name, code in codes.items()
               if name not in ("sensors", "coordinator")), codes


def test_frozen_robot_is_replaced_and_rejoins_without_redoing_its_rooms(qlacs):
    run = qlacs.run("--robots", "3", "--time-scale", "0.5", "--fault",
                    "pause:R2:at=0.8,for=3")
    assert run.code == 0, run.stderr
    r = run.report
    check_survived_mission(r, MINE_2EE, dead={"R2"}, allow_duplicates=True)
    r2 = next(x for x in r["robots"] if x["id"] == "R2")
    # Frozen in the middle of sending a result, it is like a robot behind a partition: a
    # duplicate of that room is allowed (and counted), nothing else.
    assert set(r["duplicates"]) <= set(r2["inspected"][-1:])
    assert r2["recalled"] is True  # it came back, learnt it was replaced, handed over
    (failure,) = r["failures"]
    assert 0.3 < failure["detection_latency_s"] < 2.0  # after the lease (1 s), not at once
    for room in r2["inspected"]:
        assert "R2" in r["rooms"][room]["inspected_by"]  # its results kept
        if room not in r["duplicates"]:
            assert r["rooms"][room]["inspected_by"] == ["R2"]  # and not redone


def _publish_garbage(endpoint: str, keys: Keys) -> int:
    """One bad message of every kind on every key the mission listens to; returns how many.

    A client of the rendezvous: the rendezvous routes its puts with every subscription it
    knows. (A peer's first puts went nowhere while its direct links to the robots were still
    being set up, and R1 then counted none of its garbage.)"""
    session = open_session(BusSettings(mode="client", connect=(endpoint,)))
    good = p.Encoder("R2").encode(p.Ack(robot="R2", rooms=[], final=False))
    bad_payloads = [
        b"\xc1\xff not msgpack",
        json.dumps({"v": 1}).encode(),
        p.Encoder("x").encode(p.Abort(reason="x")).replace(b"\xa1v\x02", b"\xa1v\x63"),
        msgpack.packb({"v": p.VERSION, "i": 0, "t": "no.such.type", "from": "x", "seq": 1,
                                     "ts": 0.0, "b": {}}),
        msgpack.packb({"v": p.VERSION, "i": 0, "t": "ack", "from": "x", "seq": 1, "ts": 0.0,
                                     "b": {"robot": 5}}),
        # A well-formed message, but too big for its type.
        p.Encoder("x").encode(p.Ack(robot="R1", rooms=["A" * 1000] * 1100, final=False)),
    ]
    key_list = [keys.plan, keys.robot_state("R1"), keys.robot_event("R1"),
                keys.robot_event("R9"), keys.ack("R1"), keys.control, keys.fault("R1"),
                keys.fault("sensors"), keys.fault_notice]
    sent = 0
    try:
        for key in key_list:
            for payload in bad_payloads:
                session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
                sent += 1
        # A well-formed message under another robot's key: the sender does not match.
        # BLOCK as above: after the oversized payloads Zenoh's queue may be full, and a put
        # with its default congestion control (DROP) was lost in one CI run.
        block = zenoh.CongestionControl.BLOCK
        session.put(keys.ack("R1"), good, congestion_control=block)
        session.put(keys.robot_state("R1"), p.Encoder("R2").encode(p.RobotState(
            robot="R2", pid=1, entrance=None, status="moving", epoch=1, room=None, step=0,
            cost=0.0, inspected=[], ignored=[], q={})), congestion_control=block)
        sent += 2
        time.sleep(0.3)
    finally:
        close_session(session)
    return sent


def test_garbage_on_every_key_is_counted_and_nothing_crashes(qlacs, tmp_path):
    mission = qlacs.mission_id()
    endpoint = qlacs.endpoint()
    run_dir = tmp_path / mission
    proc = qlacs.spawn("run", "--json", "--mission", mission, "--listen", endpoint,
                       "--run-dir", str(run_dir), "--robots", "2", "--time-scale", "0.4",
                       log=tmp_path / "run.out")
    try:
        wait_for(lambda: any("plan epoch 1" in line for line in
                             (run_dir / "logs" / "coordinator.log").read_text().splitlines())
                 if (run_dir / "logs" / "coordinator.log").exists() else False, 60,
                 "the plan")
        _publish_garbage(endpoint, Keys(mission))
        assert proc.wait(timeout=120) == 0, (tmp_path / "run.out").read_text()[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    report = json.loads((run_dir / "report.json").read_text())
    check_survived_mission(report, MINE_2EE, dead=set())
    rejected = report["rejected_messages"]
    for kind in ("malformed", "version", "type", "shape", "oversized", "sender"):
        assert rejected["by_kind"].get(kind, 0) > 0, (kind, rejected)
    assert set(rejected["by_process"]) >= {"coordinator", "R1", "R2"}
    assert all(code == 0 for code in report["launcher"]["exit_codes"].values())


def _generated_mine(path, rooms: int, seed: int) -> None:
    """A connected random mine: a spanning tree plus a few cross-cuts, two exits."""
    rng = random.Random(seed)
    names = [f"X{i}" for i in range(rooms)]
    edges = []
    for i in range(1, rooms):
        edges.append([names[rng.randrange(max(0, i - 4), i)], names[i], rng.randint(1, 3)])
    for _ in range(rooms // 5):
        a, b = rng.sample(names, 2)
        if not any({a, b} == {x, y} for x, y, _ in edges):
            edges.append([a, b, rng.randint(1, 4)])
    exits = [names[0], names[rooms // 2]]
    path.write_text(json.dumps({"name": f"generated-{seed}", "exits": exits,
                                "rooms": {n: {} for n in names}, "edges": edges}))


@pytest.mark.parametrize("seed", [11])  # more seeds: test_sim_failures.py
def test_random_kill_schedules_never_miss_a_room_while_one_robot_survives(qlacs, tmp_path,
                                                                          seed):
    rng = random.Random(seed)
    robots = rng.randint(4, 6)
    rooms = rng.randint(30, 40)
    mine_path = tmp_path / f"mine-{seed}.json"
    _generated_mine(mine_path, rooms, seed)
    victims = rng.sample([f"R{i + 1}" for i in range(robots)], rng.randint(1, robots - 1))
    faults = []
    for v in victims:
        faults += ["--fault", (f"kill:{v}:after={rng.randint(1, 3)}" if rng.random() < 0.5
                               else f"kill:{v}:at={rng.uniform(0.0, 1.5):.2f}")]
    run = qlacs.run("--mine", str(mine_path), "--robots", str(robots), "--time-scale", "0.05",
                    *faults, timeout=240)
    assert run.report is not None, run.stderr
    report = run.report
    assert report["missed"] == [], (victims, faults, report["missed"])
    assert run.code == 0, run.stderr
    dead = {x["id"] for x in report["robots"] if x["status"] == "dead"}
    assert dead <= set(victims)
    check_survived_mission(report, load_mine(str(mine_path)), dead=dead)


def test_every_sensor_fault_mode_gives_the_right_verdict_or_inconclusive(qlacs):
    # Methane (2 %: unsafe) is planted in E; E's gas sensor is stuck low, the dangerous case.
    mine = REPO / "docs" / "examples" / "2ee-methane-in-E.json"
    faults = ["E:tg:stuck:value=0.1", "A:tg:nan", "B:rc:range", "C:tg:dropout",
              "D:rc:drift:rate=-50", "F:tg:spike", "G:tg:flap", "G:rc:slow:delay=0.3"]
    args = [x for f in faults for x in ("--fault", f"sensor:{f}")]
    # Not --time-scale 0: D's drift grows with time, and only a mission that takes some reads
    # D after it has drifted (at 0 it held by the seconds start-up takes).
    run = qlacs.run("--mine", str(mine), "--robots", "3", "--time-scale", "0.1", *args)
    assert run.report is not None, run.stderr
    report = run.report
    truth = {room: ("unsafe" if room == "E" else "safe") for room in report["rooms"]}
    for room, info in report["rooms"].items():
        assert info["verdict"] in (truth[room], "inconclusive"), (room, info)
    assert report["rooms"]["E"]["verdict"] != "safe"
    for room in ("A", "B", "C", "D"):  # no reading of theirs can be trusted
        assert report["rooms"][room]["verdict"] == "inconclusive", room
        assert report["reinspect"][room], room  # listed for re-inspection, with the reasons
    assert set(report["reinspect"]) == set(report["inconclusive"])
    assert report["missed"] == [] and report["duplicates"] == []
    # E unsafe: do not enter (4), whatever else is inconclusive; else not cleared (5).
    codes = report["launcher"]["exit_codes"]
    code = 4 if report["rooms"]["E"]["verdict"] == "unsafe" else 5
    assert run.code == codes.pop("coordinator") == code, run.stderr
    assert all(c == 0 for c in codes.values()), codes


def test_a_robot_whose_messages_are_dropped_loses_nothing(qlacs):
    run = qlacs.run("--robots", "2", "--time-scale", "0.3", "--fault", "drop:R2:at=0,for=1.5")
    assert run.code == 0, run.stderr
    check_survived_mission(run.report, MINE_2EE, dead=set())
    r2 = next(x for x in run.report["robots"] if x["id"] == "R2")
    assert r2["inspected"]  # what it inspected while mute reached the store afterwards
