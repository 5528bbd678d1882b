"""The coordinator process: waits for the robots and the sensors, plans, publishes the routes,
collects every inspection (acknowledging each to its robot), decides completion and writes the
report. It exits when every planned robot has shut down or died: 0 if the mission completed."""

from __future__ import annotations

import logging
import os
import resource
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from coordinator.mission import Mission
from coordinator.routes import check_entrances, default_entrances, make_plan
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
from qlacs_kernel.errors import ConfigError, ProtocolError, QlacsError
from qlacs_kernel.files import write_json
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine import Mine

log = logging.getLogger(__name__)

EXIT_COMPLETE, EXIT_INCOMPLETE, EXIT_ABORTED = 0, 1, 3


@dataclass(frozen=True, slots=True)
class CoordinatorSettings:
    mission: str
    bus: BusSettings
    mine: Mine
    robots: int
    planner: str = "minmax"
    seed: int = 1
    report: Path | None = None
    join_timeout_s: float = 60.0
    mission_timeout_s: float = 3600.0
    time_budget_s: float | None = None


class Coordinator:
    def __init__(self, s: CoordinatorSettings, session: zenoh.Session, stop: StopFlag) -> None:
        self.s = s
        self.keys = Keys(s.mission)
        self.session = session
        self.stop = stop
        self.enc = p.Encoder("coordinator")
        self.m = Mission(s.mission, s.mine, s.robots, s.planner, s.seed)
        self.rejected = Rejections("coordinator")
        self.inbox = Inbox(session)
        self.sensors_alive: set[str] = set()
        self.robot_tokens: set[str] = set()
        self.plan_payload: bytes | None = None

    def run(self) -> int:
        k = self.keys
        token = self.session.liveliness().declare_token(k.alive("coordinator", "main"))
        self.inbox.subscribe(k.robot_states, "state")
        self.inbox.subscribe(k.robot_events, "event")
        self.inbox.watch_liveliness(k.alive_all("robot"), "robot-alive")
        self.inbox.watch_liveliness(k.alive_all("sensors"), "sensors-alive")
        self.inbox.serve(k.plan, "plan-query")
        self.inbox.serve(k.snapshot, "snapshot-query")
        log.info("coordinator for mission %s: mine %s (%d rooms), waiting for %d robot(s)",
                 self.s.mission, self.s.mine.name, len(self.s.mine.rooms), self.s.robots)
        try:
            code = self._loop()
            self._finish()
        finally:
            self.inbox.close()
            token.undeclare()
        return code

    # -- the loop -----------------------------------------------------------------------------

    def _loop(self) -> int:
        join_deadline = time.monotonic() + self.s.join_timeout_s
        mission_deadline: float | None = None
        while True:
            if self.stop.is_set():
                self._abort("stopped by a signal before the mission finished")
                return EXIT_ABORTED
            d = self.inbox.get(timeout=0.2)
            batch = ([d] if d else []) + self.inbox.drain()
            for item in batch:
                self._handle(item)
            if self.m.phase == "joining":
                if self._ready_to_plan():
                    try:
                        self._plan()
                    except QlacsError as err:
                        self._abort(str(err))
                        return EXIT_ABORTED
                    mission_deadline = time.monotonic() + self.s.mission_timeout_s
                elif time.monotonic() > join_deadline:
                    self._abort(self._join_problem())
                    return EXIT_ABORTED
            elif self.m.phase == "running":
                if self.m.finished():
                    self.m.phase = "finished"
                    return EXIT_COMPLETE if self.m.complete() else EXIT_INCOMPLETE
                if mission_deadline is not None and time.monotonic() > mission_deadline:
                    self._abort(f"mission not finished within {self.s.mission_timeout_s:.0f} s")
                    return EXIT_ABORTED

    def _ready_to_plan(self) -> bool:
        return len(self.m.joined()) >= self.s.robots and bool(self.sensors_alive)

    def _join_problem(self) -> str:
        joined = self.m.joined()
        parts = [f"only {len(joined)} of {self.s.robots} robot(s) joined within "
                 f"{self.s.join_timeout_s:.0f} s ({', '.join(joined) or 'none'})"]
        if not self.sensors_alive:
            parts.append("no sensors process is running")
        return "; ".join(parts) if len(joined) < self.s.robots else parts[-1]

    def _plan(self) -> None:
        robots = self.m.joined()[: self.s.robots]
        extra = self.m.joined()[self.s.robots:]
        if extra:
            log.warning("more robots than expected joined; leaving out %s", ", ".join(extra))
        asked = {r: self.m.robots[r].entrance for r in robots if self.m.robots[r].entrance}
        check_entrances(self.s.mine, asked)
        defaults = default_entrances(self.s.mine, robots)
        entrances = {r: asked.get(r) or defaults[r] for r in robots}
        self.m.phase = "planning"
        plan = make_plan(self.s.mine, entrances, self.s.planner, self.s.seed,
                         time_budget_s=self.s.time_budget_s)
        self.m.plan = plan
        self.m.plan_at = time.time()
        msg = p.Plan(epoch=1, planner=plan.planner, seed=plan.seed, mine=self.s.mine.name,
                     outside=self.s.mine.outside, rooms=list(self.s.mine.rooms),
                     routes={r: [[room, cost] for room, cost in plan.walks[r]] for r in robots},
                     makespan=plan.makespan, lower_bound=plan.lower_bound,
                     planning_time_s=plan.planning_time_s)
        self.plan_payload = self.enc.encode(msg)
        reliable_put(self.session, self.keys.plan, self.plan_payload)
        self.m.phase = "running"
        log.info("plan epoch 1 (%s, seed %d): makespan %g, lower bound %g, planned in %.3f s",
                 plan.planner, plan.seed, plan.makespan, plan.lower_bound, plan.planning_time_s)
        for r in robots:
            log.info("  %s: %s (cost %g)", r, "-".join(room for room, _ in plan.walks[r]),
                     plan.costs[r])

    def _abort(self, reason: str) -> None:
        log.error("mission %s aborted: %s", self.s.mission, reason)
        self.m.abort_reason = reason
        self.m.phase = "aborted"
        reliable_put(self.session, self.keys.control, self.enc.encode(p.Abort(reason=reason)))

    # -- deliveries ---------------------------------------------------------------------------

    def _handle(self, d: Delivery) -> None:
        try:
            if d.query is not None:
                with d.query as query:
                    self._answer(d.channel, query)
                return
            chunks = self.keys.chunks(d.key)
            if d.channel == "robot-alive":
                if len(chunks) == 3:
                    self._robot_alive(chunks[2], d.put)
            elif d.channel == "sensors-alive":
                if len(chunks) == 3:
                    (self.sensors_alive.add if d.put else self.sensors_alive.discard)(chunks[2])
            elif d.channel in ("state", "event"):
                if len(chunks) != 3:
                    raise ProtocolError("shape", f"unexpected key {d.key}")
                self._robot_message(chunks[1], d)
        except ProtocolError as err:
            self.rejected.add(err, d.key)

    def _answer(self, channel: str, query: zenoh.Query) -> None:
        if channel == "plan-query":
            if self.plan_payload is not None:
                query.reply(self.keys.plan, self.plan_payload)
        elif channel == "snapshot-query":
            snap = p.Snapshot(mission=self.s.mission, phase=self.m.phase,
                              state=self.m.snapshot())
            query.reply(self.keys.snapshot, self.enc.encode(snap))

    def _robot_alive(self, rid: str, alive: bool) -> None:
        if alive:
            self.robot_tokens.add(rid)
            return  # a robot counts as joined once its state arrives
        self.robot_tokens.discard(rid)
        if self.m.on_lost(rid):
            v = self.m.robots[rid]
            log.warning("robot %s lost (pid %d) in %s after %d step(s): marked dead", rid,
                        v.pid, v.room, v.step)

    def _robot_message(self, rid: str, d: Delivery) -> None:
        expect = (p.RobotState,) if d.channel == "state" else (
            p.RoomInspected, p.RoomIgnored, p.RobotShutdown)
        msg = p.decode(d.payload, expect=expect, sender=rid).msg
        if self.m.plan is not None and rid not in self.m.plan.robots and rid not in self.m.robots:
            raise ProtocolError("unknown-robot", f"robot {rid!r} is not part of this mission")
        if isinstance(msg, p.RobotState):
            new = rid not in self.m.robots
            self.m.on_state(msg)
            if new:
                log.info("robot %s joined (pid %d, host %s, entrance %s)", rid, msg.pid,
                         msg.host or "?", msg.entrance or "any")
        elif isinstance(msg, p.RoomInspected):
            if self._check_room(msg.room) and self.m.on_inspected(msg):
                log.info("%s inspected %s at cost %g: %s", rid, msg.room, msg.cost, msg.verdict)
            self._ack(rid)
        elif isinstance(msg, p.RoomIgnored):
            if self._check_room(msg.room):
                self.m.on_ignored(msg)
        elif isinstance(msg, p.RobotShutdown):
            first = self.m.robots.get(rid) is None or self.m.robots[rid].final is None
            self.m.on_shutdown(msg)
            if first:
                log.info("robot %s shut down via %s after cost %g (inspected %s)", rid,
                         msg.exit, msg.cost, ",".join(msg.inspected) or "nothing")
            self._ack(rid)

    def _check_room(self, room: str) -> bool:
        if room not in self.s.mine.rooms:
            raise ProtocolError("unknown-room", f"room {room!r} is not in mine {self.s.mine.name}")
        return True

    def _ack(self, rid: str) -> None:
        view = self.m.robots.get(rid)
        stored = self.m.stored_rooms(rid)
        final = bool(view and view.final and set(view.final.inspected) <= set(stored))
        reliable_put(self.session, self.keys.ack(rid),
                     self.enc.encode(p.Ack(robot=rid, rooms=stored, final=final)))

    # -- the end ------------------------------------------------------------------------------

    def _finish(self) -> None:
        self.m.finished_at = time.time()
        if self.m.phase not in ("finished", "aborted"):
            self.m.phase = "aborted"
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        report = self.m.report(self.rejected.counts, {"coordinator_pid": os.getpid(),
                                                      "coordinator_rss_bytes": rss})
        if self.s.report is not None:
            write_json(self.s.report, report)
            log.info("report written to %s", self.s.report)
        reliable_put(self.session, self.keys.report, self.enc.encode(p.Report(report=report)))
        self._linger()
        missed = report["missed"]
        log.info("mission %s %s: makespan %s, missed %s, duplicates %s", self.s.mission,
                 "complete" if report["complete"] else "NOT complete", report["makespan"],
                 ",".join(missed) or "none", ",".join(report["duplicates"]) or "none")


    def _linger(self, timeout_s: float = 5.0) -> None:
        """Stay until the robots that shut down have seen their final ack and left, so none of
        them waits in vain for a coordinator that already exited."""
        deadline = time.monotonic() + timeout_s
        waiting = lambda: {r for r in self.robot_tokens  # noqa: E731
                           if r in self.m.robots and self.m.robots[r].final is not None}
        while waiting() and time.monotonic() < deadline and not self.stop.is_set():
            d = self.inbox.get(timeout=0.1)
            for item in ([d] if d else []) + self.inbox.drain():
                self._handle(item)


def run(settings: CoordinatorSettings) -> int:
    if settings.robots < 1:
        raise ConfigError(f"--robots {settings.robots}: at least 1 robot is needed")
    stop = StopFlag().install()
    session = open_session(settings.bus)
    code = EXIT_ABORTED
    try:
        code = Coordinator(settings, session, stop).run()
    finally:
        close_or_exit(session, code)
    return code
