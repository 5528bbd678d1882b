"""The coordinator process: waits for the robots and the sensors, plans, publishes the routes,
collects every inspection into the mission store (acknowledging each to its robot only once it
is committed), follows failures and the survivors' re-plans, decides completion and writes the
report. It exits when every planned robot has shut down or died: 0 if the mission completed.

Restarted (its store already holds the mission's plan), it recovers: results, robots and plans
come from the store, newer plan epochs from the robots (each serves the plan it follows), and
the robots re-send whatever the store had not acknowledged."""

from __future__ import annotations

import logging
import os
import resource
import signal
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import zenoh

from coordinator.mission import DEAD, Mission
from coordinator.replay import (
    EVENTS_FILE,
    ROBOT_FIELDS,
    STATE_FIELDS,
    events,
    recover,
    write_events,
)
from coordinator.routes import make_plan
from coordinator.store import STORE_FILE, MissionStore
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
from qlacs_kernel.fleet import check_entrances, default_entrances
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
    store: Path | None = None  # the SQLite mission store (default: next to the report)
    recover_grace_s: float = 3.0  # after a restart, how long robots get to show they live
    clock: str = "wall"  # sim: events are stamped with the mission's simulated time


class Coordinator:
    def __init__(self, s: CoordinatorSettings, session: zenoh.Session, stop: StopFlag) -> None:
        self.s = s
        self.keys = Keys(s.mission)
        self.session = session
        self.stop = stop
        self.enc = p.Encoder("coordinator")
        self.m = Mission(s.mission, s.mine, s.robots, s.planner, s.seed)
        self.rejected = Rejections("coordinator")
        self.inbox = Inbox(session, stop)
        self.sensors_alive: set[str] = set()
        self.robot_tokens: set[str] = set()
        self.plan_payload: bytes | None = None
        self.store = MissionStore.open(_store_path(s), s.mission)
        self.recovering_until: float | None = None
        self._fetch_wanted = False
        self._last_fetch = 0.0
        self._acks: set[str] = set()  # robots to acknowledge once the batch is committed
        self.sim_now: float | None = 0.0 if s.clock == "sim" else None
        self._ignored: set[tuple[str, str]] = set()  # (robot, room) ignores in the event log
        self._lost: set[str] = set()  # robots whose death is in the event log
        self._epochs: dict[str, int] = {}  # robot -> newest plan epoch it said it follows

    def run(self) -> int:
        k = self.keys
        token = self.session.liveliness().declare_token(k.alive("coordinator", "main"))
        self.inbox.subscribe(k.robot_states, "state")
        self.inbox.subscribe(k.robot_events, "event")
        self.inbox.watch_liveliness(k.alive_all("robot"), "robot-alive")
        self.inbox.watch_liveliness(k.alive_all("sensors"), "sensors-alive")
        self.inbox.subscribe(k.fault_notice, "fault-notice")
        self.inbox.subscribe(k.fault("coordinator"), "fault")
        if self.sim_now is not None:
            self.inbox.subscribe(k.clock_tick, "tick")
        self.inbox.serve(k.plan, "plan-query", answer=lambda: self.plan_payload)
        self.inbox.serve(k.snapshot, "snapshot-query")
        try:
            if not self._recover():
                self.store.save_meta({"mission": self.s.mission, "mine": self.s.mine.name,
                                      "mine_source": self.s.mine.source, "planner": self.s.planner,
                                      "seed": self.s.seed, "robots": self.s.robots,
                                      "started_at": self.m.started})
                log.info("coordinator for mission %s: mine %s (%d rooms), waiting for %d "
                         "robot(s)", self.s.mission, self.s.mine.name, len(self.s.mine.rooms),
                         self.s.robots)
            code = self._loop()
            self._finish()
        finally:
            self.inbox.close()
            token.undeclare()
            self.store.close()
        return code

    def _recover(self) -> bool:
        """Rebuild the mission from the store after a restart; False if it is a new one."""
        if not recover(self.store, self.m):
            return False
        m = self.m
        self.plan_payload = self.store.plans()[-1][1]
        msgs = m.plans
        m.phase = "running"
        self.recovering_until = time.monotonic() + self.s.recover_grace_s
        self._fetch_wanted = True
        log.warning("coordinator restarted: recovered mission %s from %s (plan epoch %d, %d "
                    "result(s), %d robot(s))", self.s.mission, self.store.path, msgs[-1].epoch,
                    sum(len(r) for r in m.results.values()), len(m.robots))
        return True

    # -- the loop -----------------------------------------------------------------------------

    def _loop(self) -> int:
        join_deadline = time.monotonic() + self.s.join_timeout_s
        mission_deadline: float | None = None
        while True:
            if self.stop.is_set():
                self._abort("stopped by a signal before the mission finished")
                return EXIT_ABORTED
            self._take(self.inbox.get(timeout=0.2))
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
                self._follow_plans()
                if self.recovering_until is not None:
                    if time.monotonic() < self.recovering_until:
                        continue
                    self._after_recovery()
                if mission_deadline is None:
                    mission_deadline = time.monotonic() + self.s.mission_timeout_s
                if self.m.finished(self.robot_tokens) and not self._plan_behind():
                    self.m.phase = "finished"
                    return EXIT_COMPLETE if self.m.complete() else EXIT_INCOMPLETE
                if mission_deadline is not None and time.monotonic() > mission_deadline:
                    self._abort(f"mission not finished within {self.s.mission_timeout_s:.0f} s")
                    return EXIT_ABORTED

    def _take(self, first: Delivery | None) -> None:
        """Handle a batch of deliveries in one store transaction, then send the acks: a
        result is acknowledged only once it is committed."""
        batch = ([first] if first else []) + self.inbox.drain()
        self._acks = set()
        with self.store.batch():
            for item in batch:
                self._handle(item)
        for rid in sorted(self._acks):
            self._ack(rid)

    def _after_recovery(self) -> None:
        """The grace is over: a robot of the plan that is still active in the store but shows
        no token died while we were down."""
        self.recovering_until = None
        for rid in self.m.plan.robots if self.m.plan else ():
            v = self.m.robots.get(rid)
            if v is not None and v.status == "active" and rid not in self.robot_tokens:
                if self.m.on_lost(rid):
                    log.warning("robot %s did not come back after the restart: marked dead", rid)
                    self._save_robot(rid)

    def _follow_plans(self) -> None:
        """When a robot follows a newer plan than ours, fetch it from the robots."""
        if not self._fetch_wanted or time.monotonic() - self._last_fetch < 0.5:
            return
        self._last_fetch = time.monotonic()
        self._fetch_wanted = False
        best: tuple[p.Plan, bytes] | None = None
        seen: dict[int, tuple[str, dict]] = {}  # epoch -> (robot, routes) first heard
        for reply in self.session.get(self.keys.robot_plans, timeout=1.0):
            if reply.ok is None:
                continue
            payload = reply.ok.payload.to_bytes()
            try:
                plan = p.decode(payload, expect=p.Plan).msg
            except ProtocolError as err:
                self.rejected.add(err, self.keys.robot_plans)
                continue
            self._compare(plan, seen)
            if best is None or plan.epoch > best[0].epoch:
                best = (plan, payload)
        if best is None:
            self._fetch_wanted = True
            return
        with self.store.batch():
            self._new_plan(*best)

    def _compare(self, plan: p.Plan, seen: dict[int, tuple[str, dict]]) -> None:
        """Survivors compute each re-plan separately; they must agree. A disagreement is a bug
        (or a partition): logged and counted in the report."""
        first = seen.setdefault(plan.epoch, (plan.by, plan.routes))
        if first[1] != plan.routes and plan.epoch > 1:
            self.m.disagreements += 1
            log.error("survivors disagree on plan epoch %d: %s and %s computed different "
                      "routes", plan.epoch, first[0], plan.by)

    def _new_plan(self, plan: p.Plan, payload: bytes) -> None:
        """Record a survivors' plan and publish it for everyone who follows the mission."""
        if not self.m.on_plan(plan):
            return
        self.store.save_plan(plan.epoch, payload, {"by": plan.by, "dead": plan.dead,
                                                    "at": plan.made_at})
        self._event("plan", _plan_event(plan), plan.t)
        for rid in plan.dead:
            self._event_lost(rid, plan.t)
            self._save_robot(rid)
            self._save_failure(rid)
        # Republished under our name: the plan key is the coordinator's.
        self.plan_payload = self.enc.encode(plan)
        reliable_put(self.session, self.keys.plan, self.plan_payload)
        log.info("plan epoch %d (computed by %s, %.3f s) leaves out %s: makespan %g", plan.epoch,
                 plan.by, plan.planning_time_s, ",".join(plan.dead), plan.makespan)
        for rid in sorted(plan.routes):
            log.info("  %s: now planned to finish at cost %g", rid, plan.routes[rid][-1][1])

    def _save_robot(self, rid: str) -> None:
        v = self.m.robots[rid]
        self.store.save_robot(rid, {name: getattr(v, name) for name in ROBOT_FIELDS}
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
                t = round(time.time() - self.m.plan_at, 4)
        self.store.add_event(kind, time.time(), {**data, "t": t})

    def _plan_behind(self) -> bool:
        """A robot still up follows a newer plan than we hold (the survivors re-planned and we
        have not fetched it yet): the report must have it, so the mission is not over yet."""
        latest = self.m.plans[-1].epoch if self.m.plans else 0
        return any(e > latest for rid, e in self._epochs.items() if rid in self.robot_tokens)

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
        self.m.plan_at = time.time()  # also the plan's made_at: a replay reads it from there
        mine = self.s.mine
        msg = p.Plan(epoch=1, planner=plan.planner, seed=plan.seed, mine=mine.name,
                     outside=mine.outside, rooms=list(mine.rooms),
                     routes={r: [[room, cost] for room, cost in plan.walks[r]] for r in robots},
                     makespan=plan.makespan, lower_bound=plan.lower_bound,
                     planning_time_s=plan.planning_time_s, made_at=self.m.plan_at,
                     edges=[[a, b, w] for a, b, w in mine.edges], exits=list(mine.exits))
        self.plan_payload = self.enc.encode(msg)
        self.m.plans = [msg]
        with self.store.batch():
            self.store.save_plan(1, self.plan_payload, {"by": "coordinator", "dead": [],
                                                         "at": msg.made_at})
            self._event("plan", _plan_event(msg))
            for r in robots:
                self._save_robot(r)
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
            elif d.channel == "fault":
                f = p.decode(d.payload, expect=p.Fault).msg
                if f.action != "kill":
                    raise ProtocolError("shape", f"fault {f.action!r} is not one the "
                                        "coordinator takes")
                log.warning("fault injected: killing this coordinator (SIGKILL)")
                os.kill(os.getpid(), signal.SIGKILL)
            elif d.channel == "tick":
                tick = p.decode(d.payload, expect=p.ClockTick).msg
                self.sim_now = max(self.sim_now or 0.0, tick.now)
            elif d.channel == "fault-notice":
                msg = p.decode(d.payload, expect=p.FaultNotice).msg
                self.m.on_fault(msg)
                self._event("fault", asdict(msg))
                log.warning("fault injected: %s %s (pid %d)", msg.action, msg.target, msg.pid)
        except ProtocolError as err:
            self.rejected.add(err, d.key)

    def _answer(self, channel: str, query: zenoh.Query) -> None:
        if channel == "snapshot-query":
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
            self._event_lost(rid)
            self._save_robot(rid)
            self._save_failure(rid)

    def _robot_message(self, rid: str, d: Delivery) -> None:
        expect = (p.RobotState,) if d.channel == "state" else (
            p.RoomInspected, p.RoomIgnored, p.RobotShutdown, p.RoomClaimed, p.ReplanCommit,
            p.ResultRelay)
        msg = p.decode(d.payload, expect=expect, sender=rid).msg
        t = getattr(msg, "t", None)
        if self.sim_now is not None and t is not None and t > self.sim_now:
            self.sim_now = t  # what a robot did at t may come before the tick that says t
        if self.m.plan is not None and rid not in self.m.plan.robots and rid not in self.m.robots:
            raise ProtocolError("unknown-robot", f"robot {rid!r} is not part of this mission")
        if isinstance(msg, p.RobotState):
            new = rid not in self.m.robots
            self.m.on_state(msg)
            if new:
                log.info("robot %s joined (pid %d, host %s, entrance %s)", rid, msg.pid,
                         msg.host or "?", msg.entrance or "any")
                self._event("joined", {"robot": rid, "pid": msg.pid, "host": msg.host,
                                       "entrance": msg.entrance})
            latest = self.m.plans[-1].epoch if self.m.plans else 0
            self._epochs[rid] = max(self._epochs.get(rid, 0), msg.epoch)
            if msg.epoch > latest and self.m.robots[rid].status != DEAD:
                self._fetch_wanted = True
        elif isinstance(msg, p.RoomInspected):
            self._result(msg)
        elif isinstance(msg, p.ResultRelay):
            for payload in msg.results:  # each is checked as if its own robot had sent it
                self._result(p.decode(payload, expect=p.RoomInspected, sender=msg.of).msg,
                             relayed_by=rid)
        elif isinstance(msg, p.RoomIgnored):
            if self._check_room(msg.room):
                self.m.on_ignored(msg)
                if (rid, msg.room) not in self._ignored:
                    self._ignored.add((rid, msg.room))
                    self._event("ignored", {"robot": rid, "room": msg.room, "cost": msg.cost,
                                            "step": msg.step, "epoch": msg.epoch}, msg.t)
        elif isinstance(msg, p.RoomClaimed):
            if self._check_room(msg.room) and msg.room not in self.m.claims.get(rid, []):
                self.m.on_claim(msg)
                self._event("claim", {"robot": rid, "room": msg.room}, msg.t)
        elif isinstance(msg, p.ReplanCommit):
            self.m.on_commit(msg)
            self._fetch_wanted = True
        elif isinstance(msg, p.RobotShutdown):
            first = self.m.robots.get(rid) is None or self.m.robots[rid].final is None
            self.m.on_shutdown(msg)
            if first:
                self._save_robot(rid)
                self._event("shutdown", {"robot": rid, "status": msg.status, "exit": msg.exit,
                                         "cost": msg.cost, "inspected": msg.inspected,
                                         "path": msg.path}, msg.t)
                if msg.status == "recalled":
                    log.warning("robot %s came back after it was declared dead: recalled, "
                                "its results kept (inspected %s)", rid,
                                ",".join(msg.inspected) or "nothing")
                else:
                    log.info("robot %s shut down via %s after cost %g (inspected %s)", rid,
                             msg.exit, msg.cost, ",".join(msg.inspected) or "nothing")
            self._acks.add(rid)

    def _result(self, msg: p.RoomInspected, relayed_by: str | None = None) -> None:
        rid = msg.robot
        if self._check_room(msg.room) and self.m.on_inspected(msg):
            via = f" (relayed by {relayed_by}: {rid} died before it was stored)" if (
                relayed_by) else ""
            log.info("%s inspected %s at cost %g: %s%s", rid, msg.room, msg.cost, msg.verdict,
                     via)
            self.store.add_result(msg.room, rid, {
                "verdict": msg.verdict, "reasons": list(msg.reasons),
                "readings": dict(msg.readings), "cost": msg.cost, "epoch": msg.epoch,
                "step": msg.step, "at": self.m.results[msg.room][-1].at,
                "relayed_by": relayed_by, "t": msg.t})
            self._event("inspected", {"robot": rid, "room": msg.room, "cost": msg.cost,
                                      "step": msg.step, "epoch": msg.epoch,
                                      "verdict": msg.verdict, "relayed_by": relayed_by}, msg.t)
        self._acks.add(rid)

    def _check_room(self, room: str) -> bool:
        if room not in self.s.mine.rooms:
            raise ProtocolError("unknown-room", f"room {room!r} is not in mine {self.s.mine.name}")
        return True

    def _ack(self, rid: str) -> None:
        view = self.m.robots.get(rid)
        stored = self.m.stored_rooms(rid)
        latest = self.m.plans[-1].epoch if self.m.plans else 0
        # Not final before we hold the plan it followed: once it leaves, its plan is gone.
        final = bool(view and view.final and set(view.final.inspected) <= set(stored)
                     and self._epochs.get(rid, 0) <= latest)
        reliable_put(self.session, self.keys.ack(rid),
                     self.enc.encode(p.Ack(robot=rid, rooms=stored, final=final)))

    # -- the end ------------------------------------------------------------------------------

    def _finish(self) -> None:
        self.m.finished_at = time.time()
        if self.m.phase not in ("finished", "aborted"):
            self.m.phase = "aborted"
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        extra = {"coordinator_pid": os.getpid(), "coordinator_rss_bytes": rss,
                 "store": str(self.store.path), "clock": self.s.clock}
        if self.sim_now is not None:
            # Simulated seconds from the plan until the last robot was outside.
            ends = [v.final.t for v in self.m.robots.values()
                    if v.final is not None and v.final.t is not None]
            extra["sim_time_s"] = round(max([self.sim_now, *ends]), 6)
        # Everything the report holds beyond the store's plans, robots and results, so that
        # `qlacs replay` rebuilds the same report from the run directory.
        self._event("finished", {"phase": self.m.phase, "finished_at": self.m.finished_at,
                                 "abort_reason": self.m.abort_reason,
                                 "disagreements": self.m.disagreements,
                                 "rejected": dict(self.rejected.counts), "extra": extra,
                                 "unreachable": list(self.s.mine.unreachable),
                                 "failures": self.m.failures,
                                 "robot_states": {rid: {name: getattr(v, name)
                                                        for name in STATE_FIELDS}
                                                  for rid, v in self.m.robots.items()}})
        report = self.m.report(self.rejected.counts, extra)
        write_events(events(self.store), self.store.path.parent / EVENTS_FILE)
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
            self._take(self.inbox.get(timeout=0.1))


def _plan_event(plan: p.Plan) -> dict:
    return {"epoch": plan.epoch, "by": plan.by, "planner": plan.planner,
            "makespan": plan.makespan, "lower_bound": plan.lower_bound, "dead": plan.dead,
            "planning_time_s": plan.planning_time_s, "routes": plan.routes}


def _store_path(s: CoordinatorSettings) -> Path:
    if s.store is not None:
        return s.store
    if s.report is not None:
        return s.report.parent / STORE_FILE
    return Path("qlacs-runs") / s.mission / STORE_FILE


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
