"""Every bug the simulator found, replayed from its seed and its shrunk schedule: each broke an
invariant before its fix, and must hold them all now."""

from __future__ import annotations

import io

import pytest
from rich.console import Console

from deploy.render import summary
from deploy.sim import invariants
from deploy.sim.mission import SimSpec, simulate
from deploy.sim.network import LOADED, Profile
from deploy.sim.schedule import parse
from qlacs_kernel.mine_gen import generate_mine
from qlacs_kernel.mine_io import load_mine

MINE = load_mine("2ee")
GRID = generate_mine("grid", 30, 2, 7)

# (what it was, mine, robots, mission seed, time scale, run seed, faults, check)
CASES = [
    ("a restarted coordinator was never woken (the simulator's own bug: a wake-up of the "
     "crashed process stayed pending)", MINE, 3, 7, 0.1, 43,
     ["kill:R2:after=1", "kill:coordinator:at=0.197"], None),
    ("a thawed robot was never woken (the simulator's own bug)", MINE, 3, 7, 0.1, 232,
     ["pause:R3:at=0.168,for=0.799"], None),
    ("survivors left holding a cut-off robot's results that a restarted store never had",
     MINE, 3, 7, 0.1, 69, ["cut:R1:at=0.651,for=3.448", "kill:coordinator:at=0.021"],
     lambda r: r["rooms"]["G"]["inspected_by"] == ["R1"]),
    ("a robot thawed into stale commits computed its own epoch 2 beside the survivors'",
     GRID, 4, 1, 1.0, 38, ["pause:R2:at=1.951,for=3.238", "pause:R1:at=2.185,for=1.375"],
     lambda r: r["plan_disagreements"] == 0),
    ("with messages lost, a dead robot's room was known inspected from its Q-values only, "
     "its result was never stored, and it was planned for no one", MINE, 3, 100, 0.1, 519,
     ["loss:net:p=0.456,at=0.165,for=3.054", "kill:R2:at=0.685"],
     lambda r: r["rooms"]["A"]["inspected_by"]),
    ("the coordinator did not fetch the plan of a robot it counted dead, and waited 300 s for "
     "it", MINE, 3, 100, 0.1, 219,
     ["cut:R3:at=0.329,for=3.715", "pause:R2:at=2.435,for=4.589", "sensor:G:rc:slow"], None),
    ("a result acknowledged while the coordinator lingered was missing from the report",
     MINE, 4, 5000, 0.1, 5505, ["cut:R3+R4:at=0.122,for=2.449"],
     lambda r: "R4" in r["rooms"]["A"]["inspected_by"]),
    ("a plan only two robots had was lost with them (one froze, one died): two epoch-2 plans",
     MINE, 4, 1, 0.1, 4180,
     ["pause:R1:at=0.486,for=1.045", "kill:R3:at=0.476", "kill:R2:at=1.067"],
     lambda r: r["plan_disagreements"] == 0),
    ("robots that had shut down each planned alone when a fifth robot was cut off", GRID, 5,
     1, 0.1, 50200, ["cut:R3+R4:at=1.297,for=3.577", "loss:net:p=0.447,at=0.042,for=1.279"],
     None),
    ("a recalled robot's shutdown took its death back: its rooms were planned for no one",
     MINE, 4, 1, 0.1, 4740, ["pause:R4:at=1.546,for=1.664", "sensor:C:rc:slow"],
     lambda r: not r["missed"]),
    ("a robot that joined while a robot's token was on its way never saw it, refused every "
     "commit naming it dead (each re-send began the hold again), and the round never closed",
     MINE, 3, 1, 0.1, 8, ["kill:R2:after=1"], lambda r: not r["missed"]),
    ("five robots opened and left one re-plan round at the same instant for minutes of CPU "
     "(a robot left a round it was asked to join, then joined when asked again)", GRID, 5, 1,
     0.1, 50089, ["sensor:g0019:tg:range", "drop:R3:at=0.53,for=2.627",
                  "pause:R5:at=1.414,for=3.249"], lambda r: not r["missed"]),
    ("a robot back after it was declared dead sent its last result on its own key: refused, "
     "never settled, and the mission waited for it until the timeout", MINE, 3, 777000, 0.1,
     777661, ["kill:coordinator:at=2.216", "cut:R2+R3:at=0.236,for=1.757"], None),
    ("a stolen identity's shutdown for a robot that died while the coordinator was down: the "
     "restarted coordinator did not count it gone and refused the survivors' plan naming it "
     "dead", MINE, 3, 1, 0.1, 145,
     ["byzantine:R2:at=0", "kill:coordinator:at=0.091", "kill:R2:after=2"], None),
    ("a robot in reserve that its thief's shutdown made done for the others planned a round "
     "alone beside theirs", GRID, 4, 9100, 0.1, 9279,
     ["byzantine:R2:at=0", "cut:R1+R3:at=1.125,for=3.784"], None),
    ("robots that took a thief's shutdown as their robot's end and one that counted it dead "
     "opened rounds on different dead sets, and waited an hour", GRID, 4, 9100, 0.1, 9133,
     ["byzantine:R2:at=0", "sensor:g0002:tg:slow", "kill:R2:at=3.38"], None),
    ("a robot counted dead while cut off came back and shut down: its end, pending until its "
     "states reached its walk's end (which a dead robot's never do), held the others in "
     "reserve an hour (the pending rule as first written)", MINE, 3, 777000, 0.1, 777675,
     ["kill:coordinator:at=1.068", "pause:R3:at=1.082,for=2.014", "cut:R2:at=0.451,for=3.717"],
     None),
    ("a restarted coordinator that never saw a cut robot die refused the survivors' plan, then "
     "a survivor's shutdown listing a room of it, and waited 300 s for it (the shutdown check "
     "as first written)", MINE, 3, 777000, 0.1, 777543,
     ["cut:R2:at=0.332,for=1.125", "kill:coordinator:at=0.081"],
     lambda r: all(x["status"] != "dead" for x in r["robots"] if x["id"] != "R2")),
    ("a cut that healed before anyone but R1 noticed: the others refused R1's commit naming R3 "
     "dead (they saw it alive), and R1 waited in its round for an hour", GRID, 3, 31000, 0.1,
     31303, ["cut:R3:at=0.344,for=0.79"], lambda r: not r["missed"]),
    ("two robots cut, taken back when their tokens came back: a stale commit made one dead "
     "again, and its result, refused while it counted dead, was settled and lost", GRID, 4,
     44000, 0.1, 44067, ["cut:R2+R3:at=0.784,for=1.006", "drop:R4:at=0.522,for=1.143"],
     lambda r: not r["missed"]),
    ("a robot whose cut link healed took the death back, then refused the plan made from its "
     "own commit naming that death, and stayed on the old plan", GRID, 4, 7, 0.1, 923,
     ["kill:R3:after=3", "cut:R1:at=0.527,for=0.9"], lambda r: not r["missed"]),
]



@pytest.mark.parametrize("scale", [0.2, 0.3, 0.5])
def test_a_paused_robot_is_recalled_in_the_report_as_in_its_log(scale):
    """Issue 14: `pause:R3:at=1,for=2` ended before R3 was back (the others finished while it
    was frozen) and the report said `dead`, `recalled: false`, while R3, resumed, recalled
    itself. The coordinator, told of the pause, waits for R3 to come back and hand over."""
    spec = SimSpec(mine=MINE, robots=3, seed=1, time_scale=scale)
    out = simulate(spec, [parse("pause:R3:at=1,for=2")], seed=1)
    assert invariants.check(out, MINE, 1) == []
    r3 = {r["id"]: r for r in out.report["robots"]}["R3"]
    assert (r3["status"], r3["recalled"]) == ("dead", True)
    assert [f["robot"] for f in out.report["failures"]] == ["R3"]
    console = Console(width=200, record=True, file=io.StringIO())
    console.print(summary(out.report))
    text = console.export_text()
    assert "R3 came back after it was declared dead: recalled" in text
    assert "dead, back" in text  # its row in the robots table


LOSSY = Profile.parse("loss=0.05,dup=0.05,reorder=0.1,latency=2,jitter=3")


def test_a_robot_that_missed_the_leaders_plan_fetches_it_rather_than_compute_another():
    """Regression (seed 1046): with messages lost, a survivor heard neither the leader's plan
    nor the coordinator's copy and, once the robots that finished left the round, computed
    another epoch 2 from fewer robots."""
    spec = SimSpec(mine=MINE, robots=5, seed=900, time_scale=0.1, profile=LOSSY)
    faults = [parse("kill:R4:at=0.419"), parse("loss:net:p=0.33,at=0.126,for=4.138")]
    out = simulate(spec, faults, seed=1046)
    assert invariants.check(out, MINE, 900, lossy=True) == []


@pytest.mark.parametrize("case", CASES, ids=[c[0][:40] for c in CASES])
def test_a_bug_the_simulator_found_stays_fixed(case):
    _, mine, robots, seed, scale, run_seed, faults, check = case
    spec = SimSpec(mine=mine, robots=robots, seed=seed, time_scale=scale)
    out = simulate(spec, [parse(f) for f in faults], seed=run_seed)
    assert invariants.check(out, mine, seed) == []
    assert out.end_s < 60.0
    if check is not None:
        assert check(out.report), out.report["rooms"]


# On LOADED, where a dead robot's last result races its death: (what it was, mine, robots,
# mission seed, time scale, run seed, faults).
RACES = [
    ("a dead robot's result reached the store before its death but both survivors after: "
     "they refused it, and R3 inspected C again (CI of 2026-12-18; the store's ack now says "
     "C is done)", MINE, 3, 1, 0.3, 2, ["kill:R2:after=1"]),
    ("R1 heard R2's last result before its death, R3 after; R3 adopted R1's plan, read the "
     "round's commits on the new walks, where C lay ahead of it, took R1's word for nothing "
     "and inspected C again (read on the base plan's walks now)", MINE, 3, 1, 0.3, 5,
     ["kill:coordinator:at=0.005", "kill:R2:after=1"]),
    ("a SIGKILL's notice overtook its token's late declaration: the coordinator saw neither, "
     "counted R2 alive and waited an hour (the simulator's own bug: a token's notices keep "
     "their order now)", MINE, 3, 1, 0.3, 61, ["kill:R2:after=1"]),
    ("R1 inspected g0001, where R3 stood too, and died; R4 heard the result, R3 did not: the "
     "room a commit stands in counts inspected on R4's word, since the dead R1 had it on its "
     "walk (the first fix of run 170 took no other's word there: a duplicate)", GRID, 4, 1,
     0.1, 3, ["kill:R2:after=1", "kill:R1:after=1"]),
    ("a final ack for R2's thief's shutdown reached R2 before it sent its own: R2 took it, "
     "left the moment it was done, and its token's end beat its own shutdown to the "
     "coordinator, which counted it dead (a final ack counts only after our own end now)",
     MINE, 4, 5, 0.1, 239, ["byzantine:R2:at=0", "pause:R4:at=0.525,for=4.852"]),
    ("the thief forged R2's result for F at step 4, no visit of R2 in any plan it knew; the "
     "survivors' plan it had not heard of yet made it R2's own room at R2's own step, a lie "
     "nobody can tell (the invariant's false alarm: such a forgery is the residual risk)",
     MINE, 4, 5, 0.1, 204, ["byzantine:R2:at=0", "pause:R4:at=0.377,for=3.018"]),
    ("R2's thief's commit listed D inspected, the room R4 stood in at its commit point; D "
     "counted as R4's past visit, so the thief's word held it inspected, and R4 walked past "
     "it: D missed (now only a robot outside the round that has D on its walk could have "
     "inspected it)", MINE, 4, 5, 0.1, 170,
     ["byzantine:R2:at=0", "byzantine:R4:at=1.664", "pause:R4:at=0.361,for=2.225",
      "pause:R1:at=2.145,for=2.82"]),
]


@pytest.mark.parametrize("case", RACES, ids=[c[0][:40] for c in RACES])
def test_a_race_on_a_loaded_network_stays_fixed(case):
    _, mine, robots, seed, scale, run_seed, faults = case
    spec = SimSpec(mine=mine, robots=robots, seed=seed, time_scale=scale, profile=LOADED)
    out = simulate(spec, [parse(f) for f in faults], seed=run_seed)
    assert invariants.check(out, mine, seed) == []  # a duplicate too, unless a thief's
    assert not out.report["missed"] and out.end_s < 60.0


def test_a_robot_that_hangs_after_its_shutdown_is_not_waited_for_an_hour():
    """R2 shut down, then its loop hung (its token up) before the store had its result for
    D, which arrived for a plan epoch the coordinator did not hold yet. The coordinator waited
    for that result until the mission's timeout, and refused the others' relays of it (R2
    was not seen dead). Now a robot that shut down owing results is stuck like any other."""
    spec = SimSpec(mine=MINE, robots=4)
    out = simulate(spec, [parse("hang:R2:at=1"), parse("sensor:D:rc:stuck")], seed=1)
    assert invariants.check(out, MINE, spec.seed) == []
    assert out.report["complete"] and out.end_s < 120.0
    assert "D" in {room for x in out.report["robots"] if x["id"] == "R2"
                   for room in x["inspected"]}


def test_a_restarted_coordinator_does_not_ask_a_hung_robot_for_plans_for_ever():
    """The mission was over when the coordinator was killed; restarted, it asked the robots
    for newer plans, and the only one up was hung: no answer, ask again, every second for an
    hour (a mission with a fetch open does not end). It asks again only if a robot says it
    follows a newer plan."""
    spec = SimSpec(mine=MINE, robots=4)
    faults = ["hang:R2:at=1", "kill:R3:after=1", "kill:coordinator:at=2.215"]
    out = simulate(spec, [parse(f) for f in faults], seed=143)
    assert invariants.check(out, MINE, spec.seed) == []
    assert out.report["complete"] and out.end_s < 60.0
