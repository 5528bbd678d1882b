"""What a robot's core does periodically and says without being asked: its state, re-sends of
results the store has not confirmed, relays of dead robots' results, and on the simulated clock
what it waits for; and when it wants to look in next."""

from __future__ import annotations

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from robot_agent.state import DECIDE, FINAL, JOIN, MOVE, READ, TRAVEL

RESEND_S = 1.0  # how often unconfirmed results are sent again (x `repeat_scale`)
CLOCK_RESEND_S = 0.5  # simulated clock: how often an unchanged ClockWait is sent again


class Duties:
    """The periodic duties of `RobotCore` (a mixin: it shares the core's state)."""

    @property
    def resend_s(self) -> float:
        """How often unconfirmed results and relays go out again (slower on a loaded host)."""
        return self.s.every(RESEND_S)

    def housekeeping(self, now: float) -> None:
        r = self.run
        if now >= self._last_state + self.s.state_every_s:
            self.publish_state(now)
        if r.unacked and now >= self._last_resend + self.resend_s:
            # Results the store has not confirmed yet go out again until it does.
            self._last_resend = now
            for msg in list(r.unacked.values()):
                self.out.send(self.keys.robot_event(self.s.robot), msg, now)
        if now >= self._last_relay + self.resend_s:
            self._relay(now)
        self.out.flush_due(now)
        if self.suspect_until:
            self.suspicion(now)
        if not r.recalled and self.phase not in (READ, FINAL):
            # Not once shut down: the others count us done and plan without us, so a round of
            # ours would be ours alone (found by the simulator: four robots that had shut down
            # each computed a plan of their own when a fifth was cut off).
            self.rounds(now)

    def holding(self, dead_only: bool = False) -> bool:
        """Results of other robots we hold that the store has not acknowledged (of dead
        robots only, with `dead_only`): at the end we stay until it has them all, since we may
        be the last who heard them (their robot may be dead, or cut off from the store)."""
        if dead_only:  # the dead are few; the robots that reported, many
            return any(self.held.get(rid) for rid in self.brain.dead)
        return any(self.held.values())

    def _relay(self, now: float) -> None:
        """Send on the unacknowledged results of dead robots (every survivor does: the store
        keeps one copy), and at the end those of every robot: its own re-sends may not reach
        the store (cut off from it, or the store restarted while it was)."""
        self._last_relay = now
        for rid, rooms in self.held.items():
            if rooms and (rid in self.brain.dead or self.phase == FINAL):
                self.out.send(self.keys.robot_event(self.s.robot), p.ResultRelay(
                    robot=self.s.robot, of=rid, results=list(rooms.values())), now)

    def publish_state(self, now: float) -> None:
        self._last_state = now
        r = self.run
        room = r.path[-1] if r.path else self.entrance
        self.out.send(self.keys.robot_state(self.s.robot), p.RobotState(
            robot=self.s.robot, pid=self.pid, entrance=self.entrance, status=r.status,
            epoch=self.brain.epoch, room=room, step=r.step, cost=r.cost,
            inspected=list(r.inspected), ignored=list(r.ignored), q=self.brain.table.q,
            host=self.host, next_contact=self.contact_ahead(), t=self.t(),
            **self.brain.own_trust()), now)

    def _tell_clock(self, now: float) -> None:
        """Simulated clock: say what we wait for, on every change and every CLOCK_RESEND_S.
        Busy unless waiting (travelling, in reserve, for another robot's decision, for the
        store) with no re-plan round open or due and no doubt about a freeze."""
        b = self.brain
        waiting = self.phase in (MOVE, TRAVEL, FINAL) or (
            self.phase == DECIDE and not self.suspect_until)
        busy = (not waiting or b.round is not None or bool(self.suspect_until)
                or (not self.run.recalled and self.phase != FINAL and b.needs_round()))
        until = self._travel[1] if self.phase == TRAVEL and self._travel else None
        told = (self._seen, busy, None if busy else until, self.run.step,
                tuple(sorted(self._heard.items())), tuple(sorted(self.gone)),
                len(self.run.inspected))
        if told == self._told and now < self._last_told + CLOCK_RESEND_S:
            return
        self._told, self._last_told = told, now
        self.out.actions.append(fx.Put(self.keys.clock_wait(self.s.robot), self.out.encode(
            p.ClockWait(robot=self.s.robot, seen=told[0], busy=busy, until=told[2],
                        step=told[3], heard=dict(told[4]), gone=list(told[5]),
                        inspected=told[6]), now, self.keys.clock_wait(self.s.robot))))

    def _next_wake(self, now: float) -> float | None:
        """The earliest time a duty falls due. Everything due now was done in this step, so
        only later times count (a wake-up now would spin)."""
        times = [self._last_state + self.s.state_every_s]
        if self.holding(dead_only=self.phase != FINAL):
            times.append(self._last_relay + self.resend_s)
        forward = self.relay_wake()
        if forward is not None:
            times.append(forward)
        if self.run.unacked:
            times.append(self._last_resend + self.resend_s)
        if self.phase == JOIN:
            times += [self._join_next, self._join_until]
        elif self.phase == TRAVEL and self._travel and not self.sim:
            times.append(self._travel[1])
        elif self.phase == FINAL and self._final:
            times += [self._final[1], self._final[2]]
        if self.sim and self.brain.epoch > 0:
            times.append(self._last_told + CLOCK_RESEND_S)
        due = self.out.next_due()
        if due is not None:
            times.append(due)
        times += self.recovery_wakes()
        return min((t for t in times if t > now), default=None)
