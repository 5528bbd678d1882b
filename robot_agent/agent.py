"""The robot process: owns one Zenoh session, a liveliness token and the loop.

Loop: join (announce state until a plan arrives), then for each room of its route: travel (cost x
time scale seconds, reading the bus meanwhile), decide with `Brain`, inspect through the sensor
queryables, broadcast; at the outside, shut down and wait until the coordinator has stored every
result before withdrawing its token.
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
from qlacs_kernel.errors import ConfigError, ProtocolError
from qlacs_kernel.hazards import classify, sensor_readings
from qlacs_kernel.keys import SENSOR_KINDS, Keys, check_id
from robot_agent.brain import Brain
from robot_agent.qlearning import IGNORE, INSPECT, SHUTDOWN

log = logging.getLogger(__name__)

EXIT_OK, EXIT_FAILED, EXIT_NOT_IN_PLAN, EXIT_ABORTED = 0, 1, 3, 4
RESEND_S = 1.0  # how often unconfirmed results are sent again
JOIN_ANNOUNCE_S = 0.25  # how often a robot announces itself while it waits for a plan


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
    ack_timeout_s: float = 15.0  # how long to wait for the store at shutdown
    state_period_s: float = 1.0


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
        self.inbox = Inbox(session)
        self._last_state = 0.0
        self._last_resend = 0.0
        self._entrance: str | None = settings.entrance
        self._host = socket.gethostname()

    # -- bus ----------------------------------------------------------------------------------

    def _subscribe(self) -> None:
        k = self.keys
        self.inbox.subscribe(k.plan, "plan")
        self.inbox.subscribe(k.robot_events, "event")
        self.inbox.subscribe(k.robot_states, "state")
        self.inbox.subscribe(k.ack(self.s.robot), "ack")
        self.inbox.subscribe(k.control, "control")
        self.inbox.watch_liveliness(k.alive_all("robot"), "alive")

    def _handle(self, d: Delivery) -> None:
        try:
            self._dispatch(d)
        except ProtocolError as err:
            self.rejected.add(err, d.key)

    def _dispatch(self, d: Delivery) -> None:
        chunks = self.keys.chunks(d.key)
        if d.channel == "alive":
            if not d.put and len(chunks) == 3:
                self.brain.heard_dead(chunks[2])
            return
        if d.channel in ("event", "state"):
            if len(chunks) != 3:
                raise ProtocolError("shape", f"unexpected key {d.key}")
            sender = chunks[1]
            if sender == self.s.robot:
                return  # our own publication
            env = p.decode(d.payload, sender=sender,
                           expect=(p.RobotState, p.RoomInspected, p.RoomIgnored, p.RobotShutdown))
            self._learn(env.msg)
            return
        if d.channel == "plan":
            self._adopt(p.decode(d.payload, expect=p.Plan).msg)
            return
        if d.channel == "ack":
            msg = p.decode(d.payload, expect=p.Ack).msg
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
        if isinstance(msg, p.RobotState):
            b.heard_progress(msg.robot, msg.step)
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

    def _adopt(self, plan: p.Plan) -> None:
        if plan.epoch <= self.brain.epoch:
            return
        routes = {robot: _walk(robot, walk, plan.outside) for robot, walk in plan.routes.items()}
        self.brain.outside = plan.outside
        self.brain.set_plan(plan.epoch, routes)
        mine = routes.get(self.s.robot)
        if mine is not None:
            self._entrance = mine[0][0]
            log.info("plan epoch %d: route %s (cost %g)", plan.epoch,
                     "-".join(r for r, _ in mine), mine[-1][1])

    def _pump(self, timeout: float) -> None:
        """Handle what arrived, waiting up to `timeout` for the first delivery."""
        d = self.inbox.get(timeout=max(0.0, timeout))
        if d is not None:
            self._handle(d)
        for d in self.inbox.drain():
            self._handle(d)
        self._housekeeping()

    def _housekeeping(self) -> None:
        now = time.monotonic()
        if now - self._last_state >= self.s.state_period_s:
            self._publish_state()
        if self.run_.unacked and now - self._last_resend >= RESEND_S:
            # Results the store has not confirmed yet go out again until it does.
            self._last_resend = now
            for payload in list(self.run_.unacked.values()):
                reliable_put(self.session, self.keys.robot_event(self.s.robot), payload)

    def _publish_state(self) -> None:
        self._last_state = time.monotonic()
        r = self.run_
        room = r.path[-1] if r.path else self._entrance
        msg = p.RobotState(robot=self.s.robot, pid=os.getpid(), entrance=self._entrance,
                           status=r.status, epoch=self.brain.epoch, room=room, step=r.step,
                           cost=r.cost, inspected=list(r.inspected), ignored=list(r.ignored),
                           q=self.brain.table.q, host=self._host)
        reliable_put(self.session, self.keys.robot_state(self.s.robot), self.enc.encode(msg))

    def _publish_event(self, msg: p.Message) -> bytes:
        payload = self.enc.encode(msg)
        reliable_put(self.session, self.keys.robot_event(self.s.robot), payload)
        return payload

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
        route = self.brain.route
        while self.run_.step < len(route):
            if not self._travel_to(self.run_.step) or not self._decide(self.run_.step):
                return EXIT_ABORTED
        return self._shutdown()

    def _join(self) -> bool:
        """Announce ourselves until a plan arrives (fetching it too, in case we came late)."""
        deadline = time.monotonic() + self.s.join_timeout_s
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
                next_fetch = time.monotonic() + JOIN_ANNOUNCE_S
                self._publish_state()
                self._fetch_plan()
            self._pump(0.1)
        return True

    def _fetch_plan(self) -> None:
        for reply in self.session.get(self.keys.plan, timeout=0.5):
            if reply.ok is not None:
                try:
                    self._adopt(p.decode(reply.ok.payload.to_bytes(), expect=p.Plan).msg)
                except ProtocolError as err:
                    self.rejected.add(err, self.keys.plan)

    def _travel_to(self, step: int) -> bool:
        """Move along the edge into the room of `step` (the first room is where we stand)."""
        route = self.brain.route
        room, arrival = route[step]
        if step > 0:
            duration = (arrival - route[step - 1][1]) * self.s.time_scale
            end = time.monotonic() + duration
            while True:
                left = end - time.monotonic()
                if self.stop.is_set() or self.run_.aborted:
                    return False
                if left <= 0:
                    break
                self._pump(min(left, 0.05))
        self.run_.path.append(room)
        self.run_.cost = arrival
        return True

    def _decide(self, step: int) -> bool:
        room, cost = self.brain.route[step]
        self.run_.status = "deciding"
        while (action := self.brain.next_action(step)) is None:
            if self.stop.is_set() or self.run_.aborted:
                return False
            self._pump(0.05)
        if action == INSPECT:
            readings = self._read_sensors(room)
            verdict = classify(readings)
            q = self.brain.act(step, INSPECT)
            self.run_.inspected.append(room)
            msg = p.RoomInspected(robot=self.s.robot, room=room, epoch=self.brain.epoch,
                                  step=step, cost=cost, verdict=verdict.verdict,
                                  reasons=list(verdict.reasons), readings=readings, q=q)
            self.run_.unacked[room] = self._publish_event(msg)
            self._last_resend = time.monotonic()
            log.info("inspected %s at cost %g: %s", room, cost, verdict.verdict)
        elif action == IGNORE:
            q = self.brain.act(step, IGNORE)
            if room not in self.run_.ignored and room not in self.run_.inspected:
                self.run_.ignored.append(room)
            self._publish_event(p.RoomIgnored(robot=self.s.robot, room=room,
                                              epoch=self.brain.epoch, step=step, cost=cost, q=q))
        else:
            self.brain.act(step, SHUTDOWN)
        self.run_.step = step + 1
        self.run_.status = "moving"
        self._publish_state()
        return True

    def _read_sensors(self, room: str) -> dict[str, float | None]:
        """Both sensors' readings; a sensor that does not answer in time leaves its values None."""
        values: dict[str, float | None] = {}
        for kind in SENSOR_KINDS:
            got = self._query_sensor(room, kind)
            for name in sensor_readings(kind):
                values[name] = p.finite_or_none(got.get(name)) if got else None
        return values

    def _query_sensor(self, room: str, kind: str) -> dict[str, float | None] | None:
        key = self.keys.sensor(room, kind)
        for attempt in range(1, self.s.sensor_attempts + 1):
            for reply in self.session.get(key, timeout=self.s.sensor_timeout_s):
                if reply.ok is None:
                    continue
                try:
                    msg = p.decode(reply.ok.payload.to_bytes(), expect=p.SensorReading).msg
                except ProtocolError as err:
                    self.rejected.add(err, key)
                    continue
                if msg.room == room and msg.kind == kind:
                    return msg.values
            log.warning("sensor %s in %s: no valid reply (attempt %d of %d)", kind, room,
                        attempt, self.s.sensor_attempts)
        return None

    def _shutdown(self) -> int:
        """At the outside: report, then keep re-sending until the store has everything."""
        r = self.run_
        r.status = "shutdown"
        exit_room = r.path[-2] if len(r.path) >= 2 else None
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        final = p.RobotShutdown(
            robot=self.s.robot, pid=os.getpid(), entrance=r.path[0], exit=exit_room,
            path=list(r.path), inspected=list(r.inspected), ignored=list(r.ignored), cost=r.cost,
            q_values=self.brain.table.q, rss_bytes=rss,
            learning_bytes=len(msgpack.packb(self.brain.table.q)))
        payload = self._publish_event(final)
        self._publish_state()
        deadline = time.monotonic() + self.s.ack_timeout_s
        next_send = time.monotonic() + 0.5
        while not (r.final_acked and not r.unacked):
            if self.stop.is_set():
                break
            if time.monotonic() > deadline:
                log.warning("the coordinator did not confirm our results within %.0f s; "
                            "%d result(s) unconfirmed", self.s.ack_timeout_s, len(r.unacked))
                return EXIT_FAILED
            if time.monotonic() >= next_send:
                next_send = time.monotonic() + 0.5
                reliable_put(self.session, self.keys.robot_event(self.s.robot), payload)
            self._pump(0.05)
        log.info("shut down at the outside via %s after cost %g: inspected %s", exit_room,
                 r.cost, ",".join(r.inspected) or "nothing")
        return EXIT_OK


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


def run(settings: AgentSettings) -> int:
    """Run one robot to the end of its mission; returns the process exit code."""
    check_id(settings.robot, "robot id")
    if settings.time_scale < 0:
        raise ConfigError(f"--time-scale {settings.time_scale}: must be 0 or more")
    stop = StopFlag().install()
    session = open_session(settings.bus)
    code = EXIT_FAILED
    try:
        code = Agent(settings, session, stop).run()
    finally:
        close_or_exit(session, code)
    return code
