"""What a robot's core takes in: samples on its subscriptions, liveliness changes, replies and
the shell's events, each folded into what it knows (`brain`, the run, the held results of the
others, the simulated clock). Decoding is strict; a bad message is counted, never obeyed."""

from __future__ import annotations

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError
from robot_agent.state import FINAL


class Hearing:
    """The intake of `RobotCore` (a mixin: it shares the core's state)."""

    def _take(self, ev: fx.Event, now: float) -> None:
        if self.doubtful.items:
            self.doubts(now)
        if isinstance(ev, fx.Received):
            self._received(ev.key, ev.payload, now)
        elif isinstance(ev, fx.Liveliness):
            self._liveliness(ev.key, ev.alive, now)
        elif isinstance(ev, fx.Reply):
            what = self._queries.get(ev.tag)
            if what == "plan" and ev.payload is not None:
                plan = None
                try:
                    plan = self.auth.open(ev.key, ev.payload, expect=p.Plan, fresh=False).msg
                    # The coordinator's plan key is the coordinator's; a robot's plan is
                    # followed once it is what its commits give (`vetting`), ours too: what
                    # answers on our key besides us is our stolen identity.
                    if ev.key == self.keys.plan:
                        self.base_plan(plan, ev.payload, now)
                    elif self.check_served(plan, now):
                        self.adopt(plan, ev.payload, now)
                    self.served(ev.tag, ev.key, plan.epoch)
                except ProtocolError as err:
                    # A plan that leaves us out is one we cannot judge (the coordinator's
                    # will tell us), not a claim without a plan behind it.
                    named = plan is not None and self.s.robot in plan.dead
                    self.served(ev.tag, ev.key, plan.epoch if named else -1)
                    self.reject(err, ev.key)
            elif what in ("sensor", "reach", "alive"):
                self.on_reply(what, ev, now)
        elif isinstance(ev, fx.QueryDone):
            what = self._queries.pop(ev.tag, None)
            if what == "plan":
                self.fetch_done(ev.tag)
            if what in ("sensor", "reach", "alive"):
                self.on_done(what, ev.tag, now)
        elif isinstance(ev, fx.Resumed):
            self.resumed(ev.gap_s, now)
        elif isinstance(ev, fx.Interrupt):
            self._interrupted = True

    def base_plan(self, plan: p.Plan, payload: bytes, now: float) -> None:
        """The coordinator's plan (its key: no robot may publish there). One that counts us
        dead, of any epoch, is base's word that we are dead to the mission (base never revives
        a robot), however our side of a partition re-planned: we are recalled
        (`Brain.declared_dead`) and hand over what we hold. (Found by the simulator, T run 72
        under full: two robots cut off together re-planned without the third, it without them;
        each refused the other's commits naming it dead, base sided with the third and refused
        a room only the two had inspected.)"""
        b = self.brain
        if self.s.robot in plan.dead and self.s.robot not in b.plan_dead and (
                plan.epoch <= b.epoch):
            b.plan_dead.add(self.s.robot)
            self.warn(f"base follows plan epoch {plan.epoch} (by {plan.by}), which counts this "
                      "robot dead")
        self.adopt(plan, payload, now)

    def _liveliness(self, key: str, alive: bool, now: float) -> None:
        chunks = self.keys.chunks(key)
        if len(chunks) != 3 or chunks[0] != "alive":
            return
        role, rid = chunks[1], chunks[2]
        if role == "sensors":  # one process, or (visibility) one beside each robot
            (self.sensors_ids.add if alive else self.sensors_ids.discard)(rid)
            self.sensors_up = bool(self.sensors_ids)
        elif role == "coordinator":
            self.coordinator_up = alive
            self.base_since = (self.base_since if self.base_since is not None else now
                               ) if alive else None
            if alive:  # a (re)started coordinator: send it what it may not have, now
                self._last_resend = self._last_relay = -1e18
        elif role == "robot" and alive:
            self.seen_up.add(rid)
            self.up.add(rid)
            self.stuck_watch.touch(rid)
            self.met(rid)
            if rid in self.brain.dead and not (self.suspect_until or self.cut_off):
                # Its link to us broke and healed before anyone else noticed: alive after all,
                # unless a plan left it out (found by the simulator: the others refused our
                # commit naming it dead, seeing it alive, and our round never closed).
                self.brain.heard_alive(rid)
                if rid not in self.brain.dead:
                    self.gone.discard(rid)  # nor do others' commits naming it dead hold now
        elif role == "robot":
            self.up.discard(rid)
            self.stuck_watch.touch(rid)
            self.gone.add(rid)
            self.heard_gone(rid, now)
            self.doubts(now)  # what was held for this death is believed now

    def _received(self, key: str, payload: bytes, now: float, fresh: bool = True) -> None:
        """A sample on `key`; `fresh` False: one held back and taken in again (its freshness
        was checked when it came)."""
        chunks = self.keys.chunks(key)
        head = chunks[0] if chunks else ""
        if head == "robot" and chunks[1:2] == [self.s.robot]:
            return  # our own publication
        opened = self.auth.open(key, payload, sender=chunks[1] if head == "robot" and len(
            chunks) == 3 else None, fresh=fresh)
        if opened is None:
            self.quiet = True  # the network delivered it twice: nothing new, no step
            return
        msg = opened.msg
        if self._probe is not None and fresh:
            # Someone is heard: the link is not cut, whatever the probe's queries say (64
            # robots on two cores: answers came after the probe's lease, messages still came).
            self._probe.answered = True
        if head == "clock" and chunks[1:] == ["tick"]:
            tick = p.expect_type(msg, p.ClockTick)
            if tick.seq > self._seen:
                self.sim_now, self._seen = tick.now, tick.seq
        elif head == "robot":
            if len(chunks) != 3:
                raise ProtocolError("shape", f"unexpected key {key}")
            sender = chunks[1]
            self.progress_seen.heard_from(sender, now)  # alive and stuck? (`contact`)
            self.stuck_watch.touch(sender)
            p.expect_type(msg, (p.RobotState, p.RoomInspected, p.RoomIgnored, p.RobotShutdown,
                          p.RoomClaimed, p.ReplanCommit, p.ResultRelay, p.RelayDropped))
            msg, refusal = self.vet(key, sender, msg, payload, now)
            if msg is None:
                return
            self.stamped(sender, msg, opened.ts)  # a thief's end, taken back? (`vetting`)
            if isinstance(msg, p.RoomInspected):
                self.held.setdefault(sender, {})[msg.room] = bytes(payload)
            elif isinstance(msg, p.ResultRelay):
                self.take_relay(msg, now)  # store and forward (`forward`)
            elif isinstance(msg, p.RobotState):
                # A state the robot announced before, word for word (it re-announces every
                # state period): learning it again changes nothing, so no step follows.
                self.quiet = self._states.get(sender) == msg
                self._states[sender] = msg
                if self.carry:  # its next contact, by its word, as of its stamp (`contact`)
                    self.heard_ahead(msg, opened.ts - self.out.wall0)
            self._learn(msg, now)
            self.learned(sender, msg, payload)
            if refusal is not None:
                raise refusal
        elif head == "plan":
            self.base_plan(p.expect_type(msg, p.Plan), payload, now)
        elif head == "fault":
            self.warn(self.out.fault(p.expect_type(msg, p.Fault), now))
        elif head == "ack":
            msg = p.expect_type(msg, p.Ack)
            if len(chunks) != 2 or chunks[1] != msg.robot:
                raise ProtocolError("sender", f"ack for {msg.robot!r} on {key}")
            news = self.brain.heard_stored(msg.rooms, msg.robot)
            disputed = self.brain.heard_disputes(msg.disputed)
            if msg.robot != self.s.robot:
                held = self.held.get(msg.robot, {})
                for room in msg.rooms + msg.refused:
                    held.pop(room, None)
                # What we hold for others matters to no decision before our own end.
                self.quiet = self.phase != FINAL and not disputed and not news
                if self.carry and self.merge_ack(msg):
                    self.quiet = False  # what the base holds, heard on contact (`contact`)
                return
            for room in msg.rooms + msg.refused:  # stored, or refused for good
                self.run.unacked.pop(room, None)
            if msg.final and self.phase == FINAL:
                # (One before we sent our end acknowledges our thief's: found by the simulator,
                # run 239 of a byzantine campaign on a loaded network; R2 took it, left at
                # once when done, and its token's end beat its own end to the coordinator.)
                self.run.final_acked = True
        elif head == "control":
            self.run.aborted = p.expect_type(msg, p.Abort).reason

    def _learn(self, msg: p.Message, now: float) -> None:
        b = self.brain
        self._heard_step(msg)
        t = getattr(msg, "t", None)
        if t is not None and t > self.sim_now:
            # What another robot did at simulated time t may reach us before the tick that
            # says it is t: it is t at least, for what we do because of it.
            self.sim_now = t
        if isinstance(msg, p.RobotState):
            b.heard_trust(msg)
            b.heard_progress(msg.robot, msg.step)
            if msg.epoch > b.epoch:
                self.claimed_epoch(msg.robot, msg.epoch, now)
            inspected = set(msg.inspected)  # (not a list scan per room)
            for room, acts in msg.q.items():
                if acts:
                    b.heard_q(msg.robot, room, max(acts.values()), inspected=room in inspected)
        elif isinstance(msg, p.RoomInspected):
            b.heard_inspection(msg)
            b.heard_result(msg.room)
            b.heard_q(msg.robot, msg.room, msg.q, inspected=True)
            b.heard_progress(msg.robot, msg.step + 1, visit=True)
        elif isinstance(msg, p.RoomIgnored):
            b.heard_q(msg.robot, msg.room, msg.q, inspected=False)
            b.heard_progress(msg.robot, msg.step + 1, visit=True)
        elif isinstance(msg, p.RobotShutdown):
            self.heard_end(msg)
        elif isinstance(msg, p.RelayDropped):
            self.heard_relay(msg)
        elif isinstance(msg, p.ReplanCommit):
            if msg.robot in b.done:  # done robots join no round: one of the two is a thief's
                b.done.discard(msg.robot)
                if msg.robot in self.gone:
                    self.heard_gone(msg.robot, now)
            b.heard_commit(msg, self.wall0 + now)
        if self.pending_end and not isinstance(msg, p.RobotShutdown) and (
                msg.robot in self.pending_end):
            self.heard_end(self.pending_end[msg.robot])

    def _heard_step(self, msg: p.Message) -> None:
        """How far each robot has got: the simulated clock waits until everyone has heard
        every decision made (`ClockWait.heard`)."""
        if isinstance(msg, p.RobotState):
            step = msg.step
        elif isinstance(msg, (p.RoomInspected, p.RoomIgnored)):
            step = msg.step + 1
        else:
            return
        if step > self._heard.get(msg.robot, 0):
            self._heard[msg.robot] = step

