"""`qlacs sim --comms visibility` (issue 15, first step): every message and liveliness token
follows the radio model. Deterministic, and robots out of range of the base station are really
cut off (and carry on: `test_sim_contact`)."""

from __future__ import annotations

import subprocess
import sys

from conftest import REPO, SUBT, needs_shared

from deploy.sim import invariants
from deploy.sim.mission import SimSpec, simulate
from qlacs_kernel.comms import Radios, parse_comms
from qlacs_kernel.mine_gen import generate_mine
from qlacs_kernel.mine_io import load_mine

MINE = load_mine("2ee")
TUNNEL = generate_mine(kind="tunnel", rooms=30, exits=1, seed=3)  # 15.8 deep from the outside


def _run(mine, comms: str, robots: int = 3, seed: int = 1, faults=()):
    spec = SimSpec(mine=mine, robots=robots, comms=parse_comms(comms))
    return simulate(spec, list(faults), seed=seed, keep_log=True)


def _at(line: str) -> float:
    return float(line.split(" ", 1)[0])


def test_a_visibility_mission_is_deterministic_and_not_the_full_one():
    a, b = _run(MINE, "visibility:max=1"), _run(MINE, "visibility:max=1")
    assert a.digest == b.digest and a.log == b.log
    assert a.digest != _run(MINE, "visibility:max=2").digest
    assert a.digest != simulate(SimSpec(mine=MINE, robots=3), [], seed=1).digest


def test_every_radio_in_range_is_todays_mission():
    out = _run(MINE, "visibility:max=100")  # 2EE's farthest room is 4 from the outside
    r = out.report
    assert invariants.check(out, MINE, 1) == []
    assert r["complete"] and r["makespan"] == 7 and not r["duplicates"]
    assert {x["status"] for x in r["robots"]} == {"shutdown"}
    assert out.comms == {"relays": [], "out_of_contact_s": {}}


def test_robots_out_of_range_of_base_are_cut_off_after_a_lease():
    """On a tunnel deeper than the range, robots beyond it stop reaching the coordinator: it
    sees their tokens go no sooner than 76 % of a lease after the radio split. Out of contact
    is not dead (`test_sim_contact`): they are never declared dead for it."""
    out = _run(TUNNEL, "visibility:max=5")
    r = out.report
    splits = [x for x in out.log if " radio " in x and "|" in x]
    assert splits, "no radio split"
    first = _at(splits[0])
    downs = [x for x in out.log if x.split(" ")[1:3] == ["coordinator", "sees"]
             and "/alive/robot/" in x and x.endswith(" down")]
    assert downs and all(_at(x) >= first + 0.76 for x in downs)  # lease 1 s, 76-95 %
    assert {x["status"] for x in r["robots"]} == {"shutdown"} and r["complete"]
    assert all(t > 0.76 for t in out.comms["out_of_contact_s"].values())
    # The sensors process has no radio (it is each robot's own instruments): a robot cut off
    # still reads its sensors, never taking a cut for a failed sensor.
    assert not [text for _, _, _, text in out.logs if "no valid reply" in text]
    assert invariants.check(out, TUNNEL, 1) == []


def test_a_cut_shorter_than_a_lease_kills_nobody():
    """On 2EE with max=1 only F and C hear the outside: a robot one room further is cut off
    for a few tenths of a second, less than a lease, so nobody sees its token go."""
    out = _run(MINE, "visibility:max=1")
    r = out.report
    assert [x for x in out.log if " radio " in x and "|" in x]
    assert 0 < max(out.comms["out_of_contact_s"].values()) < 0.76
    assert r["complete"] and {x["status"] for x in r["robots"]} == {"shutdown"}
    assert invariants.check(out, MINE, 1) == []


def test_nothing_crosses_between_components():
    """Every message that reaches a process came from one in its mesh component, as the model
    computes it from the robots' rooms at that instant (worked out here on its own, from the
    cores, not from the world's labels)."""
    radios = Radios(MINE, 1.0)
    seen = {"delivered": 0, "wrong": [], "dropped": 0}

    def spy(world):
        arrive = world._arrive

        def checked(name, event, src):
            at = {"base": MINE.outside}
            at.update({f"relay{k}": room for k, (_, room, _) in enumerate(world.air.relays)})
            for n in world.nodes.values():
                if n.role == "robot" and n.state in ("up", "frozen"):
                    at[n.name] = n.core.run.path[-1] if n.core.run.path else n.core.entrance
            comps = radios.components(at)
            here = [comps.get(x if x in at else "base") for x in (name, src)]
            if None in here or world.nodes[name].state not in ("up", "frozen"):
                return arrive(name, event, src)
            if here[0] == here[1]:
                seen["delivered"] += 1
            else:
                seen["dropped"] += 1
                if world.links.connected(src, name):  # the world would deliver it
                    seen["wrong"].append((world.now, src, name))
            return arrive(name, event, src)

        world._arrive = checked

    spec = SimSpec(mine=MINE, robots=3, comms=parse_comms("visibility:max=1"))
    simulate(spec, [], seed=1, extra=spy)
    assert seen["delivered"] > 0 and seen["dropped"] > 0  # messages flew, some into a cut
    assert seen["wrong"] == []


@needs_shared
def test_relays_go_down_in_a_chain_back_to_base_on_a_subt_tunnel():
    mine = load_mine(SUBT / "tunnel_circuit_practice_01.dot")
    out = _run(mine, "visibility:max=10,relays=3", robots=4)
    assert out.digest == _run(mine, "visibility:max=10,relays=3", robots=4).digest
    relays = out.comms["relays"]
    radios = Radios(mine, 10.0)
    assert relays and all(sum(1 for x in relays if x[0] == rid) <= 3 for rid in "R1 R2 R3 R4")
    for k, (_, room, _) in enumerate(relays):  # each in contact with base through the earlier
        assert radios.reaches_base(room, [x[1] for x in relays[:k]])
    assert sum(f" drops a relay in {room}" in line for line in out.log
               for _, room, _ in relays) >= len(relays)


def test_a_generated_tunnel_mission_with_visibility_runs_to_its_end():
    out = _run(TUNNEL, "visibility:max=20", robots=4)
    assert out.ended and out.report is not None


def test_qlacs_sim_takes_comms_and_run_refuses_fading_without_coordinates_in_one_line(dot_mine):
    def qlacs(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "deploy", *args], capture_output=True,
                              text=True, timeout=120, cwd=REPO, stdin=subprocess.DEVNULL)

    ok = qlacs("sim", "--robots", "3", "--faults", "none", "--comms", "visibility:max=100")
    assert ok.returncode == 0 and "1 complete" in ok.stdout
    bad = qlacs("sim", "--comms", "visibility:max=x")
    assert bad.returncode == 2
    assert bad.stderr.strip() == ("qlacs: error: --comms 'visibility:max=x': max needs a "
                                  "number, got 'x'")
    # qlacs run takes visibility, relays and fading (tests/test_radio_net.py); fading needs a
    # mine with coordinates, which a SubT .dot map has not:
    real = qlacs("run", "--comms", "visibility:fading=on", "--time-scale", "0", "--mine",
                 str(dot_mine))
    assert real.returncode == 2 and "has no coordinates" in real.stderr
    assert len(real.stderr.strip().splitlines()) == 1
