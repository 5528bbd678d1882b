"""The robot process: owns one Zenoh session, a liveliness token and the loop.

Loop: join (announce state until a plan arrives), then for each room of its route: travel (cost x
time scale seconds, reading the bus meanwhile), decide with `Brain`, claim and inspect through
the sensor queryables, broadcast. At the outside it waits in reserve until every room is
inspected (a robot that dies later may leave rooms for it), then shuts down and waits until the
coordinator has stored every result before withdrawing its token.

Failures: when robots die it takes part in a re-plan round (see `brain`) and serves the plan it
follows on ``robot/<id>/plan``. If it was frozen or cut off long enough to be declared dead, it
finds out (a plan or a commit lists it dead), inspects nothing more, hands over the results it
holds and shuts down as `recalled`.
"""

from __future__ import annotations

import logging
import math
import os
import resource
import socket
import time
from dataclasses import dataclass, field

import msgpack
import zenoh

from qlacs_kernel import protocol as p
from qlacs_kernel.bus import (
    BusSettings,
    Delivery,
    Inbox,
    Rejections,
    StopFlag,
    close_or_exit,
    open_session,
    reliable_put,
)
from qlacs_kernel.errors import ConfigError, MineError, ProtocolError
from qlacs_kernel.keys import SENSOR_KINDS, Keys, check_id, natural_key
from qlacs_kernel.mine import Mine, build_mine
from qlacs_kernel.simclock import CLOCKS, SIM, SIM_DIGITS, WALL
from robot_agent.brain import Brain
from robot_agent.qlearning import IGNORE, INSPECT, SHUTDOWN
from robot_agent.sensing import read_room

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_NOT_IN_PLAN, EXIT_ABORTED = 0, 1, 3, 4
RESEND_S = 1.0  # how often unconfirmed results are sent again
JOIN_ANNOUNCE_S = 0.25  # how often a robot announces itself while it waits for a plan,
JOIN_CALM_AFTER_S = 2.0  # for this long; after that
JOIN_CALM_S = 1.0  # this often
COMMIT_RESEND_S = 0.5  # how often an open re-plan commit is sent again
CLOCK_RESEND_S = 0.5  # simulated clock: how often an unchanged ClockWait is sent again
FETCH_EVERY_S = 1.0  # how often to look for a newer plan when others follow one
LEADER_WAIT_S = 30.0  # how long to wait for the round leader's plan before computing it too
LEADER_FETCH_S = 0.5  # how often to ask the round leader for it meanwhile
SUSPECT_S = 2.0  # after a freeze, how long deaths are doubted and nothing is decided


@dataclass(frozen=True, slots=True)
class AgentSettings:
    robot: str
    mission: str
    bus: BusSettings
    entrance: str | None = None
    time_scale: float = 0.1  # seconds per unit of edge cost
    sensor_timeout_s: float = 1.0
    sensor_attempts: int = 3
    join_timeout_s: float = 60.0  # how long to wait for a plan
    ack_timeout_s: float = 300.0  # how long to wait for the store at shutdown (it may restart)
    state_period_s: float = 1.0
    clock: str = WALL  # wall: travel takes real time; sim: the mission's simulated clock


@dataclass
class _Run:
    path: list[str] = field(default_factory=list)
    inspected: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)
    cost: float = 0.0
    step: int = 0
    status: str = "joining"
    unacked: dict[str, bytes] = field(default_factory=dict)  # room -> encoded RoomInspected
    final_acked: bool = False
    aborted: str | None = None
    recalled: bool = False


class Agent:
    def __init__(self, settings: AgentSettings, session: zenoh.Session, stop: StopFlag) -> None:
        self.s = settings
        self.keys = Keys(settings.mission)
        self.session = session
        self.stop = stop
        self.enc = p.Encoder(settings.robot)
        self.brain = Brain(settings.robot, outside="H")
        self.run_ = _Run()
        self.rejected = Rejections(f"robot {settings.robot}")
        self.inbox = Inbox(session, stop)
        self._last_state = 0.0
        self._last_resend = 0.0
        self._entrance: str | None = settings.entrance
        self._host = socket.gethostname()
        self.mine: Mine | None = None  # built from the first plan, for re-planning
        self.plan: p.Plan | None = None
        self._plan_payload: bytes | None = None
        self._last_commit = 0.0
        self._announced: p.ReplanCommit | None = None
        self._leader_wait: tuple[object, float, float] | None = None  # (round, since, asked)
        #: Results other robots published that the store has not acknowledged yet, as they
        #: were sent: robot -> room -> payload. Relayed to the store if their robot dies.
        self.held: dict[str, dict[str, bytes]] = {}
        self._last_relay = 0.0
        self._last_fetch = 0.0
        self._ahead = False  # another robot follows a newer plan than ours
        self._tick = time.monotonic()
        self._suspect_until = 0.0  # after a freeze: decide nothing, doubt deaths, until then
        self._suspect_deaths: set[str] = set()
        self._cut_off = False  # no sensor nor coordinator answers: a cut link, not a fault
        self._coordinator_up = self._sensors_up = False  # their liveliness tokens are there
        self._cut_since = 0.0
        self._drop_until = 0.0
        self._delay_until = 0.0
        self._delay_by = 0.0
        self._delayed: list[tuple[float, str, bytes]] = []
        self._asked: dict[tuple[str, str], object] = {}  # (room, kind) -> replies on their way
        # The simulated clock (--clock sim): the last tick, what we wait for, what we tell it.
        self.sim = settings.clock == SIM
        self._now, self._seen = 0.0, 0
        self._until: float | None = None
        self._waiting = False  # waiting for the clock or for others, not busy
        self._heard: dict[str, int] = {}  # robot -> visits of its route we know it decided
        self._gone: set[str] = set()  # robots whose liveliness we saw vanish
        self._told: tuple | None = None
        self._last_told = 0.0

    # -- bus ----------------------------------------------------------------------------------

    def _subscribe(self) -> None:
        k = self.keys
        self.inbox.subscribe(k.plan, "plan")
        self.inbox.subscribe(k.robot_events, "event")
        self.inbox.subscribe(k.robot_states, "state")
        self.inbox.subscribe(k.acks, "ack")
        self.inbox.subscribe(k.control, "control")
        self.inbox.subscribe(k.fault(self.s.robot), "fault")
        self.inbox.watch_liveliness(k.alive_all("robot"), "alive")
        self.inbox.watch_liveliness(k.alive_all("coordinator"), "coordinator-alive")
        self.inbox.watch_liveliness(k.alive_all("sensors"), "sensors-alive")
        self.inbox.serve(k.robot_plan(self.s.robot), "plan-query",
                         answer=lambda: self._plan_payload)
        if self.sim:
            self.inbox.subscribe(k.clock_tick, "tick")

    def _handle(self, d: Delivery) -> None:
        try:
            self._dispatch(d)
        except ProtocolError as err:
            self.rejected.add(err, d.key)

    def _dispatch(self, d: Delivery) -> None:
        chunks = self.keys.chunks(d.key)
        if d.channel == "sensors-alive":
            self._sensors_up = d.put
            return
        if d.channel == "coordinator-alive":
            self._coordinator_up = d.put
            if d.put:  # a (re)started coordinator: send it what it may not have, now
                self._last_resend = self._last_relay = 0.0
            return
        if d.channel == "tick":
            tick = p.decode(d.payload, expect=p.ClockTick).msg
            if tick.seq > self._seen:
                self._now, self._seen = tick.now, tick.seq
            return
        if d.channel == "alive":
            if not d.put and len(chunks) == 3:
                self._gone.add(chunks[2])
                if self._suspect_until:
                    self._suspect_deaths.add(chunks[2])  # checked when the suspicion ends
                else:
                    self.brain.heard_dead(chunks[2], time.time())
                    self._last_relay = 0.0  # its unacknowledged results go to the store now
            return
        if d.channel in ("event", "state"):
            if len(chunks) != 3:
                raise ProtocolError("shape", f"unexpected key {d.key}")
            sender = chunks[1]
            if sender == self.s.robot:
                return  # our own publication
            env = p.decode(d.payload, sender=sender,
                           expect=(p.RobotState, p.RoomInspected, p.RoomIgnored, p.RobotShutdown,
                                   p.RoomClaimed, p.ReplanCommit, p.ResultRelay))
            if isinstance(env.msg, p.RoomInspected):
                self.held.setdefault(sender, {})[env.msg.room] = bytes(d.payload)
            self._learn(env.msg)
            return
        if d.channel == "plan":
            self._adopt(p.decode(d.payload, expect=p.Plan).msg, d.payload)
            return
        if d.channel == "fault":
            self._fault(p.decode(d.payload, expect=p.Fault).msg)
            return
        if d.channel == "ack":
            msg = p.decode(d.payload, expect=p.Ack).msg
            if len(chunks) != 2 or chunks[1] != msg.robot:
                raise ProtocolError("sender", f"ack for {msg.robot!r} on {d.key}")
            if msg.robot != self.s.robot:
                held = self.held.get(msg.robot, {})
                for room in msg.rooms:
                    held.pop(room, None)
                return
            for room in msg.rooms:
                self.run_.unacked.pop(room, None)
            if msg.final:
                self.run_.final_acked = True
            return
        if d.channel == "control":
            msg = p.decode(d.payload, expect=p.Abort).msg
            self.run_.aborted = msg.reason

    def _learn(self, msg: p.Message) -> None:
        b = self.brain
        self._heard_step(msg)
        t = getattr(msg, "t", None)
        if t is not None and t > self._now:
            # What another robot did at simulated time t may reach us before the tick that
            # says it is t: it is t at least, for what we do because of it.
            self._now = t
        if isinstance(msg, p.RobotState):
            b.heard_progress(msg.robot, msg.step)
            if msg.epoch > b.epoch and msg.robot not in b.dead:
                self._ahead = True
            for room, acts in msg.q.items():
                if acts:
                    b.heard_q(msg.robot, room, max(acts.values()), inspected=room in msg.inspected)
        elif isinstance(msg, p.RoomInspected):
            b.heard_q(msg.robot, msg.room, msg.q, inspected=True)
            b.heard_progress(msg.robot, msg.step + 1)
        elif isinstance(msg, p.RoomIgnored):
            b.heard_q(msg.robot, msg.room, msg.q, inspected=False)
            b.heard_progress(msg.robot, msg.step + 1)
        elif isinstance(msg, p.RobotShutdown):
            b.heard_progress(msg.robot, len(b.routes.get(msg.robot, ())))
            b.heard_done(msg.robot)
        elif isinstance(msg, p.ReplanCommit):
            b.heard_commit(msg, time.time())

    def _adopt(self, plan: p.Plan, payload: bytes) -> None:
        """Follow a newer plan (the coordinator's, or one the survivors computed)."""
        if plan.epoch <= self.brain.epoch:
            return
        routes = {robot: _walk(robot, walk, plan.outside) for robot, walk in plan.routes.items()}
        if self.mine is None and plan.edges:
            self.mine = _plan_mine(plan)
        self.plan, self._plan_payload = plan, payload
        self.brain.outside = plan.outside
        self.brain.set_plan(plan.epoch, routes, set(plan.dead), plan.rooms)
        self._ahead = False
        mine = routes.get(self.s.robot)
        if mine is not None:
            if plan.epoch == 1:
                self._entrance = mine[0][0]
            ahead = mine[self.run_.step:] if plan.epoch > 1 else mine
            log.info("plan epoch %d (by %s): %s", plan.epoch, plan.by,
                     f"route {_show_route(ahead)} (cost {mine[-1][1]:g})" if ahead
                     else "nothing more for us: staying outside in reserve")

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

    def _tell_clock(self, now: float) -> None:
        """Simulated clock: say what we wait for, on every change and every CLOCK_RESEND_S.
        Busy unless waiting (travelling, in reserve, for another robot's decision) with no
        re-plan round open or due and no doubt about a freeze."""
        b = self.brain
        busy = (not self._waiting or b.round is not None or bool(self._suspect_until)
                or (b.epoch > 0 and not self.run_.recalled and b.needs_round()))
        told = (self._seen, busy, None if busy else self._until, self.run_.step,
                tuple(sorted(self._heard.items())), tuple(sorted(self._gone)),
                len(self.run_.inspected))
        if told == self._told and now - self._last_told < CLOCK_RESEND_S:
            return
        self._told, self._last_told = told, now
        reliable_put(self.session, self.keys.clock_wait(self.s.robot), self.enc.encode(
            p.ClockWait(robot=self.s.robot, seen=told[0], busy=busy, until=told[2],
                        step=told[3], heard=dict(told[4]), gone=list(told[5]),
                        inspected=told[6])))

    def _sim_wait(self, until: float | None) -> None:
        """Wait (reading the bus) for one pump: for simulated time `until`, or for others."""
        self._waiting, self._until = True, until
        try:
            self._pump(0.05)
        finally:
            self._waiting, self._until = False, None

    def _t(self) -> float | None:
        """The simulated time to stamp on what we publish (None on the wall clock)."""
        return self._now if self.sim else None

    def _fault(self, f: p.Fault) -> None:
        """An injected fault aimed at us: drop or delay our outgoing messages for a while."""
        now = time.monotonic()
        if f.action == "drop":
            span = _number(f.params.get("for"))
            self._drop_until = now + span
            log.warning("fault: dropping every outgoing message for %.1f s", span)
        elif f.action == "delay":
            span = _number(f.params.get("for"))
            self._delay_by = _number(f.params.get("by"))
            self._delay_until = now + span
            log.warning("fault: delaying every outgoing message by %.2f s for %.1f s",
                        self._delay_by, span)
        elif f.action == "clear":
            self._drop_until = self._delay_until = 0.0
        else:
            raise ProtocolError("shape", f"fault action {f.action!r} is not one a robot takes")

    def _pump(self, timeout: float) -> None:
        """Handle what arrived, waiting up to `timeout` for the first delivery."""
        self._check_gap()
        wait = max(0.0, timeout)
        d = self.inbox.get(timeout=wait)
        self._check_gap(allowed=wait)
        if d is not None:
            self._handle(d)
        for d in self.inbox.drain():
            self._handle(d)
        self._housekeeping()
        self._tick = time.monotonic()

    def _check_gap(self, allowed: float = 0.0) -> None:
        """A robot that did not run for longer than its lease (frozen, SIGSTOPped, starved)
        may have been declared dead meanwhile, and the deaths it sees next may only be its own
        links timing out. For a while it decides nothing and checks deaths before believing
        them, and it looks for the plan the others made meanwhile."""
        now = time.monotonic()
        gap = now - self._tick - allowed
        if gap > self._freeze_threshold():
            log.warning("this robot did not run for %.1f s (frozen?); checking whether its "
                        "work was reassigned before it decides anything", gap)
            self._suspect_until = now + SUSPECT_S
            self._last_fetch = 0.0
        self._tick = now

    def _freeze_threshold(self) -> float:
        """A pause longer than this (beyond any wait we chose) may have cost us our lease."""
        return max(0.75 * self.s.bus.lease_ms / 1000.0, 0.25)

    def _suspicion(self, now: float) -> None:
        """While suspect: fetch plans; at the end, keep only the deaths liveliness confirms.
        Cut off: suspect until the coordinator answers again."""
        if now - self._last_fetch >= 0.5:
            self._fetch_plans()
        if now < self._suspect_until:
            return
        if self._cut_off:
            if not self._reachable():
                if time.monotonic() - self._cut_since > self.s.join_timeout_s:
                    log.error("no contact for %.0f s: giving up, handing over what this "
                              "robot holds", time.monotonic() - self._cut_since)
                    self._cut_off = False
                    self._recall()
                    return
                self._suspect_until = time.monotonic() + SUSPECT_S
                return
            self._cut_off = False
            log.warning("back in contact: checking whether this robot's work was reassigned "
                        "meanwhile")
            self._fetch_plans()
        self._suspect_until = 0.0
        alive: set[str] = set()
        for reply in self.session.liveliness().get(self.keys.alive_all("robot"), timeout=1.0):
            if reply.ok is not None:
                chunks = self.keys.chunks(str(reply.ok.key_expr))
                if len(chunks) == 3:
                    alive.add(chunks[2])
        for rid in sorted(self._suspect_deaths - alive):
            self.brain.heard_dead(rid, time.time())
        for rid in sorted(alive):  # counted dead before we knew we were cut off
            self.brain.heard_alive(rid)
        self._suspect_deaths.clear()

    def _housekeeping(self) -> None:
        now = time.monotonic()
        if now - self._last_state >= self.s.state_period_s:
            self._publish_state()
        if self.run_.unacked and now - self._last_resend >= RESEND_S:
            # Results the store has not confirmed yet go out again until it does.
            self._last_resend = now
            for payload in list(self.run_.unacked.values()):
                self._put(self.keys.robot_event(self.s.robot), payload)
        if now - self._last_relay >= RESEND_S:
            self._relay(now)
        if self._delayed:
            due = [x for x in self._delayed if x[0] <= now]
            self._delayed = [x for x in self._delayed if x[0] > now]
            for _, key, payload in due:
                reliable_put(self.session, key, payload)
        if self._suspect_until:
            self._suspicion(now)
        if self.brain.epoch > 0 and not self.run_.recalled:
            self._rounds(now)
        if self.sim and self.brain.epoch > 0:
            self._tell_clock(now)

    def _holding_for_dead(self) -> bool:
        """Results of dead robots we hold that the store has not acknowledged: we stay until
        it has them (we may be the last who heard them)."""
        return any(rooms and rid in self.brain.dead for rid, rooms in self.held.items())

    def _relay(self, now: float) -> None:
        """Send on the unacknowledged results of dead robots (every survivor does: the store
        keeps one copy)."""
        self._last_relay = now
        for rid, rooms in self.held.items():
            if rooms and rid in self.brain.dead:
                self._publish_event(p.ResultRelay(robot=self.s.robot, of=rid,
                                                  results=list(rooms.values())))

    def _rounds(self, now: float) -> None:
        """Open, refresh or close a re-plan round (see `brain`)."""
        b = self.brain
        if b.declared_dead():
            self._recall()
            return
        if self._cut_off:
            return  # nothing is decided while cut off, rounds included
        if b.round is None:
            if b.needs_round():
                self._commit(b.open_round(self.run_.step, time.time()))
            elif self._ahead and now - self._last_fetch >= FETCH_EVERY_S:
                self._fetch_plans()
            return
        if b.all_inspected():
            b.cancel_round()
            return
        dead = frozenset((b.dead | b.plan_dead) & set(b.routes))
        if dead != b.round.dead:
            self._commit(b.open_round(self.run_.step, time.time()))
        elif b.round_ready():
            if b.participants() == [self.s.robot] and not (
                    self._coordinator_up or self._sensors_up):
                # Everyone else gone at once, the coordinator and the sensors too: our link is
                # cut (our side of a cut closes links late, one by one), and alone, without
                # sensors, there is nothing to plan for.
                b.cancel_round()
                self._enter_cut_off("every other process vanished")
            elif b.round_leader() == self.s.robot or self._leader_late(now):
                self._replan()
            else:
                self._ask_leader(b.round_leader(), now)
                if b.round is not None and now - self._last_commit >= COMMIT_RESEND_S:
                    self._commit(b.round.commit)  # the leader may have missed ours
        elif now - self._last_commit >= COMMIT_RESEND_S:
            self._commit(b.round.commit)

    def _leader_late(self, now: float) -> bool:
        """The round leader's plan has not come for LEADER_WAIT_S: compute it ourselves (the
        same plan: it depends only on the commits)."""
        w = self._leader_wait
        if w is None or w[0] is not self.brain.round:
            self._leader_wait = (self.brain.round, now, 0.0)
            return False
        if now - w[1] < LEADER_WAIT_S:
            return False
        log.warning("no plan from round leader %s within %.0f s: computing it here",
                    self.brain.round_leader(), LEADER_WAIT_S)
        return True

    def _ask_leader(self, leader: str, now: float) -> None:
        """Fetch the round's plan from its leader (the coordinator, when up, republishes it
        too, and `_adopt` takes whichever comes first)."""
        assert self._leader_wait is not None
        rd, since, asked = self._leader_wait
        if now - asked < LEADER_FETCH_S:
            return
        self._leader_wait = (rd, since, now)
        self._adopt_replies(self.keys.robot_plan(leader))

    def _commit(self, commit: p.ReplanCommit) -> None:
        """Publish our commit (again: a lost one would stall the round)."""
        if self.brain.round is not None and commit is not self._announced:
            self._announced = commit
            log.info("robot(s) %s lost: will stand at %s (step %d, cost %g) until the survivors "
                     "agree on a new plan", ",".join(commit.dead), commit.room, commit.step,
                     commit.cost)
        self._last_commit = time.monotonic()
        self._publish_event(commit)

    def _replan(self) -> None:
        """Every survivor's commit is in: compute the plan they all compute, and follow it."""
        b = self.brain
        assert b.round is not None and self.plan is not None
        if self.mine is None:
            log.error("the plan carries no map of the mine: cannot re-plan; carrying on")
            b.cancel_round()
            return
        routes, makespan, bound, secs = b.compute_round(self.mine, self.plan.seed)
        plan = p.Plan(epoch=b.epoch + 1, planner="minmax", seed=self.plan.seed,
                      mine=self.plan.mine, outside=self.plan.outside, rooms=list(b.rooms),
                      routes={r: [[room, cost] for room, cost in w] for r, w in routes.items()},
                      makespan=makespan, lower_bound=bound, planning_time_s=secs,
                      dead=sorted(b.round.dead | b.plan_dead, key=natural_key), by=self.s.robot,
                      made_at=time.time(), edges=self.plan.edges, exits=self.plan.exits,
                      t=self._t())
        self._adopt(plan, self.enc.encode(plan))
        self._tick = time.monotonic()  # planning a large mine takes a while: not a freeze

    def _recall(self) -> None:
        if not self.run_.recalled:
            self.run_.recalled = True
            log.warning("the others declared this robot dead and reassigned its rooms: "
                        "inspecting nothing more, handing over what it holds")

    def _fetch_plans(self, coordinator_only: bool = False) -> None:
        """Ask the coordinator and every robot for the plan they follow; adopt the newest."""
        self._last_fetch = time.monotonic()
        keys = (self.keys.plan,) if coordinator_only else (self.keys.plan, self.keys.robot_plans)
        for key in keys:
            self._adopt_replies(key)

    def _adopt_replies(self, key: str) -> None:
        """Ask `key` for the plan it serves and follow the newest that comes back."""
        for reply in self.session.get(key, timeout=0.5):
            if reply.ok is None:
                continue
            payload = reply.ok.payload.to_bytes()
            try:
                self._adopt(p.decode(payload, expect=p.Plan).msg, payload)
            except ProtocolError as err:
                self.rejected.add(err, key)
        self._tick = time.monotonic()  # waiting for the replies is not a freeze

    def _publish_state(self) -> None:
        self._last_state = time.monotonic()
        r = self.run_
        room = r.path[-1] if r.path else self._entrance
        msg = p.RobotState(robot=self.s.robot, pid=os.getpid(), entrance=self._entrance,
                           status=r.status, epoch=self.brain.epoch, room=room, step=r.step,
                           cost=r.cost, inspected=list(r.inspected), ignored=list(r.ignored),
                           q=self.brain.table.q, host=self._host)
        self._put(self.keys.robot_state(self.s.robot), self.enc.encode(msg))

    def _publish_event(self, msg: p.Message) -> bytes:
        payload = self.enc.encode(msg)
        self._put(self.keys.robot_event(self.s.robot), payload)
        return payload

    def _put(self, key: str, payload: bytes) -> None:
        """Publish, unless an injected fault drops or delays what we send."""
        now = time.monotonic()
        if now < self._drop_until:
            return
        if now < self._delay_until:
            self._delayed.append((now + self._delay_by, key, payload))
            return
        reliable_put(self.session, key, payload)

    # -- the mission --------------------------------------------------------------------------

    def run(self) -> int:
        token = self.session.liveliness().declare_token(self.keys.alive("robot", self.s.robot))
        try:
            self._subscribe()
            code = self._mission()
        finally:
            self.inbox.close()
            token.undeclare()
        return code

    def _mission(self) -> int:
        if not self._join():
            return EXIT_ABORTED if self.stop.is_set() or self.run_.aborted else EXIT_FAILED
        if self.s.robot not in self.brain.routes:
            log.error("robot %s is not part of the plan of mission %s (planned: %s)",
                      self.s.robot, self.s.mission, ", ".join(self.brain.routes) or "none")
            return EXIT_NOT_IN_PLAN
        self.run_.status = "moving"
        while True:
            if self.stop.is_set() or self.run_.aborted:
                return EXIT_ABORTED
            if self.brain.declared_dead():
                self._recall()
            if self.run_.recalled:
                return self._shutdown()
            step = self.run_.step
            if step < len(self.brain.route):
                if self._travel_to(step):
                    self._decide(step)
            elif self._reserve_over():
                return self._shutdown()
            else:
                self.run_.status = "reserve"
                if self.sim:
                    self._sim_wait(None)
                else:
                    self._pump(0.05)

    def _reserve_over(self) -> bool:
        """Outside, in reserve: done once every room is inspected, or once nobody is left who
        could still give us work (no round due, every other live robot outside too)."""
        b = self.brain
        if b.all_inspected():
            return True
        if b.round is not None or b.needs_round():
            return False
        busy = [r for r in b.participants() if r != self.s.robot and not b.idle(r)]
        if not busy:
            log.warning("rooms %s are not inspected and no robot is left to plan them",
                        ",".join(r for r in b.rooms if r not in b.inspected_by))
        return not busy

    def _join(self) -> bool:
        """Announce ourselves until a plan arrives (fetching it too, in case we came late)."""
        started = time.monotonic()
        deadline = started + self.s.join_timeout_s
        next_fetch = 0.0
        self.run_.status = "waiting"
        while self.brain.epoch == 0:
            if self.stop.is_set() or self.run_.aborted:
                return False
            if time.monotonic() > deadline:
                log.error("no plan for mission %s within %.0f s: is the coordinator running and "
                          "reachable?", self.s.mission, self.s.join_timeout_s)
                return False
            if time.monotonic() >= next_fetch:
                # Often at first (a small mission plans in milliseconds), then calmly: while a
                # large mission is planned, dozens of robots asking 4 times a second would
                # take the CPU from the planner.
                calm = time.monotonic() - started > JOIN_CALM_AFTER_S
                next_fetch = time.monotonic() + (JOIN_CALM_S if calm else JOIN_ANNOUNCE_S)
                self._publish_state()
                self._fetch_plans(coordinator_only=True)
            self._pump(0.1)
        return True

    def _travel_to(self, step: int) -> bool:
        """Move along the edge into the room of `step` (the first room is where we stand).
        The route may change meanwhile (a re-plan keeps the visit we are walking to)."""
        if len(self.run_.path) > step:
            return True  # already there (a decision was interrupted)
        route = self.brain.route
        room, arrival = route[step]
        if self.sim:
            # Step 0 waits for the first tick (every robot starts at simulated time 0).
            until = 0.0 if step == 0 else round(self._now + (
                arrival - route[step - 1][1]) * self.s.time_scale, SIM_DIGITS)
            while not (self._seen >= 1 and self._now >= until):
                if self.stop.is_set() or self.run_.aborted or self.run_.recalled:
                    return False
                self._sim_wait(until)
        elif step > 0:
            duration = (arrival - route[step - 1][1]) * self.s.time_scale
            end = time.monotonic() + duration
            while True:
                left = end - time.monotonic()
                if self.stop.is_set() or self.run_.aborted or self.run_.recalled:
                    return False
                if left <= 0:
                    break
                self._pump(min(left, 0.05))
        self._check_gap()  # frozen on the way: find out before deciding anything here
        self.run_.path.append(room)
        self.run_.cost = arrival
        return True

    def _decide(self, step: int) -> bool:
        if step >= len(self.brain.route):
            return False  # the plan changed on the way: we were left out (recalled)
        room, cost = self.brain.route[step]
        self.run_.status = "deciding"
        while self._suspect_until or (action := self.brain.next_action(step)) is None:
            if self.stop.is_set() or self.run_.aborted or self.run_.recalled or (
                    step >= len(self.brain.route)):
                return False
            self.run_.status = "replanning" if self.brain.round else "deciding"
            if self.sim and not self._suspect_until:
                self._sim_wait(None)  # for another robot's decision: the clock may move
            else:
                self._pump(0.05)
        if room == self.brain.outside and step < len(self.brain.route) - 1:
            # Back from the reserve: passing the outside on the way in is no decision.
            self.run_.step = step + 1
            self.run_.status = "moving"
            self._publish_state()
            return True
        if action == INSPECT:
            self._publish_event(p.RoomClaimed(robot=self.s.robot, room=room,
                                              epoch=self.brain.epoch, step=step, cost=cost,
                                              t=self._t()))
            # Ask every sensor at once: the first reading is then waited for only once.
            self._asked = {(room, kind): self.session.get(self._sensor_selector(room, kind),
                                                          timeout=self.s.sensor_timeout_s)
                           for kind in SENSOR_KINDS}
            try:
                reading = read_room(self._sensor_query, room, timeout_s=self.s.sensor_timeout_s,
                                    attempts=self.s.sensor_attempts)
            except _Frozen:
                return False  # decided again once we know whether the room is still ours
            finally:
                self._asked = {}
            verdict = reading.verdict
            q = self.brain.act(step, INSPECT)
            self.run_.inspected.append(room)
            msg = p.RoomInspected(robot=self.s.robot, room=room, epoch=self.brain.epoch,
                                  step=step, cost=cost, verdict=verdict.verdict,
                                  reasons=list(verdict.reasons), readings=reading.values, q=q,
                                  t=self._t())
            self.run_.unacked[room] = self._publish_event(msg)
            self._last_resend = time.monotonic()
            log.info("inspected %s at cost %g: %s", room, cost, verdict.verdict)
        elif action == IGNORE:
            q = self.brain.act(step, IGNORE)
            if room not in self.run_.ignored and room not in self.run_.inspected:
                self.run_.ignored.append(room)
            self._publish_event(p.RoomIgnored(robot=self.s.robot, room=room,
                                              epoch=self.brain.epoch, step=step, cost=cost, q=q,
                                              t=self._t()))
        else:
            self.brain.act(step, SHUTDOWN)
        self.run_.step = step + 1
        self.run_.status = "moving" if self.run_.step < len(self.brain.route) else "reserve"
        self._publish_state()
        return True

    def _sensor_query(self, room: str, kind: str, timeout_s: float) -> p.SensorReading | None:
        """One sensor query (for `sensing.read_room`). A freeze while waiting (the reply
        window passed while we were stopped) aborts the whole reading: see `_Frozen`."""
        key = self.keys.sensor(room, kind)
        self._tick = time.monotonic()  # a slow sensor is not a freeze
        found = None
        replies = self._asked.pop((room, kind), None)  # asked already (first attempt)
        for reply in replies if replies is not None else self.session.get(
                self._sensor_selector(room, kind), timeout=timeout_s):
            if reply.ok is None or found is not None:
                continue
            try:
                msg = p.decode(reply.ok.payload.to_bytes(), expect=p.SensorReading).msg
            except ProtocolError as err:
                self.rejected.add(err, key)
                continue
            if msg.room == room and msg.kind == kind:
                found = msg
        if time.monotonic() - self._tick > timeout_s + self._freeze_threshold():
            self._check_gap(allowed=timeout_s)
            raise _Frozen(room)
        self._tick = time.monotonic()
        if found is None:
            log.warning("sensor %s in %s: no valid reply within %.1f s", kind, room, timeout_s)
            if not self._reachable():
                # Neither the sensors nor the coordinator: our link is cut, and the others
                # will soon count us dead and take our rooms. Decide nothing until they are
                # back; then, as after a freeze, find out whether this room is still ours.
                self._enter_cut_off(f"sensor {kind} in {room} did not answer")
                raise _Frozen(room)
        return found

    def _enter_cut_off(self, why: str) -> None:
        log.warning("%s, and neither the coordinator nor any robot answers: this robot is "
                    "cut off; deciding nothing until it is back in contact", why)
        self._cut_off, self._cut_since = True, time.monotonic()
        self._suspect_until = time.monotonic() + SUSPECT_S
        self._last_fetch = 0.0

    def _reachable(self) -> bool:
        """Whether the coordinator or another robot answers within a lease (their plan
        queryables, which their inbox threads answer even while their loops are busy)."""
        self._tick = time.monotonic()  # waiting for the answer is not a freeze
        timeout = self.s.bus.lease_ms / 1000.0
        own = self.keys.robot_plan(self.s.robot)
        try:
            asked = [self.session.get(key, timeout=timeout)
                     for key in (self.keys.plan, self.keys.robot_plans)]
            return any(reply.ok is not None and str(reply.ok.key_expr) != own
                       for replies in asked for reply in replies)
        finally:
            self._tick = time.monotonic()

    def _sensor_selector(self, room: str, kind: str) -> str:
        """The sensor's key; on the simulated clock with the time now, which the sensors use
        for faults that change with time (a drift)."""
        key = self.keys.sensor(room, kind)
        return f"{key}?t={self._now!r}" if self.sim else key

    def _shutdown(self) -> int:
        """At the outside: report, then keep re-sending until the store has everything."""
        r = self.run_
        r.status = "recalled" if r.recalled else "shutdown"
        outside = self.brain.outside
        exit_room = (r.path[-2] if len(r.path) >= 2 and r.path[-1] == outside else None)
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        final = p.RobotShutdown(
            robot=self.s.robot, pid=os.getpid(), entrance=r.path[0] if r.path else "",
            exit=exit_room, path=list(r.path), inspected=list(r.inspected),
            ignored=list(r.ignored), cost=r.cost, q_values=self.brain.table.q, rss_bytes=rss,
            learning_bytes=len(msgpack.packb(self.brain.table.q)), status=r.status,
            rejected=dict(self.rejected.counts), t=self._t())
        payload = self._publish_event(final)
        self._publish_state()
        deadline = time.monotonic() + self.s.ack_timeout_s
        next_send = time.monotonic() + 0.5
        while not (r.final_acked and not r.unacked and not self._holding_for_dead()):
            if self.stop.is_set():
                break
            if time.monotonic() > deadline:
                log.warning("the coordinator did not confirm our results within %.0f s; "
                            "%d result(s) unconfirmed", self.s.ack_timeout_s, len(r.unacked))
                return EXIT_FAILED
            if time.monotonic() >= next_send:
                next_send = time.monotonic() + 0.5
                self._put(self.keys.robot_event(self.s.robot), payload)
            if self.sim:
                self._sim_wait(None)  # the store's acks take no simulated time
            else:
                self._pump(0.05)
        if r.recalled:
            log.info("recalled after cost %g: inspected %s, every result handed over", r.cost,
                     ",".join(r.inspected) or "nothing")
        else:
            log.info("shut down at the outside via %s after cost %g: inspected %s", exit_room,
                     r.cost, ",".join(r.inspected) or "nothing")
        return EXIT_OK


class _Frozen(Exception):
    """We were stopped while reading the sensors of a room: the readings may be stale and the
    room may no longer be ours."""


def _walk(robot: str, walk: list, outside: str) -> list[tuple[str, float]]:
    """A route from a plan, checked: [[room, cost], ...] from cost 0, costs never decreasing,
    ending outside. Anything else is refused as a whole (the plan is not followed)."""
    ok = bool(walk) and all(
        isinstance(x, list) and len(x) == 2 and isinstance(x[0], str)
        and isinstance(x[1], (int, float)) and not isinstance(x[1], bool)
        and math.isfinite(x[1]) for x in walk)
    if ok:
        costs = [float(x[1]) for x in walk]
        ok = (costs[0] == 0 and all(a <= b for a, b in zip(costs, costs[1:]))
              and walk[-1][0] == outside)
    if not ok:
        raise ProtocolError("shape", f"plan route of {robot} is not a walk [[room, cost], ...] "
                            "from cost 0 to the outside")
    return [(x[0], float(x[1])) for x in walk]


def _plan_mine(plan: p.Plan) -> Mine | None:
    """The mine as the plan describes it (doors, exits, rooms in the coordinator's order, so
    that shortest paths and tie-breaks are the coordinator's)."""
    try:
        return build_mine(name=plan.mine, source="builtin:plan", edges=plan.edges,
                          exits=plan.exits, outside=plan.outside, rooms=plan.rooms)
    except MineError as err:
        log.error("the plan's map of the mine is unusable (%s): re-planning disabled", err)
        return None


def _show_route(walk: list[tuple[str, float]]) -> str:
    rooms = [r for r, _ in walk]
    return "-".join(rooms) if len(rooms) <= 16 else "-".join(rooms[:8]) + "-...-" + "-".join(
        rooms[-4:])


def _number(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value) or value < 0:
        raise ProtocolError("shape", f"fault parameter {value!r} is not a non-negative number")
    return float(value)


def run(settings: AgentSettings) -> int:
    """Run one robot to the end of its mission; returns the process exit code."""
    check_id(settings.robot, "robot id")
    if settings.time_scale < 0:
        raise ConfigError(f"--time-scale {settings.time_scale}: must be 0 or more")
    if settings.clock not in CLOCKS:
        raise ConfigError(f"--clock {settings.clock!r}: use one of {', '.join(CLOCKS)}")
    stop = StopFlag().install()
    session = open_session(settings.bus)
    code = EXIT_FAILED
    try:
        code = Agent(settings, session, stop).run()
    finally:
        close_or_exit(session, code)
    return code
