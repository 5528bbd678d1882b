"""Out of contact is not dead (issue 15): the coordinator's side under ``--comms visibility``
(a mixin of `CoordinatorCore`, before `Plans` and its `RobotIntake`).

Under ``--comms full`` nothing here acts. Under visibility a robot whose token vanished is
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

from qlacs_kernel import claims
from qlacs_kernel import effects as fx
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.keys import natural_key
from qlacs_kernel.overdue import Progress, due_at, next_check, overdue, stuck

#: How often, under visibility, the coordinator acknowledges every robot's stored results
#: again (a robot that was out of contact for less than a lease saw no token go, yet may
#: have missed another's shutdown and results).
REACK_S = 2.0


class Contact:
    """Contact handling of `CoordinatorCore` (a mixin: it shares the core's state)."""

    def _contact_init(self) -> None:
        self.visibility = not parse_comms(self.s.comms).full
        self.away_since: dict[str, float] = {}  # robot -> when its token vanished (wall)
        self._reacked = -1e18  # when every robot's results were last acknowledged again
        self.progress_seen = Progress()  # when each robot's progress last changed (wall)
        self.stuck: set[str] = set()  # robots counted dead alive but stuck: not waited for
        self._walks: tuple[object, dict] = (None, {})  # plans seen -> robot -> (walk, due)
        self._stuck_wake: float | None = None  # when `check_stuck` should look again

    def _robot_alive(self, rid: str, alive: bool) -> None:
        if not self.visibility:
            super()._robot_alive(rid, alive)
            return
        if alive:
            self.away_since.pop(rid, None)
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

    def due(self, rid: str) -> float | None:
        """When `rid` should be back in contact at the latest (wall), from the newest plan
        that has a route for it."""
        m = self.m
        for plan in reversed(m.plans):
            if rid in plan.routes:
                return due_at(plan.made_at, plan.routes[rid], plan.epoch, self.s.time_scale)
        if m.plan is None or m.plan_at is None or rid not in m.plan.walks:
            return None
        return due_at(m.plan_at, m.plan.walks[rid], 1, self.s.time_scale)

    def check_overdue(self) -> None:
        """Count dead the robots out of contact that are overdue now; and every REACK_S,
        acknowledge every robot's stored results again."""
        if not self.visibility:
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
            due = self.due(rid)
            if due is None or not overdue(due, self.away_since[rid], False, now):
                continue
            del self.away_since[rid]
            self.mark_dead(rid, f"robot {rid} overdue (due back {now - due:.1f} s ago, last in "
                           f"{v.room} after {v.step} step(s)): marked dead")

    def check_stuck(self) -> None:
        """Count dead the robots alive but stuck now (`qlacs_kernel.overdue.stuck`): those
        whose token is up and that have not shut down; note when one may turn so next."""
        m, now, key = self.m, self._wall(), (len(self.m.plans), self.m.plan_at)
        if self._walks[0] != key:  # this runs at every step: walks and due times once a plan
            self._walks = (key, {rid: (walk, self.due(rid)) for rid in m.plan.robots
                                 if (walk := m.planned_walk(rid))} if m.plan else {})
        wakes = []
        for rid, (walk, due) in self._walks[1].items():  # (the plan's order)
            v = m.robots.get(rid)
            if rid not in self.robot_tokens or v is None or v.status != "active" or due is None:
                continue
            step = max(v.step, self.decided.get(rid, 0))
            self.progress_seen.saw(rid, step, now)
            since = self.progress_seen.since(rid, claims.walk_done(walk, step,
                                                                   self.s.mine.outside))
            if since is None:
                continue
            if not stuck(due, since, now):
                wakes.append(next_check(due, since) - self.wall0)
                continue
            self.stuck.add(rid)  # its token stays up: the mission does not wait for it
            self.mark_dead(rid, f"robot {rid} overdue: alive but stuck in {v.room} at step "
                           f"{step}, no sign of work for {now - since:.1f} s (due back "
                           f"{now - due:.1f} s ago): marked dead")
        self._stuck_wake = min(wakes, default=None)

    def stuck_wake(self) -> float | None:
        """The next time (core time) a robot alive may turn out stuck, as last checked."""
        # Only a later time: one due now is checked at the next event (not during a restart's
        # grace, when nothing is checked: a wake-up now would spin).
        t = self._stuck_wake
        return t if t is not None and t > self.now else None

    def overdue_wake(self) -> float | None:
        """The next time (core time) a robot out of contact may turn overdue, or every
        robot's results are acknowledged again."""
        if not self.visibility:
            return None
        times = [next_check(due, since) - self.wall0 for rid, since in self.away_since.items()
                 if (due := self.due(rid)) is not None]
        # Not before a restart's grace is over (nothing is checked meanwhile).
        times.append(max(self._reacked - self.wall0 + REACK_S, self.recovering_until or 0.0))
        return min(times)
