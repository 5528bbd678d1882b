"""Re-plan rounds without a bus: survivors that hold the same commits compute the same plan,
dead sets merge, a room a dead robot claimed but never reported is planned again, and every
room left is on some survivor's new route."""

from __future__ import annotations

import itertools

from coordinator.routes import make_plan
from qlacs_kernel import protocol as p
from qlacs_kernel.fleet import resolve_entrances, robot_ids
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.replan import replan
from qlacs_kernel.round_plan import round_routes
from robot_agent.brain import Brain

MINE = load_mine("2ee")


def _brains(n: int) -> tuple[dict[str, Brain], dict]:
    robots = robot_ids(n)
    plan = make_plan(MINE, resolve_entrances(MINE, robots), "minmax", 1)
    brains = {}
    for r in robots:
        b = Brain(r, outside=MINE.outside)
        b.set_plan(1, plan.walks, rooms=list(MINE.rooms))
        brains[r] = b
    return brains, plan.walks


def _exchange(brains: dict[str, Brain], commits: list[p.ReplanCommit]) -> None:
    for b in brains.values():
        for c in commits:
            if c.robot != b.robot:
                b.heard_commit(c, 1.0)


def test_survivors_compute_the_same_plan_from_the_same_commits():
    brains, walks = _brains(3)
    inspected = {"R1": ["C"], "R2": ["F"]}
    for b in brains.values():
        for r, rooms in inspected.items():
            for room in rooms:
                b.heard_q(r, room, 50.0, inspected=True)
    survivors = {r: brains[r] for r in ("R1", "R2")}
    for b in survivors.values():
        b.heard_dead("R3", 0.5)
        b.heard_progress("R1", 1)
        b.heard_progress("R2", 1)
    assert all(b.needs_round() for b in survivors.values())
    commits = [b.open_round(1, 1.0) for b in survivors.values()]
    _exchange(survivors, commits)
    assert all(b.round_ready() for b in survivors.values())
    plans = [b.compute_round(MINE, 1)[0] for b in survivors.values()]
    assert plans[0] == plans[1]
    new = plans[0]
    assert set(new) == {"R1", "R2"}  # the dead robot is left out
    covered = {room for w in new.values() for room, _ in w} | {"C", "F"}
    assert set(MINE.rooms) <= covered  # every room left is on a survivor's route
    for r, c in zip(survivors, commits):
        assert new[r][: c.step + 1] == walks[r][: c.step + 1]  # history and commit point kept


def test_every_survivor_names_the_same_round_leader_and_it_is_alive():
    brains, _ = _brains(4)
    survivors = {r: brains[r] for r in ("R2", "R3", "R4")}
    for b in survivors.values():
        b.heard_dead("R1", 0.5)
    assert {b.round_leader() for b in survivors.values()} == {"R2"}  # R1, the first, is dead
    for b in survivors.values():
        b.heard_done("R2")  # a robot that shut down computes nothing more
    assert {b.round_leader() for b in survivors.values()} == {"R3"}


def test_a_commit_naming_more_dead_robots_is_believed():
    brains, _ = _brains(4)
    b1, b2 = brains["R1"], brains["R2"]
    b1.heard_dead("R3", 0.1)
    c1 = b1.open_round(0, 0.2)
    b2.heard_dead("R4", 0.1)
    b2.heard_commit(c1, 0.3)
    assert b2.dead == {"R3", "R4"}
    c2 = b2.open_round(0, 0.3)
    b1.heard_commit(c2, 0.4)
    assert b1.dead == {"R3", "R4"}
    assert not b1.round_ready()  # its own commit is for the smaller dead set
    c1 = b1.open_round(0, 0.4)
    b2.heard_commit(c1, 0.5)
    assert b1.round_ready() and b2.round_ready()
    assert b1.compute_round(MINE, 1)[0] == b2.compute_round(MINE, 1)[0]


def test_a_room_claimed_but_not_reported_is_planned_again():
    # The dead robot claimed D (nobody heard an inspection): D must be on a new route.
    brains, _ = _brains(2)
    b = brains["R1"]
    b.heard_dead("R2", 0.0)
    b.open_round(0, 0.0)
    assert b.round_ready()  # alone: its own commit is all it needs
    routes, makespan, bound, _ = b.compute_round(MINE, 1)
    assert {room for room, _ in routes["R1"]} >= set(MINE.rooms)
    assert makespan >= bound


def test_a_robot_learns_it_was_declared_dead():
    brains, _ = _brains(3)
    b1, b3 = brains["R1"], brains["R3"]
    b1.heard_dead("R3", 0.0)
    b3.heard_commit(b1.open_round(0, 0.0), 0.1)
    assert b3.declared_dead()
    assert not b1.declared_dead()


def test_rounds_wait_while_deciding_and_cancel_once_everything_is_inspected():
    brains, walks = _brains(2)
    b = brains["R1"]
    b.heard_dead("R2", 0.0)
    b.open_round(1, 0.0)
    step = 1
    if walks["R1"][step][0] != MINE.outside:
        assert b.next_action(step) is None  # nothing is decided while a round is open
    for room in MINE.rooms:
        b.heard_q("R2", room, 50.0, inspected=True)
    assert b.all_inspected() and not b.needs_round()


def test_replan_is_deterministic_and_covers_every_room():
    rooms = list(MINE.rooms)
    for k in range(1, 4):
        for left in itertools.combinations(rooms, 3):
            starts = {f"R{i + 1}": (rooms[i], float(i)) for i in range(k)}
            a = replan(MINE, starts, list(left), 7)
            b = replan(MINE, dict(reversed(list(starts.items()))), list(reversed(left)), 7)
            assert a.walks == b.walks
            assert set(left) <= {room for w in a.walks.values() for room, _ in w}
            for r, (room, cost) in starts.items():
                assert a.walks[r][0] == (room, cost) and a.walks[r][-1][0] == MINE.outside
            assert a.makespan >= a.lower_bound - 1e-9


def test_a_reserve_robot_outside_goes_back_in():
    result = replan(MINE, {"R1": (MINE.outside, 7.0)}, ["A"], 1)
    walk = result.walks["R1"]
    assert walk[0] == (MINE.outside, 7.0) and walk[-1][0] == MINE.outside
    assert "A" in [room for room, _ in walk]
    idle = replan(MINE, {"R1": (MINE.outside, 7.0)}, [], 1)
    assert idle.walks["R1"] == [(MINE.outside, 7.0)]


def test_robots_counted_dead_while_cut_off_are_alive_again_unless_a_plan_left_them_out():
    """A cut-off robot sees the others vanish one by one; back in contact, those it sees are
    alive: no round for them. One a plan already left out stays out."""
    brains, _ = _brains(3)
    b = brains["R2"]
    b.heard_dead("R1", 0.5)
    b.heard_dead("R3", 0.6)
    assert b.participants() == ["R2"] and b.needs_round()
    b.heard_alive("R1")
    b.heard_alive("R3")
    assert b.participants() == ["R1", "R2", "R3"] and not b.needs_round()
    b.plan_dead.add("R3")
    b.dead.add("R3")
    b.heard_alive("R3")
    assert "R3" in b.dead


def test_a_suspect_sensor_opens_a_round_that_gives_its_rooms_to_the_healthy_robots():
    """Issue 14 section 2: a robot whose gas sensor failed its checks passes the rooms nobody
    cleared; the round gives them, and the room awaiting re-inspection, to the healthy robots
    (all computing the same plan) and walks the suspect robot out."""
    brains, walks = _brains(3)
    first = walks["R1"][0][0]
    bad = p.RoomInspected(robot="R1", room=first, epoch=1, step=0, cost=0.0,
                          verdict="inconclusive", reasons=["gas: failed"], readings={}, q=50.0,
                          untrusted=["tg"])
    for b in brains.values():
        b.heard_inspection(bad)
        b.heard_q("R1", first, 50.0, inspected=True)
        b.heard_progress("R1", 1)
    r1 = brains["R1"]
    assert r1.trust.is_suspect("R1") and r1.healthy() == ["R2", "R3"]
    assert not r1.all_inspected() and first in r1.trust.pending()
    assert all(b.needs_round() for b in brains.values())
    commits = [b.open_round(1, 1.0) for b in brains.values()]
    assert all(c.recheck == [first] and c.suspect == {"R1": {"tg": 0}} for c in commits)
    _exchange(brains, commits)
    plans = [b.compute_round(MINE, 1)[0] for b in brains.values()]
    assert plans[0] == plans[1] == plans[2]
    new = plans[0]
    out = new["R1"][commits[0].step:]
    assert out[-1][0] == MINE.outside  # R1 walks out; every room it passes, it passes
    todo = [room for room in MINE.rooms if room not in brains["R2"].inspected_by] + [first]
    for room in todo:  # every room left, and the one to re-inspect, is a healthy robot's
        assert any(room == x for r, c in zip(("R2", "R3"), commits[1:])
                   for x, _ in new[r][c.step:]), room
    for b in brains.values():
        b.set_plan(2, new)
    assert not any(b.needs_round() for b in brains.values())
    # R1 passes the room it stands in (no Q-value, so the others still inspect it); a healthy
    # robot there does not ignore the room awaiting re-inspection (it waits for R1's visit).
    step = commits[0].step
    assert new["R1"][step][0] == "G" and "G" not in r1.inspected_by
    assert r1.next_action(step) == "pass"
    r1.passed(step)
    assert "G" not in r1.shared_q
    r2 = brains["R2"]
    at = next(i for i, (x, _) in enumerate(new["R2"]) if x == first and i >= commits[1].step)
    r2.heard_progress("R1", len(new["R1"]))
    r2.heard_progress("R3", len(new["R3"]))
    assert r2.next_action(at) == "inspect"
    # Once R2's re-inspection is heard, nobody inspects the room a third time.
    r3 = brains["R3"]
    assert r3.next_action(0) == "inspect"  # (were R3 there before it)
    r3.heard_inspection(p.RoomInspected(robot="R2", room=first, epoch=2, step=at, cost=6.0,
                                        verdict="safe", reasons=[], readings={}, q=50.0,
                                        recheck=True))
    assert first not in r3.trust.pending() and r3.next_action(0) == "ignore"


def test_a_robot_heard_shut_down_after_its_token_vanished_did_not_die():
    """Its token's withdrawal (after its final ack) can be handled before its shutdown, which
    comes on another subscription: the death is taken back, its rooms stay inspected, and no
    round is needed (before, survivors committed re-plans without it and the report listed it
    lost). One a plan already left out stays out."""
    brains, _ = _brains(3)
    b = brains["R2"]
    b.heard_q("R1", "G", 50.0, inspected=True)
    b.heard_dead("R1", 0.5)
    assert "R1" in b.dead and "G" in b.lost and b.needs_round()
    b.heard_done("R1", ["G"])
    assert "R1" not in b.dead and "R1" not in b.detected and "G" not in b.lost
    assert b.inspected_by["G"] == "R1" and not b.needs_round()
    b.plan_dead.add("R3")
    b.dead.add("R3")
    b.heard_done("R3", [])
    assert "R3" in b.dead
    other = brains["R1"]  # one that comes back recalled (its walk not done) stays dead
    other.heard_dead("R2", 1.0)
    other.heard_done("R2", [], recalled=True)
    assert "R2" in other.dead and other.needs_round()


def _dispute(brains: dict[str, Brain], room: str) -> None:
    """R1 and R2 both inspected `room` (a re-plan after a freeze, say), and cannot both be
    right: every robot hears both results."""
    for rid, ch4 in (("R1", 0.12), ("R2", 2.0)):
        msg = p.RoomInspected(robot=rid, room=room, epoch=1, step=0, cost=0.0,
                              verdict="safe" if ch4 < 1 else "unsafe", reasons=[],
                              readings={"rc_mm": 2.0, "ch4": ch4, "o2": 20.9}, q=50.0)
        for b in brains.values():
            b.heard_inspection(msg)
            b.heard_q(rid, room, 50.0, inspected=True)


def _only_r1s(walks: dict) -> str:
    """A room of R1's route no other route passes."""
    return next(x for x, _ in walks["R1"] if x != MINE.outside and not any(
        x == y for r, w in walks.items() if r != "R1" for y, _ in w))


def test_a_disputed_room_goes_to_a_third_robot_and_the_disputants_walk_out():
    brains, walks = _brains(3)
    room = _only_r1s(walks)
    _dispute(brains, room)
    assert all(b.trust.disputants(room) == ("R1", "R2") and not b.trust.suspect
               for b in brains.values())
    # A disputant never re-inspects it.
    assert brains["R1"].next_action(_step(walks["R1"], room)) == "pass"
    assert all(b.needs_round() for b in brains.values())
    commits = [b.open_round(1, 1.0) for b in brains.values()]
    assert all(c.disputed == {room: ["R1", "R2"]} and room in c.recheck for c in commits)
    _exchange(brains, commits)
    asked = _spy(brains["R1"])
    plans = [b.compute_round(MINE, 1)[0] for b in brains.values()]
    assert plans[0] == plans[1] == plans[2]
    assert room in asked["remaining"] and set(asked["starts"]) == {"R3"}  # only R3 plans
    new, by = plans[0], {c.robot: c for c in commits}
    assert any(x == room for x, _ in new["R3"][by["R3"].step:])
    for rid in ("R1", "R2"):  # walked out: what they pass, they do not re-inspect
        assert new[rid][-1][0] == MINE.outside
    for b in brains.values():
        b.set_plan(2, new)
    assert not any(b.needs_round() for b in brains.values())
    # R3's re-inspection decides: R1, which disagrees with it, is suspect; R2 is not.
    r3 = brains["R3"]
    at = next(i for i, (x, _) in enumerate(new["R3"]) if x == room and i >= by["R3"].step)
    for rid in ("R1", "R2"):
        r3.heard_progress(rid, len(new[rid]))
    assert r3.trust.awaits(room) and r3.next_action(at) == "inspect"
    recheck = p.RoomInspected(robot="R3", room=room, epoch=2, step=at, cost=6.0,
                              verdict="unsafe", reasons=[], q=50.0, recheck=True,
                              readings={"rc_mm": 2.0, "ch4": 2.02, "o2": 20.9})
    for b in brains.values():
        b.heard_inspection(recheck)
        assert room not in b.trust.pending() and set(b.trust.suspect) == {"R1"}


def test_with_no_third_robot_a_disputed_room_stays_disputed_and_opens_no_round():
    brains, walks = _brains(2)
    room = _only_r1s(walks)
    _dispute(brains, room)
    for b in brains.values():
        assert room in b.trust.pending() and not b.needs_round()
    assert brains["R1"].next_action(_step(walks["R1"], room)) == "pass"
    # Were a round opened (a death, say), its plan gives the room to neither disputant.
    commits = [b.open_round(1, 1.0) for b in brains.values()]
    _exchange(brains, commits)
    asked = _spy(brains["R1"])
    brains["R1"].compute_round(MINE, 1)
    assert room not in asked["remaining"] and set(asked["starts"]) == {"R1", "R2"}


def _spy(b: Brain) -> dict:
    """What `b`'s rounds ask the re-planner: who plans, which rooms."""
    asked: dict = {}

    def spy(mine, starts, remaining, seed, current=None):
        asked.update(starts=dict(starts), remaining=list(remaining))
        return replan(mine, starts, remaining, seed, current=current)

    b.replanner = spy
    return asked


def _step(walk: list, room: str) -> int:
    return next(i for i, (x, _) in enumerate(walk) if x == room)


def test_round_routes_gives_a_disputed_room_only_to_robots_that_dispute_nothing():
    _, walks = _brains(4)
    rooms = list(MINE.rooms)

    def commits(disputed: dict) -> dict[str, p.ReplanCommit]:
        return {r: p.ReplanCommit(robot=r, base_epoch=1, dead=[], step=1, room=w[1][0],
                                  cost=w[1][1], inspected=rooms, detected={}, recheck=["E"],
                                  disputed=disputed) for r, w in walks.items()}

    asked: dict = {}

    def spy(mine, starts, remaining, seed, current=None):
        asked.update(starts=sorted(starts), remaining=list(remaining))
        return replan(mine, starts, remaining, seed, current=current)

    new, *_ = round_routes(walks, rooms, commits({"E": ["R1", "R2"]}), MINE, 2, spy)
    assert asked == {"starts": ["R3", "R4"], "remaining": ["E"]}
    for r in ("R1", "R2"):  # they walk out from where they committed
        assert new[r][:1] == walks[r][:1] and new[r][-1][0] == MINE.outside
    assert any(x == "E" for r in ("R3", "R4") for x, _ in new[r][1:])
    # Disputes that leave no robot out: everyone plans, no disputed room is planned.
    round_routes(walks, rooms, commits({"E": ["R1", "R2", "R3", "R4"]}), MINE, 2, spy)
    assert asked == {"starts": ["R1", "R2", "R3", "R4"], "remaining": []}


def test_a_commit_holds_inspected_only_its_own_visits_or_what_every_commit_lists():
    """One commit listing every room (a stolen identity's) made the others skip theirs: a
    room counts inspected if its commit's robot has visited it, or if every robot with it
    still ahead lists it too."""
    from qlacs_kernel.round_plan import held_inspected
    walks = {"R1": [("F", 0.0), ("G", 1.0), ("F", 2.0), ("H", 3.0)],
             "R2": [("C", 0.0), ("B", 1.0), ("A", 3.0), ("D", 5.0), ("F", 6.0), ("H", 7.0)]}

    def commit(rid: str, step: int, inspected: list[str]) -> p.ReplanCommit:
        return p.ReplanCommit(robot=rid, base_epoch=1, dead=["R3"], step=step,
                              room=walks[rid][step][0], cost=walks[rid][step][1],
                              inspected=inspected, detected={})

    honest = commit("R1", 1, ["F", "C"])
    liar = commit("R2", 1, ["C", "B", "A", "D", "E", "G", "F"])  # at B: A, D ahead of it
    held = held_inspected({"R1": honest, "R2": liar}, walks)
    # E (dead R3's) is ahead of no one: a survivor's word; B (where R2 stands), A, D are
    # ahead of R2, which lists them: its own word. G is where R1 stands, undecided, and R1
    # does not list it: R2's word is not enough (run 170: a thief's commit made R4 walk past
    # the room it stood in).
    assert held == {"C": "R1", "F": "R1", "B": "R2", "A": "R2", "D": "R2", "E": "R2"}
    behind = commit("R1", 2, ["F"])  # G behind R1, which does not list it: R2 may have heard it
    assert held_inspected({"R1": behind, "R2": liar}, walks)["G"] == "R2"
    # The dead R3 had G on its walk: it may have inspected G, and R2 heard it (grid run 3).
    with_dead = {**walks, "R3": [("F", 0.0), ("G", 1.0), ("F", 2.0), ("H", 3.0)]}
    assert held_inspected({"R1": honest, "R2": liar}, with_dead)["G"] == "R2"


def test_a_survivor_that_follows_the_leaders_plan_takes_the_leaders_word_for_a_dead_robots_room():
    """R1 heard R2's last result (C), R3 did not (it saw R2 die first and refused it). The
    round's plan gives R3 R2's rooms, C among them: R3 reads the commits on the base plan's
    walks, as R1 planned from them, and does not inspect C again. (CI of 2026-12-18: read on
    the new walks, C lay ahead of R3, whose commit did not list it.)"""
    brains, _ = _brains(3)
    b1, b3 = brains["R1"], brains["R3"]
    b1.heard_q("R2", "C", 50.0, inspected=True)
    b1.results.add("C")  # R1 holds R2's result
    for b in (b1, b3):
        b.heard_dead("R2", 0.5)
    commits = [b.open_round(0, 1.0) for b in (b1, b3)]
    assert "C" in commits[0].inspected and "C" not in commits[1].inspected
    _exchange({"R1": b1, "R3": b3}, commits)
    routes = b1.compute_round(MINE, 1)[0]
    assert "C" in {room for room, _ in routes["R3"]}  # R3 walks out through C (an exit)
    b3.set_round_plan(2, routes, {"R2"}, list(MINE.rooms), b3.round_commits())
    assert b3.inspected_by.get("C") == "R1"
    step = next(i for i, (room, _) in enumerate(routes["R3"]) if room == "C")
    assert b3.next_action(step) != "inspect"
