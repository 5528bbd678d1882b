"""A stolen robot identity cannot forge safety (issue 17): each attack found, fed by hand to
the coordinator's and a robot's cores, is refused and counted with its reason; and in the
simulator a Byzantine robot over many seeds breaks no invariant, while a check switched off
is found at once."""

from __future__ import annotations

import pytest
from test_coordinator_core import MINE, ROUTES, WALL0, K, planned, replan_of
from test_robot_core import Robot, plan_message

from deploy.sim import invariants
from deploy.sim.mission import SimSpec, simulate
from deploy.sim.schedule import parse
from qlacs_kernel import claims
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.defaults import CLAIM_HOLD_S, UNREPORTED_WAIT_S


def result(rid: str, room: str, step: int, verdict: str = "safe", ch4: float = 0.12
           ) -> p.RoomInspected:
    return p.RoomInspected(robot=rid, room=room, epoch=1, step=step, cost=float(step),
                           verdict=verdict, reasons=[], readings={"ch4": ch4}, q=50.0)


def _shutdown(rid: str, inspected: list[str]) -> p.RobotShutdown:
    return p.RobotShutdown(robot=rid, pid=1, entrance="C", exit="F", path=["C", "F"],
                           inspected=inspected, ignored=[], cost=1.0, q_values={},
                           rss_bytes=0, learning_bytes=0)


def stored(d, room: str) -> list[str]:
    return [rec.robot for rec in d.core.m.results.get(room, [])]


# -- the coordinator ------------------------------------------------------------------------


def test_a_relay_for_a_robot_alive_is_refused_and_its_real_result_stored(tmp_path):
    """R2 relays an "E safe" signed by R1 while R1 lives: not stored; R1's own `unsafe` is
    stored, not dropped as a re-send; the relay is counted once the hold is over."""
    d = planned(tmp_path)
    step = [x[0] for x in d.core.m.plans[-1].routes["R1"]].index("E")
    forged = p.Encoder("R1").encode(result("R1", "E", step), WALL0)
    d.send("R2", p.ResultRelay(robot="R2", of="R1", results=[forged]))
    assert stored(d, "E") == []
    d.send("R1", result("R1", "E", step, "unsafe", 2.0))
    assert stored(d, "E") == ["R1"]
    d.now = CLAIM_HOLD_S + 1
    d.state("R1", "F", epoch=1, status="moving")
    assert d.core.rejected.get(claims.RELAY_OF_LIVE) == 1


def test_a_relay_of_a_robot_seen_dead_is_stored(tmp_path):
    d = planned(tmp_path)
    step = [x[0] for x in d.core.m.plans[-1].routes["R1"]].index("E")
    real = p.Encoder("R1").encode(result("R1", "E", step), WALL0)
    d.alive("R1", up=False)
    d.send("R2", p.ResultRelay(robot="R2", of="R1", results=[real]))
    assert stored(d, "E") == ["R1"]
    d.send("R1", result("R1", "G", 1))  # on R1's own key, after its death: its thief's
    assert stored(d, "G") == [] and d.core.rejected.get(claims.FROM_DEAD) == 1


def test_a_result_for_a_room_of_another_robots_route_is_refused(tmp_path):
    """R2 says E (R1's room) is safe: refused, counted, not in the report."""
    d = planned(tmp_path)
    for step in range(6):
        d.send("R2", result("R2", "E", step))
    assert stored(d, "E") == [] and d.core.rejected.get(claims.NOT_PLANNED) == 6
    assert d.core.m.report({})["rooms"]["E"]["verdict"] is None


def test_two_different_shutdowns_of_one_robot_wait_only_for_the_rooms_both_list(tmp_path):
    """Its own and its thief's, which cannot be told apart: the second is counted, and the
    mission waits for no room only one of them lists."""
    d = planned(tmp_path)
    walk = [x[0] for x in d.core.m.plans[-1].routes["R2"]]
    d.at_end("R2")
    d.send("R2", _shutdown("R2", walk[:3]))
    d.send("R2", _shutdown("R2", walk[:1]))
    assert d.core.rejected.get(claims.NOT_PLANNED) == 1
    assert d.core.m.robots["R2"].final.inspected == walk[:1]


def test_a_shutdown_listing_rooms_never_reported_holds_the_mission_only_while_robots_are_there(
        tmp_path):
    """R2's account (its thief's, or R2 died before its re-sends arrived) lists three rooms
    no result came for: the mission waits while a robot is up that could send or relay them;
    once every robot has left, it ends (it ran to its timeout before), the account keeps only
    what was stored, and the rest is counted (after a wait: a robot gone may be cut off)."""
    d = planned(tmp_path)
    walk = [x[0] for x in d.core.m.plans[-1].routes["R2"]]
    d.inspected("R2", walk[1])
    d.at_end("R2")
    d.send("R2", _shutdown("R2", walk[1:4]))
    for room in ROUTES["R1"]:
        d.inspected("R1", room)
    d.shutdown("R1", "F")
    d.alive("R2", up=False)
    assert d.core.m.phase == "running"  # R1 is still up: it may relay R2's results
    d.alive("R1", up=False)
    assert d.core.wake_at == d.now + UNREPORTED_WAIT_S  # either may be cut off, and come back
    d.alive("R2", at=d.now + 1.0)
    d.alive("R2", up=False, at=d.now + 1.0)
    assert d.core.m.phase == "running" and d.core.wake_at == d.now + UNREPORTED_WAIT_S
    d.feed(fx.Wake(), at=d.core.wake_at)
    assert d.core.m.phase == "finished"
    assert d.core.m.robots["R2"].final.inspected == [walk[1]]
    assert d.core.rejected.get(claims.UNREPORTED) == 1
    report = d.core.m.report({})
    assert all(report["rooms"][r]["verdict"] is None for r in walk[2:4])


def test_a_safe_result_beside_its_own_unsafe_reading_is_stored_unsafe_and_counted(tmp_path):
    """A thief's result for its own room says "safe" with CH4 2 %: the room reads unsafe, as
    its readings say, the refusal is counted once (re-sends are not), and the entry says do
    not enter."""
    d = planned(tmp_path)
    walk = [x[0] for x in d.core.m.plans[-1].routes["R2"]]
    for _ in range(2):
        d.send("R2", result("R2", walk[1], 1, "safe", 2.0))
    room = d.core.m.report({})["rooms"][walk[1]]
    assert room["verdict"] == "unsafe" and any("(unsafe)" in r for r in room["reasons"])
    assert d.core.rejected.get(claims.UNDERSTATED) == 1
    assert d.core.m.report({})["entry"]["decision"] == "do-not-enter"


def test_a_commit_naming_a_live_robot_dead_is_refused(tmp_path):
    d = planned(tmp_path)
    d.send("R2", p.ReplanCommit(robot="R2", base_epoch=1, dead=["R1"], step=0, room="C",
                                cost=0.0, inspected=[], detected={"R1": WALL0}))
    d.now = CLAIM_HOLD_S + 1
    d.state("R2", "C", epoch=1, status="moving")
    assert d.core.rejected.get(claims.FALSE_DEATH) == 1
    assert d.core.m.failure_entries() == []  # no failure of R1 in the report


def test_a_forged_plan_served_by_a_robot_is_neither_stored_nor_republished(tmp_path):
    d = planned(tmp_path)
    d.alive("R1", up=False)
    (query,) = [a for a in d.state("R2", "C", epoch=2, status="moving")
                if isinstance(a, fx.Query)]
    real = replan_of(d, "R2", ["R1"])
    lies = [p.Plan(**{**{f: getattr(real, f) for f in real.__dataclass_fields__},
                      "routes": {"R2": [["C", 0.0], ["H", 1.0]]}}),  # not what commits give
            p.Plan(**{**{f: getattr(real, f) for f in real.__dataclass_fields__},
                      "commits": []})]  # no commits
    for plan in lies:
        d.feed(fx.Reply(query.tag, K.robot_plan("R2"), p.Encoder("R2").encode(plan, WALL0)))
    acts = d.feed(fx.QueryDone(query.tag))
    assert not [a for a in acts if isinstance(a, fx.Put) and a.key == K.plan]
    assert [x.epoch for x in d.core.m.plans] == [1]
    assert d.core.rejected.get("forged-plan") == 2


def test_an_epoch_claim_without_a_plan_behind_it_holds_nothing(tmp_path):
    """R2 claims epoch 99 and serves epoch 1: the claim is refused, and once every robot is
    out the mission ends (it was held open until the timeout)."""
    d = planned(tmp_path)
    (query,) = [a for a in d.state("R2", "C", epoch=99, status="moving")
                if isinstance(a, fx.Query)]
    d.feed(fx.Reply(query.tag, K.robot_plan("R2"), d.core.plan_payload))
    d.feed(fx.QueryDone(query.tag))
    assert d.core.rejected.get(claims.UNBACKED_EPOCH) == 1
    assert not d.core._plan_behind()
    d.state("R2", "C", epoch=99, status="moving")  # again: it no longer counts
    assert not d.core._plan_behind()


# -- a robot --------------------------------------------------------------------------------


def _robot(rid: str) -> Robot:
    r = Robot(rid)
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2", "R3"])))
    for other in ("R1", "R2", "R3"):
        r.feed(fx.Liveliness(K.alive("robot", other), True))
    return r


#: One encoder per sender: a receiver drops a sequence number it heard (the network's duplicate).
_ENCODERS: dict[str, p.Encoder] = {}


def _from(rid: str, msg: p.Message, stamp: float = 0.0) -> fx.Received:
    key = K.robot_state(rid) if isinstance(msg, p.RobotState) else K.robot_event(rid)
    return fx.Received(key, _ENCODERS.setdefault(rid, p.Encoder(rid)).encode(msg, stamp, key))


def test_a_commit_naming_the_receiver_dead_does_not_recall_it():
    r = _robot("R1")
    walk = r.core.brain.routes["R2"]
    r.feed(_from("R2", p.ReplanCommit(robot="R2", base_epoch=1, dead=["R1", "R3"], step=0,
                                      room=walk[0][0], cost=0.0, inspected=[],
                                      detected={})))
    assert not r.core.brain.declared_dead() and not r.core.run.recalled
    assert r.core.rejected.counts.get(claims.FALSE_DEATH) == 1


def test_a_commit_naming_a_live_robot_dead_opens_no_round():
    r = _robot("R3")
    walk = r.core.brain.routes["R2"]
    r.feed(_from("R2", p.ReplanCommit(robot="R2", base_epoch=1, dead=["R1"], step=0,
                                      room=walk[0][0], cost=0.0, inspected=[],
                                      detected={})))
    assert "R1" not in r.core.brain.dead and r.core.brain.round is None
    r.feed(fx.Wake(), at=CLAIM_HOLD_S + 1)
    assert r.core.rejected.counts.get(claims.FALSE_DEATH) == 1
    assert r.core.brain.round is None and not r.core.brain.commits


def test_a_foreign_result_or_q_value_makes_no_robot_skip_its_own_room():
    """R2's word for a room of R3's route (a result, an ignore with a large Q, a state that
    lists it inspected): R3 still counts the room as nobody's."""
    r = _robot("R3")
    room, _ = r.core.brain.route[1]
    r.feed(_from("R2", result("R2", room, 1)))
    r.feed(_from("R2", p.RoomIgnored(robot="R2", room=room, epoch=1, step=1, cost=1.0,
                                     q=1e6)))
    r.feed(_from("R2", p.RobotState(robot="R2", pid=1, entrance=None, status="moving",
                                    epoch=1, room=None, step=0, cost=0.0, inspected=[room],
                                    ignored=[], q={room: {"inspect": 1e6}})))
    b = r.core.brain
    assert room not in b.inspected_by and b.shared_q.get(room, 0.0) == 0.0
    assert r.core.rejected.counts.get(claims.NOT_PLANNED) == 3


def test_a_robots_states_at_every_step_keep_one_reading_of_its_walks():
    """What a sender's walks say of a state is kept for its newest step only: one set of
    rooms per step of every robot was 5 MB of a robot's peak on a 1,000-room mine."""
    r = _robot("R1")
    walk = r.core.brain.routes["R2"]
    for step in range(len(walk)):
        r.feed(_from("R2", p.RobotState(robot="R2", pid=1, entrance=None, status="moving",
                                        epoch=1, room=walk[step][0], step=step,
                                        cost=walk[step][1], inspected=[], ignored=[], q={})))
    assert len(walk) > 2 and list(r.core._walked_at) == ["R2"]
    assert not r.core.rejected.counts


def test_a_shutdown_ahead_of_its_robot_is_believed_only_once_its_states_catch_up(tmp_path):
    """R2's shutdown while R2's own states put it at step 1 (its thief's, R2 frozen or
    killed): the coordinator does not count R2 out, so R2's death is a death. An honest end
    that came ahead of its last state is taken when it comes again (a robot sends its end
    until acknowledged), or CLAIM_HOLD_S after that state, never at the instant the state
    comes: a thief's was, before its robot's results (G60 max=5 run 444)."""
    d = planned(tmp_path)
    d.state("R2", "C", epoch=1, status="moving", step=1)
    d.send("R2", _shutdown("R2", []))
    assert d.core.m.robots["R2"].final is None and d.core.m.robots["R2"].status == "active"
    d.alive("R2", up=False)
    assert d.core.m.robots["R2"].status == "dead"
    honest = planned(tmp_path / "honest")
    honest.send("R2", _shutdown("R2", []))
    assert honest.core.m.robots["R2"].final is None
    honest.at_end("R2")
    assert honest.core.m.robots["R2"].status == "active"  # held a while yet
    honest.send("R2", _shutdown("R2", []))  # its end again: believed
    assert honest.core.m.robots["R2"].status == "shutdown"
    later = planned(tmp_path / "later")
    later.send("R2", _shutdown("R2", []), at=1.0)
    later.at_end("R2")
    assert later.core.m.robots["R2"].status == "active"
    later.feed(fx.Liveliness(K.alive("robot", "R2"), True), at=1.0 + CLAIM_HOLD_S / 2)
    later.at_end("R2")
    assert later.core.m.robots["R2"].status == "active"
    later.feed(fx.Liveliness(K.alive("robot", "R2"), True), at=1.0 + CLAIM_HOLD_S)
    later.at_end("R2")
    assert later.core.m.robots["R2"].status == "shutdown"


def test_a_shutdown_listing_another_robots_room_makes_no_robot_skip_it():
    """R2 was seen to die; a shutdown on its key (its thief's) takes the death back and lists
    a room of R3's route: R3 would count it inspected. That room is refused and counted; it
    is R3's to do."""
    r = _robot("R3")
    room, _ = r.core.brain.route[1]
    r.feed(fx.Liveliness(K.alive("robot", "R2"), False))
    r.feed(_from("R2", _shutdown("R2", [room])))
    b = r.core.brain
    assert room not in b.inspected_by
    assert r.core.rejected.counts.get(claims.NOT_PLANNED) == 1


# -- the simulator --------------------------------------------------------------------------


def _campaign(runs: int, seed: int = 7) -> list[str]:
    """The violations of `runs` missions with a stolen R2 (seeds seed, seed + 1, ...)."""
    spec, faults = SimSpec(mine=MINE, robots=3), [parse("byzantine:R2:at=0")]
    return [f"{s}: {v}" for s in range(seed, seed + runs)
            for v in invariants.check(simulate(spec, faults, seed=s), MINE, spec.seed)]


def test_a_byzantine_robot_breaks_no_invariant_over_many_seeds():
    assert _campaign(60) == []


@pytest.mark.parametrize("off", ["coordinator", "robots"])
def test_a_check_switched_off_is_found_by_the_simulator(monkeypatch, off):
    """The planted bug: one check disabled, the coordinator's plan rule for results (a forged
    verdict reaches the report) or the robots' intake checks (a robot skips, or is recalled)."""
    from coordinator import claims as cc
    from robot_agent import vetting

    if off == "coordinator":
        monkeypatch.setattr(cc.Claims, "planned", lambda self, *a: True)
        want = "never a forged verdict"
    else:
        monkeypatch.setattr(vetting.Vetting, "vet", lambda self, k, s, msg, *a: (msg, None))
        want = ""
    found = _campaign(40)  # the robots' check: found at seeds 27 and 39 (5 of the first 100)
    assert any(want in v for v in found), found


def test_the_byzantine_fault_parses_like_the_others_and_says_what_is_wrong():
    from deploy.sim.schedule import check
    from qlacs_kernel.errors import ConfigError

    f = parse("byzantine:R2:at=1.5")
    assert (f.action, f.target, f.at, f.label) == ("byzantine", "R2", 1.5, "byzantine:R2:at=1.5")
    for bad, why in (("byzantine:", "name the robot"), ("byzantine:R2:for=1", "takes at")):
        with pytest.raises(ConfigError, match=why):
            parse(bad)
    with pytest.raises(ConfigError, match="'R9' is not a process"):
        check([parse("byzantine:R9")], ["R1", "R2"], list(MINE.rooms))


def _claim(rid: str, room: str, step: int) -> p.RoomClaimed:
    return p.RoomClaimed(robot=rid, room=room, epoch=1, step=step, cost=float(step))


def _state_at(rid: str, step: int, status: str = "shutdown") -> p.RobotState:
    return p.RobotState(robot=rid, pid=1, entrance=None, status=status, epoch=1,
                        room=None, step=step, cost=0.0, inspected=[], ignored=[], q={})


def test_an_end_followed_by_its_robot_at_work_was_not_its_own():
    """G60 max=5 run 413: a thief's end of R1, believed once R1 stood at the end of its walk,
    while R1 waited there in reserve for a robot out of contact; the others led a round
    without R1, R1 led its own, two plans of one epoch. A state put after an end that says
    its robot is at work takes that end back; its real end is believed as ever."""
    r = _robot("R3")
    end = len(r.core.brain.routes["R2"])
    r.feed(_from("R2", _state_at("R2", end, "reserve"), WALL0 + 1.0))
    r.feed(_from("R2", _shutdown("R2", []), WALL0 + 2.0))  # the thief's
    assert "R2" in r.core.brain.done  # (nothing tells it apart yet)
    r.feed(_from("R2", _state_at("R2", end, "reserve"), WALL0 + 3.0))
    assert "R2" not in r.core.brain.done
    r.feed(_from("R2", _shutdown("R2", []), WALL0 + 2.5))  # held back by the network
    assert "R2" not in r.core.brain.done
    r.feed(_from("R2", _state_at("R2", end), WALL0 + 4.0))  # its own: state and end
    r.feed(_from("R2", _shutdown("R2", []), WALL0 + 4.0))
    assert "R2" in r.core.brain.done
    # A thief's end before its robot got there is held, and not believed when it does.
    held = _robot("R3")
    held.feed(_from("R2", _shutdown("R2", []), WALL0 + 2.0))
    held.feed(_from("R2", _state_at("R2", end, "reserve"), WALL0 + 3.0))
    assert "R2" not in held.core.brain.done


@pytest.mark.parametrize("end_at,state,works", [
    (None, (5.0, "moving"), False), (5.0, None, False), (5.0, (4.0, "moving"), False),
    (5.0, (5.0, "moving"), False), (5.0, (6.0, "shutdown"), False),
    (5.0, (6.0, "recalled"), False), (5.0, (6.0, "reserve"), True), (5.0, (6.0, "moving"), True)])
def test_works_after_end(end_at, state, works):
    assert claims.works_after_end(end_at, state) is works


def test_a_shutdown_is_believed_once_its_robot_has_reached_the_end_of_its_walk():
    """R2's shutdown while R2's own messages put it at step 1 of its walk (its thief's, R2
    being frozen or killed): pending, so R2's token vanishing is a death and its rooms are
    re-planned (they were planned for no one). An honest end comes with (before or after)
    the state at the end of its walk: believed."""
    r = _robot("R3")
    walk = [x[0] for x in r.core.brain.routes["R2"]]
    r.feed(_from("R2", _claim("R2", walk[1], 1)))
    r.feed(_from("R2", _shutdown("R2", [])))
    assert "R2" not in r.core.brain.done
    r.feed(fx.Liveliness(K.alive("robot", "R2"), False))
    assert "R2" in r.core.brain.dead
    honest = _robot("R3")
    honest.feed(_from("R2", _shutdown("R2", [])))
    honest.feed(_from("R2", _state_at("R2", len(walk))))
    assert "R2" in honest.core.brain.done


def test_a_forged_end_while_its_robot_is_silent_leaves_no_room_to_no_one(monkeypatch):
    """A thief that forges only R2's shutdown, R2 killed at 0.25 s: over 20 seeds no room is
    missed; believing a shutdown at once (the rule before) misses rooms in some."""
    from deploy.sim import byzantine
    from robot_agent import vetting

    monkeypatch.setattr(byzantine, "KINDS", ("shutdown",))
    spec, faults = SimSpec(mine=MINE, robots=3), [parse("byzantine:R2:at=0"),
                                                 parse("kill:R2:at=0.25")]

    def missed() -> list[str]:
        return [f"{s}: {v}" for s in range(20) for v in invariants.check(
            simulate(spec, faults, seed=s), MINE, spec.seed)]

    assert missed() == []
    monkeypatch.setattr(vetting.Vetting, "heard_end", lambda self, msg: self.brain.heard_done(
        msg.robot, msg.inspected, recalled=msg.status == "recalled"))
    assert any("coverage" in v for v in missed())


def test_a_walk_is_done_once_every_visit_but_the_outside_that_ends_it_is_decided():
    walk = [("C", 0.0), ("B", 1.0), ("H", 2.0), ("A", 3.0), ("F", 4.0), ("H", 5.0)]
    assert not claims.walk_done(walk, 4, "H")  # F undecided
    assert claims.walk_done(walk, 5, "H") and claims.walk_done(walk, 6, "H")
    assert claims.walk_done([], 0, "H")
