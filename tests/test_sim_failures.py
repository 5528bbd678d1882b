"""The protocol logic of the failure and mission process tests (test_failures, test_mission),
in the simulator: the same missions, faults and assertions on the same cores, in one process on
a simulated network and clock, over several deterministic seeds. What only processes show
(SIGKILL and SIGSTOP on real Zenoh links, the launcher's restarts, bytes on real keys) stays in
the process tests; each of them names its twin here."""

from __future__ import annotations

import json
import random

import pytest
from conftest import REPO, SUBT, needs_shared
from invariants import check_complete_mission, check_survived_mission

from deploy.sim import invariants
from deploy.sim.mission import WALL0, Outcome, SimSpec, simulate
from deploy.sim.schedule import parse
from qlacs_kernel import defaults, fault_specs
from qlacs_kernel.fault_specs import FaultSpec
from qlacs_kernel.fleet import robot_ids
from qlacs_kernel.mine import Mine
from qlacs_kernel.mine_io import load_mine

MINE_2EE = load_mine("2ee")
METHANE_IN_E = REPO / "docs" / "examples" / "2ee-methane-in-E.json"
SEEDS = [1, 2, 3, 4, 5]  # the network's seeds (latencies, lease notices)


def simulated(robots: int, faults: list[str | FaultSpec], *, seed: int, time_scale: float,
              mine: Mine = MINE_2EE, planner: str = defaults.PLANNER) -> Outcome:
    """One mission as `qlacs run --robots N --time-scale T --fault ...` runs it, simulated;
    it ends by itself, holds every invariant of `qlacs sim`, and leaves a report."""
    spec = SimSpec(mine=mine, robots=robots, time_scale=time_scale, planner=planner)
    schedule = [f if isinstance(f, FaultSpec) else parse(f) for f in faults]
    out = simulate(spec, schedule, seed=seed, keep_log=True)
    assert out.report is not None and out.ended, (seed, out.end_s, out.codes)
    assert invariants.check(out, mine, spec.seed) == [], seed
    return out


def robot(report: dict, rid: str) -> dict:
    return next(x for x in report["robots"] if x["id"] == rid)


def events(out: Outcome, what: str) -> list[float]:
    """The virtual times of one kind of line of the event log, e.g. "coordinator start"."""
    return [float(t) for t, line in (x.split(" ", 1) for x in out.log) if line == what]


# ---------------------------------------------------------------------------------------------
# Twins of tests/test_failures.py

@pytest.mark.parametrize("seed", SEEDS)
def test_robot_killed_after_its_first_inspection_survivors_take_its_rooms(seed):
    r = simulated(3, ["kill:R2:after=1"], seed=seed, time_scale=0.3).report
    check_survived_mission(r, MINE_2EE, dead={"R2"})
    assert robot(r, "R2")["inspected"] == ["C"]  # its one inspection is kept
    (failure,) = r["failures"]
    assert failure["robot"] == "R2" and failure["replan_epoch"] == 2
    assert failure["taken_over"]  # its remaining rooms were inspected by the survivors
    assert set(failure["taken_over"].values()) <= {"R1", "R3"}


@pytest.mark.parametrize("seed", SEEDS)
def test_all_robots_but_one_killed_the_last_finishes_alone(seed):
    r = simulated(4, ["kill:R1:after=1", "kill:R2:at=0.5", "kill:R4:at=1.2"], seed=seed,
                  time_scale=0.3).report
    check_survived_mission(r, MINE_2EE, dead={"R1", "R2", "R4"})
    assert {f["robot"] for f in r["failures"]} == {"R1", "R2", "R4"}
    assert r["plan_epochs"] >= 2


@pytest.mark.parametrize("seed", SEEDS)
def test_coordinator_killed_then_a_robot_restarted_coordinator_reports_everything(seed):
    # R2 dies 0.1 s after the coordinator, before the new one starts (1 s later): the
    # survivors re-plan among themselves.
    out = simulated(3, ["kill:coordinator:at=0.9", "kill:R2:at=1.0"], seed=seed,
                    time_scale=0.3)
    r = out.report
    check_survived_mission(r, MINE_2EE, dead={"R2"})
    assert len(events(out, "coordinator crash")) == 1
    assert len(events(out, "coordinator start")) == 2  # restarted, from the store
    (failure,) = r["failures"]
    assert failure["replan_by"] in ("R1", "R3")
    # The restarted coordinator's report holds every result of every robot, including those
    # reported while it was down.
    reported = {(room, rid) for room, info in r["rooms"].items() for rid in info["inspected_by"]}
    for x in r["robots"]:
        assert {(room, x["id"]) for room in x["inspected"]} <= reported


@pytest.mark.parametrize("seed", SEEDS)
def test_sensors_killed_are_restarted_and_no_room_comes_out_falsely_safe(seed):
    out = simulated(2, ["kill:sensors:at=0.3"], seed=seed, time_scale=0.3)
    r = out.report
    assert len(events(out, "sensors start")) == 2
    assert r["missed"] == [] and r["duplicates"] == []
    for room, info in r["rooms"].items():  # no reading while they were down: inconclusive
        assert info["verdict"] in ("safe", "inconclusive"), (room, info)
    assert r["inconclusive"]  # some room was read while they were down
    assert set(r["reinspect"]) == set(r["inconclusive"])
    # Rooms inconclusive, none unsafe: not cleared, the coordinator exits 5; the rest exit 0.
    assert r["entry_decision"] == "not-cleared" and out.codes["coordinator"] == 5, out.codes
    assert all(code == 0 for name, code in out.codes.items()
               if name not in ("sensors", "coordinator")), out.codes


@pytest.mark.parametrize("seed", SEEDS)
def test_frozen_robot_is_replaced_and_rejoins_without_redoing_its_rooms(seed):
    out = simulated(3, ["pause:R2:at=0.8,for=3"], seed=seed, time_scale=0.5)
    r = out.report
    check_survived_mission(r, MINE_2EE, dead={"R2"}, allow_duplicates=True)
    r2 = robot(r, "R2")
    # Frozen in the middle of sending a result, it is like a robot behind a partition: a
    # duplicate of that room is allowed (and counted), nothing else.
    assert set(r["duplicates"]) <= set(r2["inspected"][-1:])
    assert r2["recalled"] is True  # it came back, learnt it was replaced, handed over
    (failure,) = r["failures"]
    frozen_at = events(out, "R2 freeze 3.0")[0]
    assert 0.3 < failure["detected_at"] - WALL0 - frozen_at < 2.0  # after the lease (1 s)
    for room in r2["inspected"]:
        assert "R2" in r["rooms"][room]["inspected_by"]  # its results kept
        if room not in r["duplicates"]:
            assert r["rooms"][room]["inspected_by"] == ["R2"]  # and not redone


@pytest.mark.parametrize("seed", SEEDS)
def test_a_room_claimed_by_a_robot_that_died_before_reporting_it_is_inspected_again(seed):
    # R2 reaches A at cost 3 (0.9 s) and reads A's slow sensors until about 2.5 s: it dies
    # at 1.5 s, having claimed A but reported nothing.
    r = simulated(3, ["sensor:A:*:slow:delay=0.8", "kill:R2:at=1.5"], seed=seed,
                  time_scale=0.3).report
    check_survived_mission(r, MINE_2EE, dead={"R2"})
    r2 = robot(r, "R2")
    assert "A" in r2["claimed"] and "A" not in r2["inspected"]
    assert r["rooms"]["A"]["inspected_by"] and r["rooms"]["A"]["inspected_by"] != ["R2"]


def generated_mine(path, rooms: int, seed: int) -> Mine:
    """A connected random mine: a spanning tree plus a few cross-cuts, two exits (as the
    process test draws it), written to `path` and read back as `qlacs run --mine` reads it."""
    rng = random.Random(seed)
    names = [f"X{i}" for i in range(rooms)]
    edges = []
    for i in range(1, rooms):
        edges.append([names[rng.randrange(max(0, i - 4), i)], names[i], rng.randint(1, 3)])
    for _ in range(rooms // 5):
        a, b = rng.sample(names, 2)
        if not any({a, b} == {x, y} for x, y, _ in edges):
            edges.append([a, b, rng.randint(1, 4)])
    path.write_text(json.dumps({"name": f"generated-{seed}", "exits": [names[0], names[rooms // 2]],
                                "rooms": {n: {} for n in names}, "edges": edges}))
    return load_mine(str(path))


@pytest.mark.parametrize("seed", range(11, 23))
def test_random_kill_schedules_never_miss_a_room_while_one_robot_survives(tmp_path, seed):
    rng = random.Random(seed)
    robots = rng.randint(4, 6)
    mine = generated_mine(tmp_path / "mine.json", rng.randint(30, 40), seed)
    victims = rng.sample([f"R{i + 1}" for i in range(robots)], rng.randint(1, robots - 1))
    faults = [f"kill:{v}:after={rng.randint(1, 3)}" if rng.random() < 0.5
              else f"kill:{v}:at={rng.uniform(0.0, 1.5):.2f}" for v in victims]
    out = simulated(robots, faults, seed=seed, time_scale=0.05, mine=mine)
    report = out.report
    assert report["missed"] == [], (victims, faults, report["missed"])
    assert out.codes["coordinator"] == 0, out.codes
    dead = {x["id"] for x in report["robots"] if x["status"] == "dead"}
    assert dead <= set(victims)
    check_survived_mission(report, mine, dead=dead)


SENSOR_FAULTS = ["E:tg:stuck:value=0.1", "A:tg:nan", "B:rc:range", "C:tg:dropout",
                 "D:rc:drift:rate=-50", "F:tg:spike", "G:tg:flap", "G:rc:slow:delay=0.3"]


# Not at --time-scale 0: D's drift (-50 mm/s) grows with the mission's time, and a mission
# of no simulated time reads D before it has drifted (over processes, start-up's wall seconds
# drift it out of range: that process test holds only because start-up takes time).
@pytest.mark.parametrize("time_scale", [0.1, 0.3])
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_sensor_fault_mode_gives_the_right_verdict_or_inconclusive(seed, time_scale):
    # Methane (2 %: unsafe) is planted in E; E's gas sensor is stuck low, the dangerous case.
    mine = load_mine(str(METHANE_IN_E))
    out = simulated(3, [f"sensor:{f}" for f in SENSOR_FAULTS], seed=seed,
                    time_scale=time_scale, mine=mine)
    report = out.report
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
    code = 4 if report["rooms"]["E"]["verdict"] == "unsafe" else 5
    assert out.codes.pop("coordinator") == code and set(out.codes.values()) == {0}, out.codes


@pytest.mark.parametrize("seed", SEEDS)
def test_a_robot_whose_messages_are_dropped_loses_nothing(seed):
    out = simulated(2, ["drop:R2:at=0,for=1.5"], seed=seed, time_scale=0.3)
    check_survived_mission(out.report, MINE_2EE, dead=set())
    assert robot(out.report, "R2")["inspected"]  # what it inspected while mute arrived later
    # Some result of R2's was inspected during the drop, and acknowledged all the same.
    first = min(t for t, node, _, text in out.logs if node == "R2" and "inspected" in text)
    assert first < out.plan_t + 1.5, first
    assert {room for rid, room in out.acked if rid == "R2"} == set(
        robot(out.report, "R2")["inspected"])


@pytest.mark.parametrize("seed", SEEDS)
def test_the_example_scenario_file_is_reproducible_and_survived(seed):
    scenario = REPO / "docs" / "examples" / "scenario-kill-and-freeze.toml"
    # Resolved as `qlacs run --robots 4 --scenario FILE` resolves it (with its --seed).
    faults = fault_specs.collect([], scenario, robot_ids(4), defaults.SEED)
    assert faults == fault_specs.collect([], scenario, robot_ids(4), defaults.SEED)
    out = simulated(4, faults, seed=seed, time_scale=1)
    r = out.report
    dead = {x["id"] for x in r["robots"] if x["status"] == "dead"}
    check_survived_mission(r, MINE_2EE, dead=dead, allow_duplicates=True)
    r1 = robot(r, "R1")
    assert set(r["duplicates"]) <= set(r1["inspected"])
    assert r1["recalled"] is True  # frozen after its first inspection, then back
    killed = [f.target for f in faults if f.action == "kill"]
    assert len(killed) == 1 and dead == {"R1", killed[0]}
    assert r["rooms"]["D"]["verdict"] == "inconclusive" and "D" in r["reinspect"]
    again = simulate(SimSpec(mine=MINE_2EE, robots=4, time_scale=1), faults, seed=seed)
    assert again.digest == out.digest and again.report["rooms"] == r["rooms"]


# ---------------------------------------------------------------------------------------------
# Twins of tests/test_mission.py

@pytest.mark.parametrize("robots", [2, 3, 4])
def test_2ee_every_room_once_makespan_7(robots):
    out = simulated(robots, [], seed=robots, time_scale=0.02)
    report = out.report
    check_complete_mission(report, MINE_2EE)
    assert report["makespan"] == 7 and report["lower_bound"] == 7
    assert report["planner"] == "minmax"
    # Default entrances: the exits in turn, F, C, F, C.
    assert [r["entrance"] for r in report["robots"]] == ["F", "C", "F", "C"][:robots]
    assert set(out.codes.values()) == {0}, out.codes


def test_paper_planner_reproduces_table_5():
    report = simulated(2, [], seed=1, time_scale=0.02, planner="paper").report
    check_complete_mission(report, MINE_2EE)
    r1, r2 = report["robots"]
    assert (r1["entrance"], r2["entrance"]) == ("F", "C")
    assert sorted(r1["inspected"]) == ["D", "E", "F", "G"]
    assert sorted(r2["inspected"]) == ["A", "B", "C"]
    assert report["makespan"] == 11


def test_planted_gas_pocket_is_unsafe_where_it_is():
    # The README's example: 2EE with 2 % methane planted in E.
    out = simulated(2, [], seed=1, time_scale=0, mine=load_mine(str(METHANE_IN_E)))
    rooms = out.report["rooms"]
    assert rooms["E"]["verdict"] == "unsafe"
    assert any("methane" in reason for reason in rooms["E"]["reasons"])
    assert out.report["unsafe"] == ["E"]
    assert all(info["verdict"] == "safe" for room, info in rooms.items() if room != "E")


@needs_shared
def test_subt_tunnel_four_robots_every_tile_once():
    mine = load_mine(str(SUBT / "tunnel_circuit_practice_01.dot"))
    report = simulated(4, [], seed=1, time_scale=0, mine=mine).report
    check_complete_mission(report, mine)
    assert len(report["rooms"]) == len(mine.rooms) > 200


@needs_shared
def test_unreachable_rooms_are_listed_and_never_cleared():
    mine = load_mine(str(SUBT / "cave_circuit_practice_03.dot"), skip_unreachable=True)
    out = simulated(3, [], seed=1, time_scale=0, mine=mine)
    assert out.codes["coordinator"] == 1  # every reachable tile inspected, but not cleared
    assert out.report["unreachable"] == ["72"]
    assert out.report["complete"] is False and out.report["missed"] == []
    assert "72" not in out.report["rooms"]
    assert set(out.report["rooms"]) == set(mine.rooms)


def test_a_twin_can_fail():
    """The checkers these twins rely on catch a mission that lost a room."""
    r = json.loads(json.dumps(simulated(3, [], seed=1, time_scale=0.02).report))
    del r["rooms"]["E"]
    r["missed"] = ["E"]
    with pytest.raises(AssertionError):
        check_survived_mission(r, MINE_2EE, dead=set())
