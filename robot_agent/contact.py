"""Out of contact is not dead (issue 15): how a robot's core treats vanished tokens under
``--comms visibility`` (a mixin of `RobotCore`, before the mixins whose methods it wraps).

Under ``--comms full``, and under visibility with ``policy=recall`` (the policy before issue
15, kept as the experiments' comparator), nothing here acts but the stuck rule (below): every
other method hands over to the one it overrides. Under visibility (``policy=carry``, the
default):

- A robot whose token vanished is out of contact, not dead: no round is opened for it, we keep
  following our plan. It is counted dead (`Recovery.heard_gone`, and so re-planned by the
  usual round) only once it is overdue (`qlacs_kernel.overdue`: its plan's walk would have
  brought it back long ago, and it has not been heard from since).
- We are never "cut off": losing every other radio is what a mine does, so a round that finds
  no one to agree with is dropped and we go on with our walk; no round is opened while one of
  its participants is out of contact (it could not close, and we would stand still for it).
- A visit we would wait for (another robot's earlier visit of the room, `Brain.blockers`)
  by robots out of contact only is passed (`ContactBrain`): the room is theirs, as the rule
  says; if they never come back, the round for them re-plans it. Waiting would stall us until
  they are overdue, and make us late in turn.
- Our results are re-sent until the store acknowledges them (`Duties`), so they reach base
  at the next contact; and what base holds reaches us there: the coordinator acknowledges
  every robot's stored results again whenever a token comes back, and an acknowledgement of
  another robot's rooms counts them inspected for us (`merge_ack`), a final one counts that
  robot done. (Found by the simulator: a robot out of contact when another shut down never
  heard its shutdown nor its results, counted it overdue and re-planned 60 rooms.)

Under every comms model: a robot whose token is up but that shows no sign of work past its
due time is overdue too (`_stuck`, `qlacs_kernel.overdue.stuck`: liveliness is not progress).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from qlacs_kernel import protocol as p
from qlacs_kernel.claims import walk_done
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.defaults import CONTACT_GRACE_S, PROMISE_WINDOW_S
from qlacs_kernel.keys import natural_key
from qlacs_kernel.overdue import (
    Progress,
    Promise,
    StuckWatch,
    away_due,
    due_at,
    next_check,
    next_contact,
    overdue,
    promise_of,
    stuck,
    stuck_margin,
)
from robot_agent.brain import PASS, Brain, Visit
from robot_agent.qlearning import SHUTDOWN


@dataclass
class ContactBrain(Brain):
    """A `Brain` that does not wait for robots out of contact (`away`) to decide first."""

    away: set[str] = field(default_factory=set)
    #: Robot -> visits decided by its word for all of them (its states, its end, a commit),
    #: and the single visits whose own message we heard: under visibility a message put while
    #: we were apart is never delivered, and a later one must not stand for it.
    whole: dict[str, int] = field(default_factory=dict)
    heard_visits: set[tuple[str, int]] = field(default_factory=set)

    def heard_progress(self, robot: str, step: int, visit: bool = False) -> None:
        super().heard_progress(robot, step)
        if visit:
            self.heard_visits.add((robot, step - 1))
        elif step > self.whole.get(robot, 0):
            self.whole[robot] = step
        c = self.commits.get(robot)
        if c is not None and self._walked_past(c):
            del self.commits[robot]  # it left that round and went on: see `Contact.rounds`

    def heard_commit(self, c: p.ReplanCommit, at: float) -> None:
        if not self._walked_past(c):  # else a commit of a round it dropped, late
            super().heard_commit(c, at)

    def _walked_past(self, c: p.ReplanCommit) -> bool:
        """Its robot decided the visit it promised to stand at (a commit at the end of a
        route, at the outside, cannot be walked past)."""
        return (c.base_epoch == self.epoch and self.progress.get(c.robot, 0) > c.step
                and c.step < len(self.routes.get(c.robot, ())) - 1)

    def heard_q(self, robot: str, room: str, q: float, inspected: bool) -> None:
        """`Brain.heard_q`; and a live robot's word that it inspected a room whose result
        died with another robot clears it: that robot holds the result and carries it home.
        (Found by the simulator: T max=20 run 57, R3's result for a room re-planned after a
        death was put while R2 was apart; R3's state said it was inspected, the room stayed
        lost for R2, and R2 inspected it again.)"""
        if inspected and room in self.lost and robot != self.robot and robot not in self.dead:
            self.lost.discard(room)
        super().heard_q(robot, room, q, inspected)

    def heard_round(self, commits: dict[str, p.ReplanCommit]) -> None:
        """`Brain.heard_round`; and a room no commit lists inspected is planned again by the
        round (`round_routes`) and is to be inspected whatever Q-values we heard: no one in
        the round holds it inspected, and a Q-value may be another robot's ignore on the
        word of a robot since dead. (Found by the simulator: T max=10 run 97, R4 ignored 193
        that R1 had inspected out of contact, R1 died with the result, and R3, which never
        heard R1, took R4's ignore for an inspection and ignored 193 in turn.)"""
        super().heard_round(commits)
        listed = set().union(*(c.inspected for c in commits.values()))
        for room in self.rooms:
            if room not in listed and room not in self.results:
                self.inspected_by.pop(room, None)
                self.lost.add(room)

    def _orphans(self) -> list[str]:
        """`Brain._orphans`, and the rooms to inspect again (`lost`) that no healthy robot
        still has ahead: out of contact a healthy robot may have passed one on a Q-value
        that turned out false (found by the simulator: T max=20 run 82, rooms no commit held
        inspected were left to no one, and the robots at the outside shut down)."""
        out = super()._orphans()
        if self.epoch == 0 or not self.lost:
            return out
        healthy, have = self._healthy_set(), set(out)
        return out + [room for room in sorted(self.lost - have, key=natural_key)
                      if not any(v.robot in healthy and self.progress.get(v.robot, 0) <= v.step
                                 for v in self._visits.get(room, ()))]

    def blockers(self, step: int) -> list[Visit]:
        """`Brain.blockers`, and the visits another robot's later event says it is past but
        whose own decision never reached us. (Found by the simulator: T max=20 run 45, R4's
        result for 344 was put as R2 and R4 parted; back in range, R4's next result came
        before its state, and R2 took 344 for undecided by no one and inspected it again.)"""
        out = super().blockers(step)
        room, cost = self.route[step]
        mine = Visit(self.robot, step, room, cost).key()
        seen = {id(v) for v in out}
        out += [v for v in self._visits.get(room, ()) if id(v) not in seen
                and v.robot != self.robot and v.robot not in self.dead and v.key() < mine
                and self.whole.get(v.robot, 0) <= v.step
                and (v.robot, v.step) not in self.heard_visits]
        return out

    def next_action(self, step: int) -> str | None:
        """`Brain.next_action`, passing visits only robots out of contact block; and at the
        outside we do not shut down while a robot of the plan is out of contact: if it never
        comes back, its rooms are re-planned once it is overdue, and someone must be left to
        take them. (Found by the simulator: a generated tunnel, max=10, run 136: R1 was
        killed out there, the others finished and shut down before it was overdue, and its
        rooms were missed.) The wait ends when it is back, done, or overdue."""
        action = super().next_action(step)
        if action == SHUTDOWN and self.away & set(self.participants()):
            return None
        if action is None and self.away and self.round is None and step < len(self.route):
            blockers = self.blockers(step)
            if blockers and all(v.robot in self.away for v in blockers):
                return PASS  # theirs: they decide it, or the round for them re-plans it
        return action


class Contact:
    """Contact handling of `RobotCore` (a mixin before `Reading`, `Recovery`, `Duties` and
    `Vetting`, whose methods it wraps: it shares the core's state)."""

    def __init__(self) -> None:
        comms = parse_comms(self.s.comms)
        # Visibility with the carry policy; under full, or recall, the cores run as always.
        self.carry = comms.carries
        self.radio = not comms.full  # results say when they were inspected (how late)
        self.away_since: dict[str, float] = {}  # robot -> when its token vanished (now)
        self.overdue_seen: set[str] = set()  # robots we counted overdue ourselves
        self.progress_seen = Progress()  # when each robot's progress last changed (our time)
        self._dues: tuple[object, dict[str, float | None]] = (None, {})  # (plan, robot -> due)
        self.stuck_watch = StuckWatch()
        self.promises: dict[str, Promise | None] = {}  # robot -> its word (`heard_ahead`)
        self.base_since: float | None = None  # since when we hear base (the coordinator)
        self.brain = (ContactBrain if self.carry else Brain)(self.s.robot, outside="H")

    def stamp(self, now: float) -> float | None:
        """The inspection time a result carries under visibility (unix s; None under full:
        the field is left out, the message's bytes as they always were)."""
        return self.out.wall0 + now if self.radio else None

    def heard_gone(self, rid: str, now: float) -> None:
        if not self.carry:
            super().heard_gone(rid, now)
            return
        if rid not in self.away_since and rid not in self.brain.dead:
            self.away_since[rid] = now
            self.brain.away = set(self.away_since)
            self.info(f"robot {rid} out of contact: carrying on with the plan (suspected "
                      "only once overdue)")

    def enter_cut_off(self, why: str, now: float) -> None:
        if not self.carry:
            super().enter_cut_off(why, now)
            return
        self.info(f"{why}: out of contact, carrying on with the plan")

    def resumed(self, gap_s: float, now: float) -> None:
        """After a freeze what we saw of the others' work is stale (we heard nothing): seen
        afresh from now, or we would count the robots that worked meanwhile stuck."""
        if gap_s > self.freeze_threshold():
            self.progress_seen = Progress()
            self.stuck_watch.touch_all()
        super().resumed(gap_s, now)

    def contact_for_reading(self, answered: bool, now: float) -> None:
        """A silent sensor is a sensor fault here, whoever answers: the sensors are the
        robot's own instruments, read anywhere (`deploy.sim.radio.UNWIRED`). (Found by the
        simulator: a robot out of contact with a slow sensor retried it for ever, "cut off".)"""
        super().contact_for_reading(answered or self.carry, now)

    def housekeeping(self, now: float) -> None:
        if self.carry:
            self._overdue(now)
        self._stuck(now)
        super().housekeeping(now)

    def rounds(self, now: float) -> None:
        """No round opens while a participant is out of contact (it would wait for it, and
        everyone in it would stand still), and an open round whose participant went out of
        contact before its commit came is dropped: we carry on with the plan, and our commit
        is walked past, so nobody plans from it (`ContactBrain.heard_progress`). (Found by the
        simulator: T max=20 run 82, a sensor round opened in a contact of 0.2 s and stood its
        robot still for 200 s, until everyone counted everyone overdue.)"""
        b = self.brain
        if self.carry and not b.declared_dead():
            away = [r for r in b.participants() if r != self.s.robot and r not in self.up]
            if b.round is None and away:
                return
            if b.round is not None and any(r not in b.commits for r in away):
                b.cancel_round()
                self.info(f"robot(s) {','.join(away)} out of contact before the re-plan "
                          "round closed: round dropped, carrying on with the plan")
                return
        super().rounds(now)

    def _closed_away(self) -> bool:
        """Our round is complete and its plan was made (a participant follows a newer plan),
        but every robot that follows one is out of contact: its plan cannot reach us."""
        b = self.brain
        newer = [r for r, e in self.ahead_of.items() if e > b.epoch and r not in b.dead]
        return (self.carry and b.round is not None and bool(newer) and b.round_ready()
                and not any(r in self.up for r in newer))

    @property
    def ahead(self) -> bool:
        """`Recovery.ahead`, unless the plan we would fetch cannot reach us (`_closed_away`):
        then the round goes on, and we compute its plan ourselves (`_leader_late`)."""
        return super().ahead and not self._closed_away()

    def _leader_late(self, now: float) -> bool:
        """`Recovery._leader_late`, and at once if the leader followed the round's plan out of
        contact (`_closed_away`): the plan depends only on the commits, which we hold, and it
        is computed under the next epoch past every one we heard of (`Recovery._replan`), so it
        meets no other of its epoch. (Found by the simulator: T max=20, relays=4, run 559: R3
        left contact as R1 closed a sensor round, and stood still for 490 s waiting for R1's
        plan, until the others counted it overdue.)"""
        if self._closed_away():
            self.info(f"round leader {self.brain.round_leader()} made the round's plan out of "
                      "contact: computing it here")
            return True
        return super()._leader_late(now)

    def contact_ahead(self) -> list[float] | None:
        """What our states say of our next contact (`qlacs_kernel.overdue.next_contact`):
        under visibility with the carry policy, once we follow a plan and know the mine."""
        if not self.carry or self.mine is None or self.brain.epoch == 0:
            return None
        scale = self.s.time_scale
        window = 2 * PROMISE_WINDOW_S / scale if scale > 0 else math.inf
        ahead = next_contact(self.brain.route, self.run.step, self.reach, window)
        return None if ahead is None else [ahead[0], float(ahead[1])]

    def heard_ahead(self, msg: p.RobotState, at: float) -> None:
        """Note what a robot's state says of its next contact, and when it said it (`at`, its
        stamp in our time: every observer reaches the same due time, as from the plan)."""
        self.promises[msg.robot] = promise_of(msg.next_contact, at, msg.epoch)

    def away_due(self, rid: str) -> float | None:
        """When `rid`, out of contact, should be back at the latest: its plan's due time, or
        earlier by its last word (`qlacs_kernel.overdue.away_due`)."""
        return away_due(self.due(rid), self.promises.get(rid), self.away_since[rid],
                        self.plan.epoch if self.plan is not None else 0, self.s.time_scale)

    def due(self, rid: str) -> float | None:
        """When `rid` should be back in contact at the latest (our time), from our plan."""
        plan = self.plan
        if plan is None or rid not in plan.routes:
            return None
        return due_at(plan.made_at - self.wall0, plan.routes[rid], plan.epoch,
                      self.s.time_scale)

    def _overdue(self, now: float) -> None:
        b = self.brain
        for rid in sorted(self.away_since, key=natural_key):
            since = self.away_since[rid]
            if rid in self.up or rid in b.dead or rid in b.done:
                del self.away_since[rid]  # back in contact, or its fate is known
                if rid in self.up:
                    self.gone.discard(rid)  # its token is back: a claim of its death is news
                    self.progress_seen.forget(rid)  # its work meanwhile we could not see
                    self.stuck_watch.touch(rid)
                continue
            due = self.away_due(rid)
            # Due back at base: only one that hears base, for long enough to have heard who
            # is there, can tell it is not. (Found by the simulator: T max=10 run 985, a robot
            # deep in the mine counted one waiting at the outside overdue.)
            if due is not None and self.hears_base(now) and overdue(due, since, False, now):
                del self.away_since[rid]
                self.warn(f"robot {rid} overdue (due back at t={due:.1f} s, out of contact "
                          f"since t={since:.1f} s): counting it dead, its rooms re-planned")
                self.overdue_seen.add(rid)
                super().heard_gone(rid, now)
                self.doubts(now)  # claims of its death held until we saw it are believed now
        self.brain.away = set(self.away_since)

    def _stuck(self, now: float) -> None:
        """Alive but stuck is overdue (`qlacs_kernel.overdue.stuck`), under every comms
        model: a robot whose token is up that showed no sign of work (progress; once its walk
        is done, any message) for a margin past its due time is counted dead, and its rooms
        re-planned. (Robots out of contact are `_overdue`'s.)"""
        b, plan = self.brain, self.plan
        if plan is None:
            return
        w = self.stuck_watch  # the robots that may be stuck now (not all at every step)
        if self._dues[0] is not plan:  # this runs at every step: due times once per plan
            self._dues = (plan, {rid: self.due(rid) for rid in plan.routes})
            w.reset(self._dues[1])
        dues, margin = self._dues[1], stuck_margin(self.s.lease_ms)
        w.dirty |= b.moved
        b.moved.clear()
        for rid in w.take_dirty():
            if rid in self.up:
                self.progress_seen.saw(rid, b.progress.get(rid, 0), now)
            w.schedule(rid, self._stuck_at(rid, dues[rid], margin))
        for rid in w.due(now):  # (the plan's order: the same in every run)
            step, due = b.progress.get(rid, 0), dues[rid]
            if rid not in self.up or rid in b.dead or rid in b.done or rid in self.overdue_seen:
                continue  # looked at again once touched (its token, its messages)
            since = self.progress_seen.since(rid, walk_done(b.routes[rid], step, b.outside))
            if since is None or not stuck(due, since, now, margin_s=margin):
                w.schedule(rid, self._stuck_at(rid, due, margin))
            else:
                self.warn(f"robot {rid} overdue: alive but stuck at step {step}, no sign of "
                          f"work since t={since:.1f} s (due back at t={due:.1f} s): counting "
                          "it dead, its rooms re-planned")
                self.overdue_seen.add(rid)
                super().heard_gone(rid, now)
                self.doubts(now)

    def _stuck_at(self, rid: str, due: float | None, margin: float) -> float | None:
        """When `stuck` may first turn true for `rid`, as seen now (None: not until touched)."""
        b = self.brain
        if due is None or rid == self.s.robot:
            return None
        since = self.progress_seen.since(rid, walk_done(b.routes.get(rid, ()),
                                                        b.progress.get(rid, 0), b.outside))
        return None if since is None else next_check(due, since, margin_s=margin)

    def seen_dead(self) -> set[str]:
        """Under visibility a vanished token is no evidence of a death (`Vetting.seen_dead`):
        only the robots we counted overdue ourselves, and those the plan leaves out. (Found by
        the simulator: a stolen identity's commit named its robot dead, out of contact, and
        was believed at once.)"""
        if not self.carry:
            return super().seen_dead() | self.overdue_seen  # (stuck robots: `_stuck`)
        return self.overdue_seen | self.brain.plan_dead

    def merge_ack(self, msg: p.Ack) -> bool:
        """The store's final acknowledgement of another robot means it is done (its rooms are
        inspected already: `Brain.heard_stored`). Whether it is news."""
        b = self.brain
        # Not from base's word while we hear the robot itself: its own end says (found by the
        # simulator: G60 max=5 run 10, base still held a thief's end of a robot in reserve that
        # the plan had just given more work; the others left its new rooms to no one).
        done = (msg.final and msg.robot not in b.done and msg.robot not in self.up
                and not self.in_round(msg.robot))
        if done:
            b.heard_done(msg.robot, msg.rooms)
        return done

    def hears_base(self, now: float) -> bool:
        return self.base_since is not None and now >= self.base_since + CONTACT_GRACE_S

    def recovery_wakes(self) -> list[float]:
        out = super().recovery_wakes()
        if self.away_since and self.base_since is not None:
            out.append(self.base_since + CONTACT_GRACE_S)
        for rid, since in self.away_since.items():
            due = self.away_due(rid)
            if due is not None:
                out.append(next_check(due, since))
        return out
