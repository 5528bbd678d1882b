"""`qlacs sim --comms visibility:...,fading=on` (issue 15): SubT's log-normal fading loses
messages on the simulated radio, deterministically, and the fleet still completes with every
invariant kept; with the flag off nothing changes."""

from __future__ import annotations

from tunnel_sim import TUNNEL

from deploy.sim import campaign as camp
from deploy.sim.mission import SimSpec, simulate
from qlacs_kernel.comms import parse_comms

FADING = "visibility:max=10,fading=on"


def _spec(comms: str) -> SimSpec:
    return SimSpec(mine=TUNNEL, robots=4, comms=parse_comms(comms))


def test_fading_is_deterministic_loses_messages_and_is_off_by_default():
    a = simulate(_spec(FADING), [], seed=1)
    b = simulate(_spec(FADING), [], seed=1)
    plain = simulate(_spec("visibility:max=10"), [], seed=1)
    assert a.digest == b.digest and a.comms == b.comms
    assert a.comms["faded"] > 0 and a.digest != plain.digest
    assert "faded" not in plain.comms  # off: the outcome (and its hash) as before
    assert simulate(_spec("visibility:max=10,fading=off"), [], seed=1).digest == plain.digest
    assert a.digest != simulate(_spec(FADING), [], seed=2).digest


def test_more_metres_a_unit_keep_robots_out_of_contact_longer():
    """The same tunnel stretched (10, 20 and 40 m between neighbouring rooms): more hops fall
    below the noise floor and break as cuts, so the robots spend longer out of contact with
    base. (The count of lost messages is not monotone: what is cut off sends nothing.)"""
    away = [sum(simulate(_spec(f"visibility:max=10,fading={m}"), [], seed=1)
                .comms["out_of_contact_s"].values()) for m in (10, 20, 40)]
    plain = sum(simulate(_spec("visibility:max=10"), [], seed=1).comms["out_of_contact_s"]
                .values())
    assert plain < away[0] < away[1] < away[2]


def test_a_fading_campaign_keeps_every_invariant_and_counts_what_it_lost():
    """Random kills, pauses, sensor faults and a thief, seeds 1-6, on the 30-room tunnel: every
    run complete, no invariant broken (fading counts as a lossy network, like --net loss),
    and the summary says how many deliveries the fading dropped."""
    c = camp.Campaign(spec=_spec(FADING), runs=6, seed=1, faults="random", horizon_s=20.0)
    results = [camp.run_one(c, seed) for seed in range(1, 7)]
    assert [r.violations for r in results] == [[]] * 6
    assert all(r.complete for r in results) and all(r.faded > 0 for r in results)
    s = camp.summary(c, results, 0.0)
    assert s["faded"] == sum(r.faded for r in results) and s["violations"] == 0
    off = camp.Campaign(spec=_spec("visibility:max=10"), runs=1, seed=1, faults="none")
    assert "faded" not in camp.summary(off, [camp.run_one(off, 1)], 0.0)
