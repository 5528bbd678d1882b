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
"""

from __future__ import annotations

from qlacs_kernel import effects as fx
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.keys import natural_key
from qlacs_kernel.overdue import due_at, next_check, overdue

#: How often, under visibility, the coordinator acknowledges every robot's stored results
#: again (a robot that was out of contact for less than a lease saw no token go, yet may
#: have missed another's shutdown and results).
REACK_S = 2.0


class Contact:
    """Contact handling of `CoordinatorCore` (a mixin: it shares the core's state)."""

    def _contact_init(self) -> None:
        # Visibility with the carry policy; under full, or recall, the cores run as always.
        self.carry = parse_comms(self.s.comms).carries
        self.away_since: dict[str, float] = {}  # robot -> when its token vanished (wall)
        self._reacked = -1e18  # when every robot's results were last acknowledged again

    def _robot_alive(self, rid: str, alive: bool) -> None:
        if not self.carry:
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
            due = self.due(rid)
            if due is None or not overdue(due, self.away_since[rid], False, now):
                continue
            del self.away_since[rid]
            self.mark_dead(rid, f"robot {rid} overdue (due back {now - due:.1f} s ago, last in "
                           f"{v.room} after {v.step} step(s)): marked dead")

    def overdue_wake(self) -> float | None:
        """The next time (core time) a robot out of contact may turn overdue, or every
        robot's results are acknowledged again."""
        if not self.carry:
            return None
        times = [next_check(due, since) - self.wall0 for rid, since in self.away_since.items()
                 if (due := self.due(rid)) is not None]
        # Not before a restart's grace is over (nothing is checked meanwhile).
        times.append(max(self._reacked - self.wall0 + REACK_S, self.recovering_until or 0.0))
        return min(times)
