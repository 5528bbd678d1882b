"""The robot's sans-IO core driven by hand, event by event, without a process or a bus: it
joins, travels in the time it is given, waits for a robot with an earlier visit, reads both
sensors at once and retries the silent one, suspects itself after a freeze, takes a plan that
left it out in the middle of a reading, and never asks to be woken at a time already past."""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO

from coordinator.routes import make_plan
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.fleet import resolve_entrances
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine_io import load_mine
from robot_agent.core import RobotCore
from robot_agent.state import RobotSettings
from sensor_sim.core import SensorsCore

MINE = load_mine("2ee")
K = Keys("m1")


def plan_message(robots: list[str], epoch: int = 1, dead: list[str] | None = None,
                 routes: dict | None = None) -> bytes:
    plan = make_plan(MINE, resolve_entrances(MINE, robots), "minmax", 1)
    walks = routes or {r: [[room, cost] for room, cost in plan.walks[r]] for r in robots}
    msg = p.Plan(epoch=epoch, planner="minmax", seed=1, mine=MINE.name, outside="H",
                 rooms=list(MINE.rooms), routes=walks, makespan=plan.makespan,
                 lower_bound=plan.lower_bound, planning_time_s=0.0, dead=dead or [],
                 by="coordinator", edges=[list(e) for e in MINE.edges], exits=list(MINE.exits))
    return COORDINATOR.encode(msg, 0.0)


#: One sender's encoder for every message a test sends as it: a receiver drops a sequence
#: number it has heard (the network's duplicate).
COORDINATOR = p.Encoder("coordinator")


class Robot:
    """One core, the time, and what it last asked for; sensors answered by the real core."""

    def __init__(self, rid: str = "R1", **kw) -> None:
        self.core = RobotCore(RobotSettings(robot=rid, mission="m1", **kw))
        self.now = 0.0
        self.sensors = SensorsCore("m1", MINE, seed=1)
        self.sensors.start(0.0)
        self.out = self.core.start(self.now)

    def feed(self, event, at: float | None = None) -> list:
        self.now = self.now if at is None else at
        self.out = self.core.handle(event, self.now)
        wake = self.core.wake_at
        assert wake is None or wake > self.now, "asked to be woken at a time already past"
        return self.out

    def queries(self, what: str = "sensor") -> list[fx.Query]:
        return [a for a in self.out if isinstance(a, fx.Query) and a.tag.startswith(what)]

    def answer(self, q: fx.Query) -> None:
        """The sensors core answers the query, then the query ends."""
        asked = self.sensors.handle(fx.Asked(1, q.key, dict(q.params)), self.now)
        for a in asked:
            if isinstance(a, fx.Answer):
                self.feed(fx.Reply(q.tag, a.key, a.payload))
        self.feed(fx.QueryDone(q.tag))

    def puts(self, tag: str) -> list[p.Message]:
        out = []
        for a in self.out:
            if isinstance(a, fx.Put):
                msg = p.decode(a.payload).msg
                if msg.TAG == tag:
                    out.append(msg)
        return out


def test_it_declares_subscribes_and_announces_itself_until_a_plan_comes():
    r = Robot()
    kinds = {type(a) for a in r.out}
    assert {fx.Declare, fx.Subscribe, fx.Watch, fx.Offer} <= kinds
    assert r.puts("robot.state")[0].status == "waiting"
    assert r.queries("plan")  # it asks the coordinator too, in case it came late
    assert r.core.wake_at == 0.25  # and again in a quarter of a second
    r.feed(fx.Wake(), at=61.0)
    assert any(isinstance(a, fx.Exit) and a.code == 1 for a in r.out)  # no plan in 60 s


def test_only_its_states_go_out_as_latest_which_the_bus_may_drop_under_congestion():
    """A state supersedes the ones before it: its put may be dropped by a link too slow to
    take it (`fx.Put.latest`, Zenoh's DROP); results, claims and the rest must not be."""
    r = Robot("R2", time_scale=2.0)
    seen = list(r.out)
    seen += r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    rc, tg = r.queries()
    r.answer(rc)
    r.answer(tg)
    seen += r.out
    seen += r.feed(fx.Wake(), at=r.core.s.state_every_s + 1.0)
    puts = [a for a in seen if isinstance(a, fx.Put)]
    tags = {(p.decode(a.payload).msg.TAG, a.latest) for a in puts}
    assert ("robot.state", True) in tags and ("robot.inspected", False) in tags
    assert all(latest == (tag == "robot.state") for tag, latest in tags)


def test_a_commit_may_be_dropped_and_goes_out_again_less_often_on_a_loaded_host():
    """Issue 16, 128 robots: 127 survivors re-sent their commits every half second with
    BLOCK, and the rendezvous, stuck on the coordinator's full queue, closed its link. A
    commit goes out again until its round closes, so it may be dropped; and like everything a
    robot repeats unasked, the longer the lease (more robots per core), the less often."""
    for lease_ms, every in ((1000, 0.5), (16000, 8.0)):
        r = Robot("R2", lease_ms=lease_ms)
        for key in (K.alive("sensors", "sensors"), K.alive("coordinator", "main"),
                    K.alive("robot", "R1")):
            r.feed(fx.Liveliness(key, True))
        r.feed(fx.Received(K.plan, plan_message(["R1", "R2", "R3"])))
        for q in r.queries():  # its first room read: a round waits for a reading to end
            r.answer(q)
        r.feed(fx.Liveliness(K.alive("robot", "R1"), False), at=0.1)
        sent = [0.1]
        commit = [a for a in r.out if isinstance(a, fx.Put)
                  and p.decode(a.payload).msg.TAG == "robot.commit"]
        assert commit and all(a.latest for a in commit), lease_ms
        while r.now < 20.0:
            r.feed(fx.Wake(), at=min(r.core.wake_at, 20.0))
            if r.puts("robot.commit"):
                sent.append(r.now)
        gaps = {round(b - a, 6) for a, b in zip(sent, sent[1:])}
        assert gaps == {every}, (lease_ms, gaps)


def test_a_delayed_put_keeps_whether_it_may_be_dropped():
    from qlacs_kernel.auth import Auth
    from robot_agent.outbox import Outbox

    out = Outbox("R1", 0.0, Auth("m1"))
    out.fault(p.Fault(target="R1", action="delay", params={"for": 5.0, "by": 1.0}), 0.0)
    out.put("state", b"s", 0.5, latest=True)
    out.put("event", b"e", 0.5)
    assert not out.take()
    out.flush_due(1.5)
    assert [(a.key, a.latest) for a in out.take()] == [("state", True), ("event", False)]


def test_it_inspects_its_first_room_and_travels_in_the_time_it_is_given():
    r = Robot("R2", time_scale=2.0)
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    (claim,) = r.puts("robot.claimed")
    assert claim.room == "C"  # R2 starts at C
    rc, tg = r.queries()
    assert {rc.key, tg.key} == {K.sensor("C", "rc"), K.sensor("C", "tg")}  # both at once
    r.answer(rc)
    assert not r.puts("robot.inspected")
    r.answer(tg)
    (done,) = r.puts("robot.inspected")
    assert done.room == "C" and done.verdict == "safe"
    assert r.core.wake_at <= 2.0  # the next room, B, is one cost unit (2 s) away
    r.feed(fx.Wake(), at=1.9)
    assert not r.puts("robot.claimed")
    r.feed(fx.Wake(), at=2.0)
    assert r.puts("robot.claimed")[0].room == "B"


def test_a_silent_sensor_is_asked_again_and_a_reading_stays_whole():
    r = Robot("R2")
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    rc, tg = r.queries()
    r.answer(tg)
    r.feed(fx.QueryDone(rc.tag))  # rc said nothing: does anyone answer at all?
    probes = r.queries("reach")
    assert len(probes) == 2
    r.feed(fx.Reply(probes[0].tag, K.plan, b"x"))
    for q in probes:
        r.feed(fx.QueryDone(q.tag))
    (again,) = r.queries()
    assert again.key == K.sensor("C", "rc")
    r.answer(again)
    assert r.puts("robot.inspected")[0].verdict == "safe"


def test_a_robot_that_hears_others_while_no_one_answers_its_probe_is_not_cut_off():
    """64 robots on two cores (issue 16): sensor replies and the probe's answers came late,
    messages still came, and a robot called itself cut off. Heard is not cut off; and the
    silent sensor is asked again with twice the wait, up to the lease."""
    r = Robot("R2", lease_ms=4000)
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    rc, tg = r.queries()
    assert rc.timeout_s == 1.0
    r.answer(tg)
    r.feed(fx.QueryDone(rc.tag), at=1.0)
    probes = r.queries("reach")
    state = p.RobotState(robot="R1", pid=1, entrance="F", status="moving", epoch=1, room="F",
                         step=1, cost=0.0, inspected=["F"], ignored=[], q={"F": {"inspect": 50.0}})
    r.feed(fx.Received(K.robot_state("R1"), p.Encoder("R1").encode(state, 1.0)), at=2.0)
    for q in probes:  # neither the coordinator nor a robot answered within the lease
        r.feed(fx.QueryDone(q.tag), at=5.0)
    assert not r.core.cut_off
    (again,) = r.queries()
    assert again.key == K.sensor("C", "rc") and again.timeout_s == 2.0
    r.answer(again)
    assert r.puts("robot.inspected")[0].verdict == "safe"
    # Without anyone heard, the same silence is a cut link.
    r = Robot("R2", lease_ms=4000)
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    rc, tg = r.queries()
    r.answer(tg)
    r.feed(fx.QueryDone(rc.tag), at=1.0)
    for q in r.queries("reach"):
        r.feed(fx.QueryDone(q.tag), at=5.0)
    assert r.core.cut_off


def test_a_robot_waits_for_a_robot_with_an_earlier_visit_of_its_room():
    r = Robot("R3")  # R1 and R3 both start at F; R1's visit (cost 0, R1) comes first
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2", "R3"])))
    assert not r.puts("robot.claimed")
    ignored = p.RoomInspected(robot="R1", room="F", epoch=1, step=0, cost=0.0, verdict="safe",
                              reasons=[], readings={}, q=50.0)
    r.feed(fx.Received(K.robot_event("R1"), p.Encoder("R1").encode(ignored, 0.0)))
    assert r.puts("robot.ignored")[0].room == "F"  # R1 inspected it: R3 goes on


def test_after_a_freeze_it_decides_nothing_and_doubts_deaths():
    r = Robot("R2", time_scale=1.0)
    # The sensors are up: alone without them, it would find itself cut off instead.
    r.feed(fx.Liveliness(K.alive("sensors", "sensors"), True))
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    for q in r.queries():
        r.answer(q)
    r.feed(fx.Resumed(3.0), at=4.0)
    assert r.queries("plan")  # it looks for what the others planned meanwhile
    r.feed(fx.Liveliness(K.alive("robot", "R1"), False))
    assert "R1" not in r.core.brain.dead  # doubted until the check
    r.feed(fx.Wake(), at=4.5)
    assert not r.puts("robot.claimed")  # nothing decided while in doubt
    r.feed(fx.Wake(), at=6.1)
    (check,) = r.queries("alive")
    assert check.liveliness
    r.feed(fx.Reply(check.tag, K.alive("robot", "R2"), b""))
    r.feed(fx.QueryDone(check.tag))
    assert "R1" in r.core.brain.dead and not r.core.suspect_until


def test_a_plan_that_leaves_it_out_in_the_middle_of_a_reading_is_taken():
    """Regression (found by the simulator): a plan adopted while the robot read its room's
    sensors had no route for it, and the end of the reading crashed the core."""
    r = Robot("R2")
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    rc, tg = r.queries()
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"], epoch=2, dead=["R2"], routes={
        "R1": [["F", 0.0], ["H", 1.0]]})))
    r.answer(rc)
    r.answer(tg)
    (done,) = r.puts("robot.inspected")  # the reading is real: reported all the same
    assert done.room == "C"
    assert r.core.run.recalled
    assert r.puts("robot.shutdown")[0].status == "recalled"


def _commit_naming_r2_dead(r: Robot, seen_r2: bool) -> None:
    """R3 of three: R1's commit names R2 dead and is re-sent every half second, as robots
    do; R3 saw R1's token, and R2's only if `seen_r2`."""
    r.feed(fx.Liveliness(K.alive("sensors", "sensors"), True))
    r.feed(fx.Liveliness(K.alive("coordinator", "main"), True))
    r.feed(fx.Liveliness(K.alive("robot", "R1"), True))
    if seen_r2:
        r.feed(fx.Liveliness(K.alive("robot", "R2"), True))
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2", "R3"])))
    commit = p.ReplanCommit(robot="R1", base_epoch=1, dead=["R2"], step=1, room="G",
                            cost=1.0, inspected=["F"], detected={"R2": 0.0})
    r1 = p.Encoder("R1")
    for i in range(14):  # 0.5 s apart: 6.5 s, past the hold
        r.feed(fx.Received(K.robot_event("R1"), r1.encode(commit, 0.0)), at=0.1 + 0.5 * i)


def test_a_death_of_a_robot_it_never_saw_is_believed_once_the_hold_is_over():
    """Regression (found by the simulator): R3 joined while R2's token was on its way, R2
    died, and R3 never saw R2 at all. It held R1's commit naming R2 dead; each re-send of the
    commit began the hold again, so it never ended, and the round never closed."""
    r = Robot("R3")
    _commit_naming_r2_dead(r, seen_r2=False)
    assert "R2" in r.core.brain.dead
    assert r.core.brain.round is not None and r.core.brain.round.dead == {"R2"}  # it joins


def test_a_death_of_a_robot_it_sees_alive_is_refused_once_the_hold_is_over():
    r = Robot("R3")
    _commit_naming_r2_dead(r, seen_r2=True)
    assert "R2" not in r.core.brain.dead
    assert any("false-death" in k for k in r.core.rejected.counts), r.core.rejected.counts


def test_the_core_does_no_io():
    """No Zenoh, clock, thread, signal, process or file in the robot's core modules."""
    banned = {"zenoh", "time", "threading", "signal", "subprocess", "os", "socket", "resource",
              "qlacs_kernel.io.bus", "qlacs_kernel.io.shell", "pathlib"}
    core_modules = ["core", "state", "hearing", "reading", "recovery", "duties", "outbox",
                    "plans", "brain", "sensing", "qlearning", "vetting"]
    for name in core_modules:
        tree = ast.parse((REPO / "robot_agent" / f"{name}.py").read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not banned & set(names), (name, names)
    assert (REPO / "robot_agent" / "agent.py").read_text().count("\n") <= 300
    assert Path(REPO / "robot_agent").is_dir()



def test_on_the_simulated_clock_a_state_is_as_late_as_its_stamp():
    """Regression (CI, `test_simclock`): R1 waited outside at 0.3; R3's state listing its
    last room, inspected at 0.5, reached R1 before the tick of 0.5 and before R3's result did
    (each on its own subscription), and R1 shut down stamped 0.3, not 0.5 as in every other
    run of the seed. A state now carries its simulated time, as results do."""
    r = Robot("R1", clock="sim")
    clock = p.Encoder("clock")
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    seq, now = 0, 0.0
    while r.core.run.status != "reserve":
        assert seq < 20, "R1 never reached the outside"
        seq += 1
        r.feed(fx.Received(K.clock_tick, clock.encode(p.ClockTick(now=now, seq=seq), 0.0)))
        for q in r.queries():
            r.answer(q)
        now = round(now + 0.1, 6)
    assert r.puts("robot.state")[-1].t == r.core.sim_now  # its own states carry it too
    outside = r.core.sim_now
    rooms = [room for room in MINE.rooms if room not in r.core.brain.inspected_by]
    state = p.RobotState(
        robot="R2", pid=1, entrance="C", status="moving", epoch=1, room=rooms[-1],
        step=len(r.core.brain.routes["R2"]) - 1, cost=5.0, inspected=rooms, ignored=[],
        q={room: {"inspect": 50.0} for room in rooms}, t=round(outside + 0.2, 6))
    r.feed(fx.Received(K.robot_state("R2"), p.Encoder("R2").encode(state, 0.0)))
    (end,) = r.puts("robot.shutdown")
    assert end.t == state.t > outside
