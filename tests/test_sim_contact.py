"""Out of contact is not dead (issue 15, step 2) in `qlacs sim --comms visibility`: a robot
out of range keeps inspecting, is never declared dead, and its results reach base when it is
back; a robot killed out there is re-planned once it is overdue, not before."""

from __future__ import annotations

from conftest import SUBT, needs_shared

from deploy.sim import invariants, schedule
from deploy.sim.mission import WALL0, SimSpec, simulate
from qlacs_kernel.comms import Radios, parse_comms
from qlacs_kernel.fault_specs import parse_fault
from qlacs_kernel.mine_gen import generate_mine
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.overdue import due_at
from robot_agent.store import MemoryStore

TUNNEL = generate_mine(kind="tunnel", rooms=30, exits=1, seed=3)  # 15.8 deep from the outside
SCALE = 1.0  # seconds per unit of cost: out of contact for many leases on this small tunnel


def _run(mine, comms: str, robots: int = 4, seed: int = 1, faults=(), scale: float = SCALE):
    spec = SimSpec(mine=mine, robots=robots, comms=parse_comms(comms), time_scale=scale)
    return simulate(spec, list(faults), seed=seed, keep_log=True)


def _beyond(mine, cost: float) -> set[str]:
    """Rooms out of range of the base station."""
    radios = Radios(mine, cost)
    return {room for room in mine.rooms if not radios.reaches_base(room, [])}


def _out_there_and_back(mine, comms: str, cost: float, scale: float = SCALE) -> None:
    out = _run(mine, comms, scale=scale)
    r = out.report
    assert invariants.check(out, mine, 1) == []
    assert r["complete"] and not r["duplicates"] and not r["missed"]
    assert {x["status"] for x in r["robots"]} == {"shutdown"}  # nobody declared dead
    far = _beyond(mine, cost)
    assert far, "the mine is not deeper than the range"
    # Rooms beyond the range were inspected there, out of contact, and reached base later.
    assert far <= set(r["rooms"]) and all(r["rooms"][room]["inspected_by"] for room in far)
    assert all(len(r["rooms"][room]["inspected_by"]) == 1 for room in r["rooms"])
    away = out.comms["out_of_contact_s"]
    assert away and max(away.values()) > 10.0  # far longer than a lease
    logs = [text for _, _, _, text in out.logs]
    assert any("out of contact: carrying on" in text for text in logs)
    assert not any("cut off" in text or "marked dead" in text for text in logs)


def test_a_robot_out_of_range_keeps_inspecting_and_reports_when_back():
    _out_there_and_back(TUNNEL, "visibility:max=5", 5.0)


@needs_shared
def test_out_of_range_on_a_subt_tunnel_with_the_competitions_range():
    mine = load_mine(SUBT / "tunnel_circuit_practice_01.dot")
    _out_there_and_back(mine, "visibility:max=10", 10.0, scale=0.1)


def test_a_robot_killed_out_of_contact_is_re_planned_once_overdue_not_before():
    kill = parse_fault("kill:R3:after=3")
    out = _run(TUNNEL, "visibility:max=5", faults=[kill])
    r = out.report
    assert invariants.check(out, TUNNEL, 1) == []
    assert r["complete"] and not r["missed"]
    assert {x["id"]: x["status"] for x in r["robots"]}["R3"] == "dead"
    assert [x["id"] for x in r["robots"] if x["status"] == "dead"] == ["R3"]
    walk = out.adopted[1]["R1"]["R3"]
    due = WALL0 + due_at(out.plan_t, walk, 1, SCALE)
    (failure,) = [f for f in r["failures"] if f["robot"] == "R3"]
    assert failure["detected_at"] >= due - 1e-6  # neither the coordinator
    assert failure["replanned_at"] >= due - 1e-6  # nor the survivors before it is overdue
    assert failure.get("robots_detected_at") is None or failure["robots_detected_at"] >= due - 1e-6
    assert failure["replan_epoch"] >= 2


def test_full_comms_still_counts_a_vanished_token_dead_at_once():
    """The same kill under --comms full: declared dead within seconds, as ever."""
    kill = parse_fault("kill:R3:after=3")
    out = simulate(SimSpec(mine=TUNNEL, robots=4), [kill], seed=1)
    (failure,) = [f for f in out.report["failures"] if f["robot"] == "R3"]
    assert failure["replanned_at"] - WALL0 - out.plan_t < 30.0


def test_a_restarted_coordinator_waits_for_robots_out_of_contact():
    """Found by the campaign: after a restart's grace the coordinator marked every robot
    without a token dead; out there, that is every robot."""
    out = _run(TUNNEL, "visibility:max=5", faults=[parse_fault("kill:coordinator:at=8")])
    r = out.report
    assert invariants.check(out, TUNNEL, 1) == []
    assert r["complete"] and {x["status"] for x in r["robots"]} == {"shutdown"}
    logs = [text for _, _, _, text in out.logs]
    assert any("coordinator restarted" in text for text in logs)


@needs_shared
def test_a_stolen_identity_cannot_get_a_robot_out_of_contact_counted_dead():
    """Found by the campaign (SubT max=10, seed 9): the thief's commit named R4 dead while R4
    was out of contact; a vanished token was taken for evidence, and R4 was recalled."""
    mine = load_mine(SUBT / "tunnel_circuit_practice_01.dot")
    faults = [schedule.parse("byzantine:R4:at=33.52"),
              schedule.parse("cut:R3+R4:at=47.143,for=7.841")]
    out = _run(mine, "visibility:max=10", seed=9, faults=faults, scale=0.1)
    assert invariants.check(out, mine, 1) == []
    assert {x["status"] for x in out.report["robots"]} == {"shutdown"}


def test_a_robots_results_reach_base_through_another_robot_before_it_is_overdue():
    """Store and forward: R4 inspects t0006-t0008 out of range of base, meets R1 out there
    and is killed; R1 carries R4's signed results home (R4 never reaches base again). They
    are stored, relayed by R1, long before R4 is overdue, and nobody inspects them again."""
    out = _run(TUNNEL, "visibility:max=5", faults=[parse_fault("kill:R4:after=3")])
    r = out.report
    assert invariants.check(out, TUNNEL, 1) == []
    assert r["complete"] and not r["missed"]
    assert {x["id"]: x["status"] for x in r["robots"]}["R4"] == "dead"
    due = due_at(out.plan_t, out.adopted[1]["R1"]["R4"], 1, SCALE)
    relayed = {text.split()[2]: t for t, node, _, text in out.logs
               if node == "coordinator" and "(relayed by R1: R4 out of contact)" in text}
    assert set(relayed) == {"t0006", "t0007", "t0008"}
    assert max(relayed.values()) < due - 30.0  # at base, not waiting for R4's due time
    for room in relayed:
        assert r["rooms"][room]["inspected_by"] == ["R4"]  # counted: R4's, once
    assert _beyond(TUNNEL, 5.0) >= set(relayed)  # inspected out of range of base


def test_full_comms_relays_only_the_dead_robots_results():
    """Under --comms full nothing is forwarded for a robot not seen dead (as before)."""
    out = simulate(SimSpec(mine=TUNNEL, robots=4), [parse_fault("kill:R4:after=3")], seed=1,
                   keep_log=True)
    assert not any("out of contact)" in text for _, _, _, text in out.logs)


class _Forgets(MemoryStore):
    """A robot store that gives nothing back on restart (the robot before issue 15)."""

    def load(self) -> dict[str, bytes]:
        return {}


def test_a_robot_restarted_out_of_contact_goes_on_with_what_its_store_kept():
    """R1 restarts out of range of base with results not acknowledged yet: it takes its plan,
    its place and those results back from its durable store, and neither re-inspects nor
    loses a room. The same restart with a store that forgets: R1 starts its walk again."""
    restart = schedule.parse("restart:R1:at=12")
    out = _run(TUNNEL, "visibility:max=5", faults=[restart])
    r = out.report
    assert invariants.check(out, TUNNEL, 1) == []
    assert r["complete"] and not r["duplicates"]
    assert {x["status"] for x in r["robots"]} == {"shutdown"}
    (back,) = [text for _, node, _, text in out.logs if node == "R1" and "restarted" in text]
    assert "step 12" in back and "(8 not acknowledged yet)" in back
    r1 = [x for x in r["robots"] if x["id"] == "R1"][0]["inspected"]
    assert len(r1) == len(set(r1)) and all(r["rooms"][room]["inspected_by"] == ["R1"]
                                           for room in r1)

    def forget(world) -> None:
        world.stores["R1"] = _Forgets()

    spec = SimSpec(mine=TUNNEL, robots=4, comms=parse_comms("visibility:max=5"),
                   time_scale=SCALE)
    amnesic = simulate(spec, [restart], seed=1, keep_log=True, extra=forget)
    again = [text for _, node, _, text in amnesic.logs if node == "R1"
             and text.startswith(f"inspected {r1[0]} ")]
    assert len(again) == 2 and amnesic.end_s > out.end_s + 5.0  # its walk done twice
