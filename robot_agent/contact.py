"""Out of contact is not dead (issue 15): how a robot's core treats vanished tokens under
``--comms visibility`` (a mixin of `RobotCore`, before the mixins whose methods it wraps).

Under ``--comms full``, and under visibility with ``policy=recall`` (the policy before issue
15, kept as the experiments' comparator), nothing here acts: every method hands over to the
one it overrides. Under visibility (``policy=carry``, the default):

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
"""

from __future__ import annotations

from dataclasses import dataclass, field

from qlacs_kernel import protocol as p
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.keys import natural_key
from qlacs_kernel.overdue import due_at, next_check, overdue
from robot_agent.brain import _HEARD, PASS, Brain


@dataclass
class ContactBrain(Brain):
    """A `Brain` that does not wait for robots out of contact (`away`) to decide first."""

    away: set[str] = field(default_factory=set)

    def next_action(self, step: int) -> str | None:
        action = super().next_action(step)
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

    def contact_for_reading(self, answered: bool, now: float) -> None:
        """A silent sensor is a sensor fault here, whoever answers: the sensors are the
        robot's own instruments, read anywhere (`deploy.sim.radio.UNWIRED`). (Found by the
        simulator: a robot out of contact with a slow sensor retried it for ever, "cut off".)"""
        super().contact_for_reading(answered or self.carry, now)

    def housekeeping(self, now: float) -> None:
        if self.carry:
            self._overdue(now)
        super().housekeeping(now)

    def rounds(self, now: float) -> None:
        b = self.brain
        if self.carry and b.round is None and not b.declared_dead() and any(
                r != self.s.robot and r not in self.up for r in b.participants()):
            return  # a participant is out of contact: the round would wait for it
        super().rounds(now)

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
                continue
            due = self.due(rid)
            if due is not None and overdue(due, since, False, now):
                del self.away_since[rid]
                self.warn(f"robot {rid} overdue (due back at t={due:.1f} s, out of contact "
                          f"since t={since:.1f} s): counting it dead, its rooms re-planned")
                self.overdue_seen.add(rid)
                super().heard_gone(rid, now)
                self.doubts(now)  # claims of its death held until we saw it are believed now
        self.brain.away = set(self.away_since)

    def seen_dead(self) -> set[str]:
        """Under visibility a vanished token is no evidence of a death (`Vetting.seen_dead`):
        only the robots we counted overdue ourselves, and those the plan leaves out. (Found by
        the simulator: a stolen identity's commit named its robot dead, out of contact, and
        was believed at once.)"""
        if not self.carry:
            return super().seen_dead()
        return self.overdue_seen | self.brain.plan_dead

    def merge_ack(self, msg: p.Ack) -> bool:
        """The store's acknowledgement of another robot's results: those rooms are inspected
        (their results are at base), and a final one means that robot is done. Whether it is
        news."""
        b = self.brain
        news = [room for room in msg.rooms if room not in b.inspected_by or room in b.lost]
        for room in msg.rooms:
            b.lost.discard(room)
            b.inspected_by.setdefault(room, msg.robot)
            b.shared_q[room] = max(b.shared_q.get(room, 0.0), _HEARD)
        done = msg.final and msg.robot not in b.done
        if done:
            b.heard_done(msg.robot, msg.rooms)
        return bool(news) or done

    def recovery_wakes(self) -> list[float]:
        out = super().recovery_wakes()
        for rid, since in self.away_since.items():
            due = self.due(rid)
            if due is not None:
                out.append(next_check(due, since))
        return out
