"""Out of contact is not dead (issue 15): the coordinator's side under ``--comms visibility``
(a mixin of `CoordinatorCore`, before `Plans` and its `RobotIntake`).

Under ``--comms full``, and under visibility with ``policy=recall`` (the comparator: the
policy before issue 15), nothing here acts. Under visibility a robot whose token vanished is
"out of contact": still active (the mission waits for it, its results are taken when they
come), and counted dead only once it is overdue (`qlacs_kernel.overdue`, from the plan every
robot follows, so the robots and the coordinator reach the same time). The mission then ends
as it always did: when every robot of the plan has shut down with its results stored, or is
dead, overdue robots included. Whenever a token comes back, every robot's stored results
are acknowledged again, so that the robot back in contact learns what base holds.

Under every comms model, a robot alive but stuck is overdue too (`check_stuck`, the rule the
robots apply: `qlacs_kernel.overdue.stuck`): its token up, its walk not done, no progress for
a margin past its due time. Before, such a robot held the mission to its timeout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from statistics import median
from typing import Any

from qlacs_kernel import claims, defaults
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.keys import natural_key
from qlacs_kernel.overdue import (
    Progress,
    Promise,
    StuckWatch,
    away_due,
    due_at,
    next_check,
    overdue,
    promise_of,
    stuck,
    stuck_margin,
)

#: How often, under visibility, the coordinator acknowledges every robot's stored results
#: again (a robot that was out of contact for less than a lease saw no token go, yet may
#: have missed another's shutdown and results).
REACK_S = 2.0


@dataclass
class ContactLog:
    """What base saw of each robot's contact under visibility (either policy): when its
    token vanished while it was active, when it came back, and who was counted overdue.
    Pure: every time is passed in (unix seconds, the coordinator's clock)."""

    away: dict[str, float] = field(default_factory=dict)  # robot -> out of contact since
    total: dict[str, float] = field(default_factory=dict)  # robot -> closed spells, s
    overdue: set[str] = field(default_factory=set)  # counted dead for being overdue
    #: Relays the robots said they dropped, in the order heard: robot, room, relays left,
    #: when (seconds after the plan, by the robot's clock).
    relays: list[dict[str, Any]] = field(default_factory=list)

    def gone(self, rid: str, now: float) -> None:
        self.away.setdefault(rid, now)

    def back(self, rid: str, now: float) -> None:
        if rid in self.away:
            self.total[rid] = self.total.get(rid, 0.0) + now - self.away.pop(rid)

    def entry(self, rid: str, status: str, plan_at: float, now: float) -> dict[str, Any]:
        """One robot's contact as the report and `qlacs status` give it: `state` (in contact,
        out of contact, overdue, dead, shut down), `since_s` (out of contact since, seconds
        after the plan) and `out_of_contact_s` (in all, the spell still open counted to
        `now`)."""
        since = self.away.get(rid)
        state = ({"dead": "overdue" if rid in self.overdue else "dead",
                  "shutdown": "shut down"}.get(status)
                 or ("out of contact" if since is not None else "in contact"))
        spent = self.total.get(rid, 0.0) + (now - since if since is not None else 0.0)
        return {"state": state,
                "since_s": round(since - plan_at, 3) if since is not None else None,
                "out_of_contact_s": round(spent, 3)}


def late_results(results: dict[str, list], late_s: float = defaults.LATE_RESULT_S
                 ) -> dict[str, Any]:
    """Results that reached base late: stored more than `late_s` after their robot inspected
    the room (by its `inspected_at`, sent under visibility); in all and per robot, how many
    and the median and largest delay (s)."""
    delays: dict[str, list[float]] = {}
    for recs in results.values():
        for rec in recs:
            if rec.inspected_at is not None and rec.at - rec.inspected_at > late_s:
                delays.setdefault(rec.robot, []).append(rec.at - rec.inspected_at)

    def stats(xs: list[float]) -> dict[str, Any]:
        return {"count": len(xs), "median_s": round(median(xs), 3) if xs else None,
                "max_s": round(max(xs), 3) if xs else None}

    return {"threshold_s": late_s, **stats([x for xs in delays.values() for x in xs]),
            "by_robot": {r: stats(delays[r]) for r in sorted(delays, key=natural_key)}}


class Contact:
    """Contact handling of `CoordinatorCore` (a mixin: it shares the core's state)."""

    def _contact_init(self) -> None:
        comms = parse_comms(self.s.comms)
        # Visibility with the carry policy; under full, or recall, the cores run as always.
        self.carry = comms.carries
        self.radio = not comms.full  # either policy: base keeps its view of contact
        self.contact = ContactLog()
        self.away_since: dict[str, float] = {}  # robot -> when its token vanished (wall)
        self._reacked = -1e18  # when every robot's results were last acknowledged again
        self.progress_seen = Progress()  # when each robot's progress last changed (wall)
        self.stuck: set[str] = set()  # robots counted dead alive but stuck: not waited for
        self._walks: tuple[object, dict] = (None, {})  # plans seen -> robot -> (walk, due)
        self._stuck_wake: float | None = None  # when `check_stuck` should look again
        self.stuck_watch = StuckWatch()  # which robots `check_stuck` looks at
        self.promises: dict[str, Promise | None] = {}  # robot -> its word (`heard_ahead`)

    def _robot_alive(self, rid: str, alive: bool) -> None:
        self.stuck_watch.touch(rid)
        if self.radio:
            v = self.m.robots.get(rid)
            if alive:
                self.contact.back(rid, self._wall())
            elif v is not None and v.status == "active":
                self.contact.gone(rid, self._wall())
        if not self.carry:
            super()._robot_alive(rid, alive)
            return
        if alive:
            if self.away_since.pop(rid, None) is not None:
                self.progress_seen.forget(rid)  # its work meanwhile we could not see
            super()._robot_alive(rid, alive)
            # Back in contact (or new): tell it what base holds, every robot's stored results
            # and who is done (a robot out of contact missed the others' shutdowns).
            self._reack()
            return
        # Not `saw_die`: a vanished token is no evidence of a death here; claims naming it dead
        # are believed once it is overdue (a stolen identity's were believed at once).
        self.robot_tokens.discard(rid)
        v = self.m.robots.get(rid)
        if v is not None and v.status == "active" and rid not in self.away_since:
            self.away_since[rid] = self._wall()
            self._log(fx.info, f"robot {rid} out of contact in {v.room} after {v.step} "
                      "step(s): waiting for it until it is overdue")

    def _reack(self) -> None:
        self._reacked = self._wall()
        self._acks |= {r for r, v in self.m.robots.items()
                       if v.final is not None or self.m.stored_rooms(r)}

    def recovered_away(self) -> None:
        """After a restart's grace: robots of the plan showing no token are out of contact."""
        for rid in self.m.plan.robots if self.m.plan else ():
            if rid in self.m.robots and rid not in self.robot_tokens:
                self._robot_alive(rid, False)

    def due(self, rid: str) -> tuple[float | None, int]:
        """When `rid` should be back in contact at the latest (wall), from the newest plan
        that has a route for it, and that plan's epoch."""
        m = self.m
        for plan in reversed(m.plans):
            if rid in plan.routes:
                return (due_at(plan.made_at, plan.routes[rid], plan.epoch, self.s.time_scale),
                        plan.epoch)
        if m.plan is None or m.plan_at is None or rid not in m.plan.walks:
            return None, 0
        return due_at(m.plan_at, m.plan.walks[rid], 1, self.s.time_scale), 1

    def away_due(self, rid: str) -> float | None:
        """When `rid`, out of contact, should be back at the latest: its plan's due time, or
        earlier by its last word (`qlacs_kernel.overdue.away_due`), as the robots count."""
        due, epoch = self.due(rid)
        return away_due(due, self.promises.get(rid), self.away_since[rid], epoch,
                        self.s.time_scale)

    def heard_ahead(self, msg: p.RobotState, at: float) -> None:
        """Note what a robot's state says of its next contact, and when it said it (`at`, its
        stamp, wall: the robots reach the same due time, as from the plan)."""
        if self.carry:
            self.promises[msg.robot] = promise_of(msg.next_contact, at, msg.epoch)

    def check_overdue(self) -> None:
        """Count dead the robots out of contact that are overdue now; and every REACK_S,
        acknowledge every robot's stored results again."""
        if not self.carry:
            return
        now = self._wall()
        if now >= self._reacked + REACK_S:
            self._reack()
            self._send_acks()
        for rid in sorted(self.away_since, key=natural_key):
            v = self.m.robots.get(rid)
            if v is None or v.status != "active" or rid in self.robot_tokens:
                del self.away_since[rid]
                continue
            due = self.away_due(rid)
            if due is None or not overdue(due, self.away_since[rid], False, now):
                continue
            del self.away_since[rid]
            self.contact.overdue.add(rid)
            self.mark_dead(rid, f"robot {rid} overdue (due back {now - due:.1f} s ago, last in "
                           f"{v.room} after {v.step} step(s)): marked dead")

    def check_stuck(self) -> None:
        """Count dead the robots alive but stuck now (`qlacs_kernel.overdue.stuck`): those
        whose token is up and that have not shut down, or shut down listing rooms whose
        results the store still lacks (its loop hung before they were acknowledged: the
        mission waited an hour for it, and refused the others' relays of them since it was
        not seen dead; `hang:R2:at=1` beside `sensor:D:rc:stuck`, run 1); note when one may
        turn so next. Only
        the robots touched since (a message, a token, a death, a plan) or whose wake-up time
        passed are looked at (`StuckWatch`: at 64 robots, looking at every robot after every
        event was a third of the coordinator's CPU)."""
        m, now, w = self.m, self._wall(), self.stuck_watch
        key = (len(m.plans), m.plan_at)
        if self._walks[0] != key:  # this runs at every step: walks and due times once a plan
            self._walks = (key, {rid: (walk, self.due(rid)[0]) for rid in m.plan.robots
                                 if (walk := m.planned_walk(rid))} if m.plan else {})
            w.reset(self._walks[1])
        margin = stuck_margin(self.s.lease_ms)
        for rid in sorted({*w.take_dirty(), *w.due(now)}, key=w.order.__getitem__):
            walk, due = self._walks[1][rid]  # (the plan's order)
            v = m.robots.get(rid)
            if rid not in self.robot_tokens or v is None or due is None or not (
                    v.status == "active" or v.final is not None and not m.settled(rid, True)):
                w.schedule(rid, None)  # looked at again once touched
                continue
            step = max(v.step, self.decided.get(rid, 0))
            self.progress_seen.saw(rid, step, now)
            since = self.progress_seen.since(rid, claims.walk_done(walk, step,
                                                                   self.s.mine.outside))
            if since is None:
                w.schedule(rid, None)
            elif not stuck(due, since, now, margin_s=margin):
                w.schedule(rid, next_check(due, since, margin_s=margin))
            else:
                w.schedule(rid, None)
                self.stuck.add(rid)  # its token stays up: the mission does not wait for it
                self.mark_dead(rid, f"robot {rid} overdue: alive but stuck in {v.room} at "
                               f"step {step}, no sign of work for {now - since:.1f} s (due "
                               f"back {now - due:.1f} s ago): marked dead")
                if v.final is not None:  # (no death to log: it ended; its results relayed)
                    self._log(fx.warning, f"robot {rid} shut down, then fell silent for "
                              f"{now - since:.1f} s before the store had all its results: "
                              "taking them relayed")
        wake = w.next_wake()
        self._stuck_wake = None if wake is None else wake - self.wall0

    def stuck_wake(self) -> float | None:
        """The next time (core time) a robot alive may turn out stuck, as last checked."""
        # Only a later time: one due now is checked at the next event (not during a restart's
        # grace, when nothing is checked: a wake-up now would spin).
        t = self._stuck_wake
        return t if t is not None and t > self.now else None

    def overdue_wake(self) -> float | None:
        """The next time (core time) a robot out of contact may turn overdue, or every
        robot's results are acknowledged again."""
        if not self.carry:
            return None
        times = [next_check(due, since) - self.wall0 for rid, since in self.away_since.items()
                 if (due := self.away_due(rid)) is not None]
        # Not before a restart's grace is over (nothing is checked meanwhile).
        times.append(max(self._reacked - self.wall0 + REACK_S, self.recovering_until or 0.0))
        return min(times)

    def contact_view(self) -> dict[str, Any]:
        """Under visibility, base's view of contact for the report (`extra`, kept by the
        "finished" event for `qlacs replay`) and the snapshot (`qlacs status`): the comms
        model and per robot its `ContactLog.entry`; {} under full."""
        if not self.radio:
            return {}
        m = self.m
        t0 = m.plan_at or m.started
        return {"comms": parse_comms(self.s.comms).label,
                "robots": {rid: self.contact.entry(rid, m.robots[rid].status, t0, self._wall())
                           for rid in sorted(m.robots, key=natural_key)},
                "relays": list(self.contact.relays)}

    def heard_relay(self, msg: p.RelayDropped) -> None:
        """A robot dropped a relay (`robot_agent.relays`, the robot's decision): listed once,
        logged, in the event log."""
        log = self.contact.relays
        if any(x["robot"] == msg.robot and x["room"] == msg.room for x in log):
            return  # heard again (the network duplicated it)
        t0 = self.m.plan_at or self.m.started
        log.append({"robot": msg.robot, "room": msg.room, "left": msg.left,
                    "t_s": round(msg.at - t0, 3)})
        self._log(fx.info, f"robot {msg.robot} dropped a relay in {msg.room} ({msg.left} left)")
        self._event("relay", {"robot": msg.robot, "room": msg.room, "left": msg.left}, msg.t)

    def contact_extra(self) -> dict[str, Any]:
        """``{"contact": contact_view()}`` under visibility, {} under full (nothing added)."""
        view = self.contact_view()
        return {"contact": view} if view else {}
