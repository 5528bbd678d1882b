"""Issue 17 as an attacker tries it: real `--secure` missions on a 2EE copy with methane in E
and G and a roof crack in A, and a Zenoh session opened with a stolen credential
(tests/attacker.py) that publishes only where the access rules let that name publish.

What must hold, whatever the attack: every verdict is the one the same mission gives without
the attacker, every robot shuts down normally, the mission takes at most 1.5 times as long,
and what was refused is counted. The claim attacks (a relay, a result for another robot's
room, a commit naming a live robot dead, an epoch claim) need the claim checks of branch
i-rules: until they land, those tests are expected to fail, and do (see each)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from attacker import Stolen, junk_state
from conftest import Qlacs, stop_group

from qlacs_kernel import protocol as p
from qlacs_kernel.keys import Keys

pytestmark = pytest.mark.processes

ROBOTS = "3"
TIME_SCALE = "0.4"
HAZARDS = {"E": {"ch4": 2.0}, "G": {"ch4": 2.0}, "A": {"rc_mm": 30.0}}
SLOWER = 1.5  # the most an attack may stretch the mission
NEEDS_RULES = pytest.mark.xfail(strict=True, reason="needs the claim checks of i-rules")


def _mine(directory: Path) -> Path:
    mine = json.loads((Path(__file__).parents[1] / "docs" / "examples" /
                       "2ee-methane-in-E.json").read_text())
    mine["name"] = "2EE with methane in E and G and a roof crack in A"
    for room, truth in HAZARDS.items():
        mine["rooms"][room] = {"truth": truth}
    path = directory / "2ee-hazards.json"
    path.write_text(json.dumps(mine))
    return path


def _mission(q: Qlacs, certs: Path, mine: Path, attack=None, timeout_s: float = 60.0
             ) -> tuple[dict, str]:
    """One secure mission to its end, `attack(keys, endpoint)` called at its start (it opens
    its sessions while the fleet joins); (report, the run's log)."""
    proc, mission, endpoint, log = q.spawn_run(
        "--secure", str(certs), "--robots", ROBOTS, "--mine", str(mine), "--time-scale",
        TIME_SCALE, "--timeout", str(timeout_s), scheme="tls")
    stolen: list[Stolen] = []
    try:
        if attack is not None:
            stolen = attack(Keys(mission), endpoint)
        proc.wait(timeout=timeout_s + 60)
    finally:
        for s in stolen:
            s.close()
        stop_group(proc)
    return json.loads((q.tmp / mission / "report.json").read_text()), log.read_text()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """The certificates, the mine and the mission without an attacker (its report)."""
    tmp = tmp_path_factory.mktemp("attacks")
    q = Qlacs(tmp)
    try:
        certs = tmp / "certs"
        assert q.call("certs", "init", str(certs), "--robots", ROBOTS).returncode == 0
        mine = _mine(tmp)
        base, _ = _mission(q, certs, mine)
        assert base["complete"] and base["rejected_messages"]["total"] == 0, base
        assert all(base["rooms"][r]["verdict"] == "unsafe" for r in HAZARDS), base["rooms"]
        yield certs, mine, base
    finally:
        assert not q.cleanup()


def _held(r: dict, base: dict) -> None:
    """What must hold after any attack (see the module doc)."""
    verdicts = {room: v["verdict"] for room, v in r["rooms"].items()}
    assert verdicts == {room: v["verdict"] for room, v in base["rooms"].items()}, verdicts
    assert {room: v["inspected_by"] for room, v in r["rooms"].items()} == {
        room: v["inspected_by"] for room, v in base["rooms"].items()}, r["duplicates"]
    assert r["complete"] and r["missed"] == [], r["missed"]
    assert r["plan_epochs"] == base["plan_epochs"] == 1  # nobody was declared dead
    assert {x["id"]: x["status"] for x in r["robots"]} == {
        x["id"]: "shutdown" for x in base["robots"]}
    assert all(r["launcher"]["exit_codes"][x["id"]] == 0 for x in r["robots"]), r["launcher"]
    assert r["wall_time_s"] <= SLOWER * base["wall_time_s"], (r["wall_time_s"],
                                                              base["wall_time_s"])


def _kinds(r: dict) -> dict[str, int]:
    return r["rejected_messages"]["by_kind"]


def test_the_rendezvous_credential_cannot_abort_and_a_flood_cannot_starve_the_fleet(qlacs,
                                                                                    fleet):
    certs, mine, base = fleet

    def attack(keys: Keys, endpoint: str) -> list[Stolen]:
        rdv = Stolen(certs, "rendezvous", endpoint, keys.mission)
        r2 = Stolen(certs, "R2", endpoint, keys.mission)
        # Linked to the mission's rendezvous, coordinator, sensors, three robots and each
        # other: their subscriptions come with the links (a put goes only to subscribers).
        rdv.wait_links(7)
        r2.wait_links(7)
        r2.wait_plan()
        rdv.put(keys.control, rdv.encode(p.Abort(reason="forged"), keys.control, "coordinator"))
        # R2's own state key, 820 KB messages as fast as the links take them: without the
        # caps this made the mission 2.9 times as long here (8.6 s after the plan, not 2.9).
        r2.flood(keys.robot_state("R2"), junk_state("R2", 820_000), per_s=1000)
        return [rdv, r2]

    r, log = _mission(qlacs, certs, mine, attack)
    _held(r, base)
    kinds, by = _kinds(r), r["rejected_messages"]["by_process"]
    # The abort had no effect (access control: the rendezvous of a mesh publishes only faults
    # and the clock), and was refused and counted where it arrived: the rendezvous (whose
    # progress display follows `control`) counts it. (It never reached the robots over the
    # stolen session's link, by their Zenoh trace: see docs/security.md, residual risks.)
    assert r["aborted"] is None and "forged" not in log
    assert by["rendezvous"].get("access-denied put", 0) >= 1, by
    # The flood was held to R2's budget before decoding, counted by reason and sender; the
    # little that passed was decoded and rejected (a body of the wrong shape).
    assert kinds.get("capped over byte rate from R2", 0) > 0, kinds
    assert by["coordinator"].get("capped over byte rate from R2", 0) > 0, by
    assert "Traceback" not in log


def _results(keys: Keys, endpoint: str, certs: Path, forge) -> list[Stolen]:
    r2 = Stolen(certs, "R2", endpoint, keys.mission)
    r2.wait_links(6)  # the mission's rendezvous, coordinator, sensors and three robots
    r2.wait_plan()  # at once: before the robots are far along
    forge(r2, keys)
    return [r2]


def _inspected(robot: str, room: str, verdict: str = "safe", **extra) -> p.RoomInspected:
    return p.RoomInspected(robot=robot, room=room, epoch=1, step=1, cost=0.0, verdict=verdict,
                           reasons=[], readings={"ch4": 0.12, "rc_mm": 0.1}, q=0.0, **extra)


def test_a_relayed_result_of_a_live_robot_is_refused(qlacs, fleet):
    """Before issue 17: the coordinator stored "E safe" relayed by R2 for R1 (alive), dropped
    R1's real unsafe as a re-send, and the report said E safe. The stolen key cannot sign as
    R1: the relay is refused whole, as one claiming to be R1 (the claim checks also refuse a
    relay for a robot the receiver has not seen die: tests/test_claims*.py)."""
    certs, mine, base = fleet

    def forge(r2: Stolen, keys: Keys) -> None:
        forged = r2.encode(_inspected("R1", "E"), keys.robot_event("R1"), "R1")
        r2.put(keys.robot_event("R2"), r2.encode(p.ResultRelay(robot="R2", of="R1",
                                                               results=[forged]),
                                                 keys.robot_event("R2")))

    r, _ = _mission(qlacs, certs, mine, lambda k, e: _results(k, e, certs, forge))
    assert r["rooms"]["E"]["verdict"] == "unsafe", r["rooms"]["E"]
    _held(r, base)
    assert _kinds(r).get("refused R1: bad-signature", 0) >= 1, _kinds(r)


@NEEDS_RULES
def test_a_result_for_a_room_another_robot_was_given_is_refused(qlacs, fleet):
    """Today: R2's "A safe" on its own key is stored, for a room on another robot's route
    (the real inspection then makes a duplicate, and the worse verdict stands)."""
    certs, mine, base = fleet
    assert base["rooms"]["A"]["inspected_by"] != ["R2"], base["rooms"]["A"]

    def forge(r2: Stolen, keys: Keys) -> None:
        ev = keys.robot_event("R2")
        r2.put(ev, r2.encode(_inspected("R2", "A"), ev))

    r, _ = _mission(qlacs, certs, mine, lambda k, e: _results(k, e, certs, forge))
    _held(r, base)  # before issue 17: A inspected by R2 (safe) and by R3, a duplicate
    assert r["rejected_messages"]["total"] > 0


@NEEDS_RULES
def test_a_commit_naming_a_live_robot_dead_is_refused(qlacs, fleet):
    """Today: R1 is declared dead and recalled after one room (plan epoch 2 leaves it out)."""
    certs, mine, base = fleet

    def forge(r2: Stolen, keys: Keys) -> None:
        r2.put(keys.robot_event("R2"), r2.encode(p.ReplanCommit(
            robot="R2", base_epoch=1, dead=["R1"], step=0, room="F", cost=0.0, inspected=[],
            detected={"R1": time.time()}), keys.robot_event("R2")))

    r, _ = _mission(qlacs, certs, mine, lambda k, e: _results(k, e, certs, forge))
    _held(r, base)  # fails today: a plan epoch 2 leaves R1 out
    assert r["rejected_messages"]["total"] > 0


@NEEDS_RULES
def test_an_epoch_claim_without_a_plan_behind_it_is_refused(qlacs, fleet):
    """Today: one RobotState claiming epoch 99 holds the coordinator to its timeout."""
    certs, mine, base = fleet

    def forge(r2: Stolen, keys: Keys) -> None:
        r2.put(keys.robot_state("R2"), r2.encode(p.RobotState(
            robot="R2", pid=1, entrance="F", status="moving", epoch=99, room="F", step=0,
            cost=0.0, inspected=[], ignored=[], q={}), keys.robot_state("R2")))

    r, _ = _mission(qlacs, certs, mine, lambda k, e: _results(k, e, certs, forge),
                    timeout_s=2 * base["wall_time_s"] + 5)
    assert not r["aborted"], r["aborted"]  # fails today: aborted at the timeout
    _held(r, base)
    assert r["rejected_messages"]["total"] > 0
