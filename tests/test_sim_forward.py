"""Store and forward and the durable robot store (issue 15, step 3) in `qlacs sim --comms
visibility`: a robot's results reach base through another robot, signed by their own robot;
a robot restarted out of contact goes on with what its store kept."""

from __future__ import annotations

from tunnel_sim import SCALE, TUNNEL
from tunnel_sim import beyond as _beyond
from tunnel_sim import run as _run

from deploy.sim import invariants, schedule
from deploy.sim.mission import SimSpec, simulate
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.fault_specs import parse_fault
from qlacs_kernel.overdue import due_at
from robot_agent.store import MemoryStore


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
