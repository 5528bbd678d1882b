"""Out of contact is not dead (issue 15, step 2) in `qlacs sim --comms visibility`: a robot
out of range keeps inspecting, is never declared dead, and its results reach base when it is
back; a robot killed out there is re-planned once it is overdue, not before."""

from __future__ import annotations

import pytest
from conftest import SUBT, needs_shared
from tunnel_sim import SCALE, TUNNEL
from tunnel_sim import beyond as _beyond
from tunnel_sim import run as _run

from deploy.sim import invariants, schedule
from deploy.sim.campaign import Campaign
from deploy.sim.campaign import _check as campaign_check
from deploy.sim.mission import WALL0, SimSpec, simulate
from qlacs_kernel.comms import Radios, parse_comms
from qlacs_kernel.defaults import OVERDUE_MARGIN_S, PROMISE_WINDOW_S
from qlacs_kernel.fault_specs import parse_fault
from qlacs_kernel.mine_gen import generate_mine
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.overdue import due_at, next_contact, promised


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
    plan_due = WALL0 + due_at(out.plan_t, walk, 1, SCALE)
    # Its word: the last state it published before its kill (3 s after the plan) says how
    # far it would go before it is back in contact; heard at most a window before it went.
    (away,) = [t for t, who, _, text in out.logs
               if who == "coordinator" and "robot R3 out of contact" in text]
    step = int(next(text for t, who, _, text in out.logs if who == "coordinator"
                    and "robot R3 out of contact" in text).split(" after ")[1].split()[0])
    radios = Radios(TUNNEL, 5.0)
    cost, rooms = next_contact(walk, step, lambda room: radios.reaches_base(room, []),
                               2 * PROMISE_WINDOW_S / SCALE)
    by_word = WALL0 + promised(away - PROMISE_WINDOW_S, cost, rooms, SCALE)
    (failure,) = [f for f in r["failures"] if f["robot"] == "R3"]
    for seen in (failure["detected_at"], failure["replanned_at"],  # neither the coordinator
                 failure.get("robots_detected_at") or by_word):  # nor the survivors
        assert by_word - 1e-6 <= seen <= plan_due + 1e-6  # before it is overdue by its word
        assert seen >= WALL0 + away + OVERDUE_MARGIN_S - 1e-6  # nor a margin after its going
    assert failure["detected_at"] < plan_due - 10.0  # its walk comes back into range earlier
    assert failure["replan_epoch"] >= 2


@needs_shared
def test_a_robot_killed_beyond_its_relays_is_re_planned_by_its_word_not_its_walks_end():
    """SubT's tunnel with relays: R2's walk comes back to its relays long before its end, its
    states say so, and the fleet counts it overdue then (before: 400 s of a 56 s plan)."""
    mine = load_mine(SUBT / "tunnel_circuit_practice_01.dot")
    out = _run(mine, "visibility:max=20,relays=4", faults=[parse_fault("kill:R2:at=30")],
               scale=0.1)
    r = out.report
    assert invariants.check(out, mine, 1) == []
    assert r["complete"] and [x["id"] for x in r["robots"] if x["status"] == "dead"] == ["R2"]
    plan_due = WALL0 + due_at(out.plan_t, out.adopted[1]["R1"]["R2"], 1, 0.1)
    (failure,) = [f for f in r["failures"] if f["robot"] == "R2"]
    assert failure["detected_at"] < plan_due - 100.0
    assert r["wall_time_s"] < 300.0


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


# (what it was, comms, run seed, faults): SubT tunnel, 4 robots, the campaign's mission seed 1.
SUBT_CASES = [
    ("a result put as two robots parted was lost; the next result came before the state, "
     "and the room was taken for undecided and inspected again", "visibility:max=20", 45,
     ["kill:R3:at=38.167"]),
    ("a live robot's state said it inspected a room re-planned after a death, the room "
     "stayed lost for another, which inspected it again", "visibility:max=20", 57,
     ["kill:R4:at=55.49"]),
    ("a sensor round opened in a contact of 0.2 s stood its robot still for 200 s, until "
     "everyone counted everyone overdue", "visibility:max=20", 82,
     ["sensor:23:rc:nan", "kill:R1:at=45.439"]),
    ("a robot ignored a room on the word of one since dead, and another took that ignore "
     "for an inspection", "visibility:max=10", 97, ["kill:R1:at=29.445", "sensor:388:rc:range"]),
    ("a robot deep in the mine counted one waiting at the outside overdue, another one back "
     "counted it stuck since it last saw it, and the re-plan without it lost 94 rooms",
     "visibility:max=10", 985, ["cut:R1:at=27.406,for=7.278", "kill:R3:after=2",
                                "robot-sensor:R1:tg:low:factor=0.08"]),
    ("under full: two robots cut off together re-planned without the third, it without them; "
     "base sided with the third and refused a room only the two had inspected (they never "
     "heard base's plan, which counts them dead: they were not recalled)", "full", 72,
     ["kill:R3:after=3", "cut:R1+R4:at=34.313,for=7.849"]),
    ("base's final ack of a robot (a thief's end) came just after that robot's commit to a "
     "sensor round: another took it for done and led the round without it, two plans for "
     "epoch 3", "visibility:max=10", 502,
     ["byzantine:R1:at=3.836", "robot-sensor:R1:rc:low:factor=0.867", "sensor:4:rc:stuck"]),
    ("a robot left contact as the leader closed a sensor round, and stood still 490 s waiting "
     "for a plan that could not reach it, until the others counted it overdue",
     "visibility:max=20,relays=4", 559, ["robot-sensor:R2:rc:low:factor=0.602"]),
    ("the survivor counted a robot overdue by its later word, which base had not heard; base "
     "held the re-plan, and counted the survivor overdue by the first plan's due time",
     "visibility:max=10", 98, ["kill:R2:after=2", "kill:R4:at=9.852", "kill:R3:after=2"]),
]


# (what it was, comms, run seed, faults): a generated tunnel of 60 rooms, 4 robots, seed 1.
TUNNEL60_CASES = [
    ("a thief that knew only the plans since its theft claimed a room of the first plan at a "
     "step its robot never reached there (the simulator's attacker now knows every plan its "
     "robot followed: that lie is the residual risk, docs/security.md)",
     "visibility:max=5", 502, ["byzantine:R1:at=2.539", "sensor:t0001:rc:stuck"]),
    ("R1 was killed out there and the others shut down before it was overdue: its rooms "
     "were missed (robots that finish now wait at the outside for one out of contact)",
     "visibility:max=10", 136, ["kill:R4:at=5.344", "kill:R1:at=3.445"]),
    ("a restarting coordinator saw the robots' tokens come back (the simulator's own bug), "
     "never heard of them once up, and counted robots at base overdue",
     "visibility:max=5", 58, ["kill:R1:after=1", "kill:coordinator:at=3.738"]),
    # A stolen identity's end, believed while its robot waited at the outside: the re-plan
    # then gave that robot a dead one's rooms, and base ended the mission without them.
    ("a thief's end outlived the plan that gave its robot more work",
     "visibility:max=5", 413, ["kill:R4:after=1", "byzantine:R1:at=5.484"]),
    ("a thief's end, held until its robot's walk was done, was believed the instant the "
     "robot's last state came, before its results: 12 rooms missed",
     "visibility:max=5", 444, ["byzantine:R4:at=1.781", "pause:R4:at=2.59,for=1.329"]),
    ("base's final ack of a robot (a thief's end) made the others drop it from the plan "
     "that had just given it more work: two plans for epoch 3",
     "visibility:max=5", 10, ["byzantine:R1:at=2.857", "kill:R3:after=1"]),
]


def _replayed(mine, case) -> dict:
    """The campaign's run `case` (what it was, comms, run seed, faults) on `mine`, 4 robots,
    mission seed 1, checked as the campaign checks it: no violation (under visibility: no
    healthy robot dead, no duplicate, it ends); its report."""
    _, comms, run_seed, faults = case
    c = Campaign(spec=SimSpec(mine=mine, robots=4, seed=1, comms=parse_comms(comms)), runs=1,
                 seed=run_seed, faults="given", given=tuple(schedule.parse(f) for f in faults))
    out, violations = campaign_check(c, list(c.given), run_seed)
    assert violations == []
    return out.report


@pytest.mark.parametrize("case", TUNNEL60_CASES, ids=[c[0][:40] for c in TUNNEL60_CASES])
def test_a_bug_the_campaign_found_on_a_generated_tunnel_stays_fixed(case):
    report = _replayed(generate_mine(kind="tunnel", rooms=60, exits=1, seed=14), case)
    assert report["complete"] and not report["missed"]


@needs_shared
@pytest.mark.parametrize("case", SUBT_CASES, ids=[c[0][:40] for c in SUBT_CASES])
def test_a_bug_the_campaign_found_out_of_contact_stays_fixed(case):
    assert _replayed(load_mine(SUBT / "tunnel_circuit_practice_01.dot"), case)["complete"]
