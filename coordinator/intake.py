"""What the robots tell the coordinator, taken in without any I/O: their states and events
(results, relays, claims, ignores, re-plan commits, shutdowns) and their liveliness tokens
become mission bookkeeping (`Mission`), store writes (`Persist` actions, applied by the shell
in one transaction per batch) and acks, which go out after the store writes of their batch.

`RobotIntake` is the part of `coordinator.core.CoordinatorCore` that handles robots; the
core owns the state it reads and the action list (`_out`) it appends to."""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any

from coordinator.claims import Claims
from coordinator.mission import Mission
from coordinator.replay import ROBOT_FIELDS
from coordinator.settings import CoordinatorSettings
from qlacs_kernel import claims
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.defaults import CLAIM_HOLD_S
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.keys import Keys, natural_key
from qlacs_kernel.overdue import Progress, StuckWatch
from qlacs_kernel.trust import Result

#: What may come on a robot's event key.
EVENTS = (p.RoomInspected, p.RoomIgnored, p.RobotShutdown, p.RoomClaimed, p.ReplanCommit,
          p.ResultRelay, p.RelayDropped)


class RobotIntake(Claims):
    s: CoordinatorSettings
    keys: Keys
    enc: p.Encoder
    auth: Auth
    m: Mission
    now: float
    sim_now: float | None  # the clock --clock sim gave last, else None
    robot_tokens: set[str]  # robots whose liveliness token is up
    _out: list  # the actions of the event being handled
    _acks: set[str]  # robots to acknowledge once this event's writes are in
    _fetch_wanted: bool  # a robot follows a newer plan than ours: fetch it
    _ignored: set[tuple[str, str]]  # (robot, room) ignores in the event log
    _lost: set[str]  # robots whose death is in the event log
    _epochs: dict[str, int]  # robot -> newest plan epoch it said it follows
    carry: bool  # --comms visibility, carry policy (`coordinator.contact`)
    progress_seen: Progress  # what the coordinator saw of each robot's work (`contact`)
    stuck_watch: StuckWatch  # which robots the stuck rule looks at (`contact`)

    def _wall(self) -> float:
        raise NotImplementedError

    def _encode(self, msg: p.Message, key: str) -> bytes:
        return self.enc.encode(msg, self._wall(), key)

    def _log(self, level: Any, text: str) -> None:
        self._out.append(level(text))

    def _reject(self, err: ProtocolError, key: str) -> None:
        """Count a rejected message; log the first of each kind only."""
        line = self._tally.add(err, key)
        if line:
            self._log(fx.warning, line)

    @property
    def rejected(self) -> dict[str, int]:
        """The messages this core rejected, per kind."""
        return self._tally.counts

    # -- liveliness -------------------------------------------------------------------------

    def _robot_alive(self, rid: str, alive: bool) -> None:
        if alive:
            self.robot_tokens.add(rid)
            v = self.m.robots.get(rid)
            if v is not None and v.status == "dead" and self.plan_payload is not None:
                # Counted dead, its token back (cut off, frozen): base's plan again, which
                # counts it dead, so that it is recalled and hands over what it holds (found
                # by the simulator, T run 72: its side of a cut had re-planned without us).
                self._out.append(fx.Put(self.keys.plan, self.plan_payload))
            return  # a robot counts as joined once its state arrives
        self.robot_tokens.discard(rid)
        v = self.m.robots.get(rid)
        self.mark_dead(rid, f"robot {rid} lost (pid {v.pid}) in {v.room} after {v.step} "
                       "step(s): marked dead" if v else "")

    def mark_dead(self, rid: str, line: str) -> None:
        """`rid` is dead to the mission (its token vanished, or it is overdue): seen gone; if
        that is news, logged (`line`), in the event log and the store."""
        self.stuck_watch.touch(rid)
        self.saw_die(rid)
        if self.m.on_lost(rid):
            self._log(fx.warning, line)
            self._event_lost(rid)
            self._save_robot(rid)
            self._save_failure(rid)

    # -- messages ---------------------------------------------------------------------------

    def _robot_message(self, rid: str, state: bool, msg: p.Message,
                       stamp: float | None = None) -> None:
        """A message from robot `rid` (decoded and authenticated by `auth.open`; `stamp`:
        its envelope's time, wall)."""
        if self.doubtful.items:
            self.doubts()
        self.progress_seen.heard_from(rid, self._wall())  # alive and stuck? (`contact`)
        self.stuck_watch.touch(rid)
        p.expect_type(msg, (p.RobotState,) if state else EVENTS)
        t = getattr(msg, "t", None)
        if self.sim_now is not None and t is not None and t > self.sim_now:
            self.sim_now = t  # what a robot did at t may come before the tick that says t
        m = self.m
        if m.plan is not None and rid not in m.plan.robots and rid not in m.robots:
            raise ProtocolError("unknown-robot", f"robot {rid!r} is not part of this mission")
        if isinstance(msg, (p.RoomInspected, p.RoomIgnored)) and claims.on_walk(
                self.walks_of(rid), msg.room, msg.step):
            self.decided[rid] = max(self.decided.get(rid, 0), msg.step + 1)
        if isinstance(msg, p.RobotState):
            self._state(rid, msg, self._wall() if stamp is None else stamp)
        elif isinstance(msg, p.RoomInspected):
            # A counted-dead robot's own result is refused, unless it disputes the one we hold:
            # kept, the worse verdict stands and a third robot decides (refused, a cut-off
            # robot's late "unsafe" left another's leaky "safe" alone: test_sim_disputes.py).
            if rid in self.believed_dead() and not m.trust.would_dispute(msg.room, Result(
                    rid, msg.step, dict(msg.readings), tuple(msg.untrusted), msg.recheck)):
                if m.plans and rid in m.plans[-1].dead:
                    # Settled, once a plan left it out: a robot back after it was declared
                    # dead sends its last results on its own key, and its account listed a
                    # room the mission then waited for until the timeout (run 777661). Before
                    # that it may be alive after all, and its re-sends are taken (run 44067).
                    m.refused.setdefault(rid, set()).add(msg.room)
                    self._acks.add(rid)
                claims.refuse(claims.FROM_DEAD, f"result of {msg.room} on {rid}'s own key "
                              f"after {rid} was seen to die (its results come relayed)")
            self._result(msg)
        elif isinstance(msg, p.ResultRelay):
            if msg.of == rid:
                claims.check_relay(rid, msg.of, set())
            # Under visibility results travel robot to robot toward base (store and forward,
            # `robot_agent.forward`): a relay for a robot out of contact is the rule, and the
            # signatures below are what makes it its robot's word.
            if not self.carry and not self.deaths_seen(rid, f"relay:{msg.of}", [msg.of],
                                                            msg):
                return  # not for a robot seen dead (yet): held, then refused
            # Each is checked as if its own robot had sent it, signed by that robot for its
            # own key; one that is not makes the whole relay a lie: none of it is stored.
            home, inners = self.keys.robot_event(msg.of), []
            for one in msg.results:
                inners.append(p.decode(one, expect=p.RoomInspected, sender=msg.of))
                self.auth.check(home, inners[-1])
            for inner in inners:
                self._result(inner.msg, relayed_by=rid)
        elif isinstance(msg, p.RoomIgnored):
            if self._check_room(msg.room) and self.planned(rid, msg.room, msg.step, msg.epoch,
                                                           "ignore", msg):
                m.on_ignored(msg)
                if (rid, msg.room) not in self._ignored:
                    self._ignored.add((rid, msg.room))
                    self._event("ignored", {"robot": rid, "room": msg.room, "cost": msg.cost,
                                            "step": msg.step, "epoch": msg.epoch}, msg.t)
        elif isinstance(msg, p.RoomClaimed):
            if self._check_room(msg.room) and msg.room not in m.claims.get(rid, []) and (
                    self.planned(rid, msg.room, msg.step, msg.epoch, "claim", msg)):
                m.on_claim(msg)
                self._event("claim", {"robot": rid, "room": msg.room}, msg.t)
        elif isinstance(msg, p.ReplanCommit):
            if not self.deaths_seen(rid, "commit", msg.dead, msg):
                return  # deaths not seen (yet): held, then refused
            m.on_commit(msg)
            self._fetch_wanted = True
        elif isinstance(msg, p.RobotShutdown):
            self._shutdown(rid, msg)
        elif isinstance(msg, p.RelayDropped) and self._check_room(msg.room):
            self.heard_relay(msg)  # `contact`: listed in the report
        if rid in self.pending_end and not isinstance(msg, p.RobotShutdown):
            self._shutdown(rid, self.pending_end.pop(rid), held=True)  # is its end due now?

    def _state(self, rid: str, msg: p.RobotState, stamp: float) -> None:
        new = rid not in self.m.robots
        self.m.on_state(msg)
        self.heard_ahead(msg, stamp)  # its next contact, by its word (`contact`)
        if new:
            self._log(fx.info, f"robot {rid} joined (pid {msg.pid}, host {msg.host or '?'}, "
                      f"entrance {msg.entrance or 'any'})")
            self._event("joined", {"robot": rid, "pid": msg.pid, "host": msg.host,
                                   "entrance": msg.entrance})
        self.epoch_claim(rid, msg.epoch)
        if msg.epoch > self._latest_epoch():
            # Also from a robot counted dead: one cut off may have re-planned on its side, and
            # the mission waits for the plan it followed (`_plan_behind`); not fetching it
            # held a mission 300 s, until that robot gave up (found by the simulator).
            self._fetch_wanted = True

    def _shutdown(self, rid: str, msg: p.RobotShutdown, held: bool = False) -> None:
        view, walk = self.m.robots.get(rid), self.m.planned_walk(rid) or ()
        if view is not None and view.status != "dead" and not claims.walk_done(
                walk, max(view.step, self.decided.get(rid, 0)), self.s.mine.outside):
            # Believed once its own states, results and ignores reach the end of its walk
            # (`claims.walk_done`; an honest robot's come with it, before or after): a thief's,
            # while the robot is silent, had the mission end without it (found by the
            # simulator). As the robots do (`robot_agent.vetting.heard_end`).
            self.pending_end[rid] = msg
            return
        if held and view is not None and view.status != "dead" and self._wall() < (
                self.end_due.setdefault(rid, self._wall()) + CLAIM_HOLD_S):
            # One that came ahead of its walk's end waits CLAIM_HOLD_S more: the robot's own
            # end (sent again until acknowledged) comes directly, and its results with it. A
            # thief's, believed the instant the robot's last state came from out of contact,
            # ended the mission before those results (G60 max=5 run 444: 12 rooms missed).
            self.pending_end[rid] = msg
            return
        first = self.m.robots.get(rid) is None or self.m.robots[rid].final is None
        if not first and msg != self.m.robots[rid].final:
            # A robot shuts down once (and sends that account again until it is acked): two
            # different ones are its own and its thief's, and we cannot tell which is which.
            # The mission waits only for the rooms both list (an account listing rooms never
            # reported held missions open); the other's end is refused, and counted.
            view, both = self.m.robots[rid], set(msg.inspected)
            view.final = replace(view.final, inspected=[
                r for r in view.final.inspected if r in both])
            self._acks.add(rid)
            claims.refuse(claims.NOT_PLANNED, f"a second, different shutdown of {rid}")
        self.m.on_shutdown(msg)
        if first:
            self.changed_after_report |= self.code is not None
            self._save_robot(rid)
            self._event("shutdown", {"robot": rid, "status": msg.status, "exit": msg.exit,
                                     "cost": msg.cost, "inspected": msg.inspected,
                                     "path": msg.path}, msg.t)
            rooms = ",".join(msg.inspected) or "nothing"
            if msg.status == "recalled":
                self._log(fx.warning, f"robot {rid} came back after it was declared dead: "
                          f"recalled, its results kept (inspected {rooms})")
            else:
                self._log(fx.info, f"robot {rid} shut down via {msg.exit} after cost "
                          f"{msg.cost:g} (inspected {rooms})")
        self._acks.add(rid)

    def contest_ends(self, plan: p.Plan) -> None:
        """A survivors' plan that gives a robot held shut down work beyond what its end
        covers (its account's cost short of the route's): it took part in the round, so that
        end was not its own but a thief's, believed once its walk was done. It is active again
        and waited for, and its next end is believed as any (`_shutdown`). (Found by the
        simulator: G60 max=5 run 413, the mission ended while it did a dead robot's rooms.)"""
        for rid, route in sorted(plan.routes.items()):
            v = self.m.robots.get(rid)
            if v is None or v.final is None or v.status != "shutdown" or not claims.end_short(
                    v.final.cost, route):
                continue
            self._reject(ProtocolError(claims.NOT_PLANNED, f"{rid}'s shutdown after cost "
                                       f"{v.final.cost:g}: plan epoch {plan.epoch} gives it "
                                       f"work to cost {route[-1][1]:g}"),
                         self.keys.robot_event(rid))
            self._log(fx.warning, f"robot {rid}'s shutdown is contested by plan epoch "
                      f"{plan.epoch}: waiting for it")
            v.final, v.status, v.activity = None, "active", "contested"
            self.end_due.pop(rid, None)
            self._save_robot(rid)
            self._robot_alive(rid, rid in self.robot_tokens)

    def _result(self, msg: p.RoomInspected, relayed_by: str | None = None) -> None:
        rid = msg.robot
        if not (self._check_room(msg.room) and self.planned(rid, msg.room, msg.step, msg.epoch,
                                                            "result")):
            return  # for a plan epoch to come: neither stored nor acked, sent again
        stated, implied = msg.verdict, claims.understated(msg.verdict, msg.readings)
        if implied is not None:
            msg = replace(msg, verdict=implied.verdict, reasons=list(dict.fromkeys(
                [*implied.reasons, *msg.reasons])))
        if self.m.on_inspected(msg):
            if implied is not None:
                self._reject(ProtocolError(claims.UNDERSTATED, f"{rid} says {msg.room} is "
                                           f"{stated}, its readings say {implied.verdict}: "
                                           "stored as they say"), self.keys.robot_event(rid))
            self.changed_after_report |= self.code is not None
            via = "" if not relayed_by else f" (relayed by {relayed_by}: " + (
                f"{rid} died before it was stored)" if rid in self.believed_dead() or not (
                    self.carry) else f"{rid} out of contact)")
            self._log(fx.info, f"{rid} inspected {msg.room} at cost {msg.cost:g}: "
                      f"{msg.verdict}{via}")
            for kind, s in self.m.trust.suspect.get(rid, {}).items():
                if s.room == msg.room and s.step == msg.step:
                    self._log(fx.warning, f"robot {rid} sensor_suspect for {kind}: {s.why}")
            self._persist("add_result", msg.room, rid, {
                "verdict": msg.verdict, "reasons": list(msg.reasons),
                "readings": dict(msg.readings), "cost": msg.cost, "epoch": msg.epoch,
                "step": msg.step, "at": self.m.results[msg.room][-1].at,
                "relayed_by": relayed_by, "t": msg.t, "untrusted": list(msg.untrusted),
                "recheck": msg.recheck}
                | ({"inspected_at": msg.inspected_at} if msg.inspected_at is not None else {}))
            self._event("inspected", {"robot": rid, "room": msg.room, "cost": msg.cost,
                                      "step": msg.step, "epoch": msg.epoch,
                                      "verdict": msg.verdict, "relayed_by": relayed_by,
                                      "untrusted": list(msg.untrusted)}, msg.t)
        self._acks.add(rid)

    def _check_room(self, room: str) -> bool:
        if room not in self.s.mine.rooms:
            raise ProtocolError("unknown-room", f"room {room!r} is not in mine {self.s.mine.name}")
        return True

    def _send_acks(self) -> None:
        """Acknowledge what the event brought: the shell sends these puts only once the
        store writes (`Persist`) of their batch have committed."""
        disputed = {room: list(robots) for room, robots in self.m.trust.disputed().items()}
        for rid in sorted(self._acks):
            view = self.m.robots.get(rid)
            stored = self.m.stored_rooms(rid)
            refused = sorted(self.m.refused.get(rid, ()), key=natural_key)
            # Not final before we hold the plan it followed: once it leaves, its plan is gone.
            final = bool(view and view.final and set(view.final.inspected) <= {*stored, *refused}
                         and self._epochs.get(rid, 0) <= self._latest_epoch())
            self._out.append(fx.Put(self.keys.ack(rid), self._encode(
                p.Ack(robot=rid, rooms=stored, final=final, refused=refused,
                      disputed=disputed),
                self.keys.ack(rid)), latest=p.Ack.DROPPABLE))
        self._acks = set()

    def _latest_epoch(self) -> int:
        return self.m.plans[-1].epoch if self.m.plans else 0

    # -- store writes and the event log -----------------------------------------------------

    def _persist(self, op: str, *args: Any) -> None:
        self._out.append(fx.Persist(op, args))

    def _save_robot(self, rid: str) -> None:
        v = self.m.robots[rid]
        self._persist("save_robot", rid, {name: getattr(v, name) for name in ROBOT_FIELDS}
                      | {"final": asdict(v.final) if v.final else None})

    def _save_failure(self, rid: str) -> None:
        self._event("failure", dict(self.m.failure(rid)))

    def _event(self, kind: str, data: dict, t: float | None = None) -> None:
        """Add one event to the mission's event log (the store), stamped with the time on the
        mission's clock: simulated seconds (the sender's stamp, else the clock's last tick),
        or wall seconds since the plan."""
        if t is None:
            if self.sim_now is not None:
                t = self.sim_now
            elif self.m.plan_at is not None:
                t = round(self._wall() - self.m.plan_at, 4)
        self._persist("add_event", kind, self._wall(), {**data, "t": t})

    def _event_lost(self, rid: str, t: float | None = None) -> None:
        """A robot's death in the event log, once, whether its token vanished first or a
        survivors' plan told us (at simulated time `t`)."""
        if rid not in self._lost and rid in self.m.robots:
            self._lost.add(rid)
            if self.sim_now is not None:
                t = self.sim_now if t is None else t
                self.m.death_t.setdefault(rid, t)
            v = self.m.robots[rid]
            self._event("lost", {"robot": rid, "room": v.room, "step": v.step}, t)
