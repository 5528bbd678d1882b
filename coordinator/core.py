"""The coordinator as a sans-IO core (`qlacs_kernel.effects`): it waits for the robots and the
sensors, plans, publishes the routes, collects every inspection into the mission store
(acknowledging each to its robot only once it is committed), follows failures and the
survivors' re-plans, decides completion and hands out the report. It exits when every planned
robot has shut down or died, with the code of its entry decision (`qlacs_kernel.entry`). What
the robots say is taken in by `coordinator.intake`; plans are made and followed by
`coordinator.plans`.

No clock, socket, file, signal or process call in here. Time comes in as `now` (monotonic
seconds over Zenoh, virtual seconds in a simulator); unix stamps are ``wall0 + now``. Store
writes are `Persist` actions naming `MissionStore` methods, plus one the store of the shell
adds, ``write_report(report, path)``: the report file and ``events.jsonl`` are written from
the store once the batch that holds the "finished" event has committed. The report goes to
disk that way, through the store, rather than after the core exits, because it must be there
before the coordinator lingers for the robots (a kill fault may end it then) and before it is
published.

Restarted (its store already holds the mission's plan), the core is built (`build_core`)
from what `coordinator.replay.recover` read from the store (`Recovered`): results, robots and
plans come from the store, newer plan epochs from the robots (each serves the plan it
follows), and the robots re-send whatever the store had not acknowledged."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from coordinator.contact import Contact
from coordinator.mission import Mission
from coordinator.plans import FETCH_PERIOD_S, Fetch, Plans
from coordinator.replay import STATE_FIELDS, recover
from coordinator.settings import EXIT_ABORTED, CoordinatorSettings, store_path
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.entry import exit_code
from qlacs_kernel.errors import ProtocolError, QlacsError, Tally
from qlacs_kernel.keys import Keys

__all__ = ["CoordinatorCore", "CoordinatorSettings", "Recovered", "build_core", "EXIT_ABORTED"]

#: Seconds the coordinator stays, once done, for the robots that shut down to leave.
LINGER_S = 5.0


@dataclass(frozen=True)
class Recovered:
    """A mission rebuilt from its store after a restart (`coordinator.replay.recover`)."""

    mission: Mission
    plan_payload: bytes  # the newest plan's message, as it was published


def build_core(s: CoordinatorSettings, store: Any, **host: Any) -> CoordinatorCore:
    """The core of a new mission, or of the mission `store` holds (a restart: the store
    object is read here, by whoever builds the core, never by the core). `host` is passed
    on to `CoordinatorCore` (wall0, pid, rss, refused)."""
    m = Mission(s.mission, s.mine, s.robots, s.planner, s.seed)
    recovered = Recovered(m, store.plans()[-1][1]) if recover(store, m) else None
    return CoordinatorCore(s, recovered=recovered, **host)


class CoordinatorCore(Contact, Plans):
    """One mission's coordinator as a state machine.

    Args:
        wall0: unix seconds at ``now == 0`` (the shell: ``time.time() - time.monotonic()``;
            a simulator: a fixed number, so that its reports do not depend on the day).
        recovered: the mission read back from the store after a restart, else None.
        pid: the process id the report names.
        rss: the process's peak resident memory in bytes, asked for at the end.
        refused: counts of messages refused below the core (Zenoh's access control), per
            kind, added to the core's own rejections in the report.
    """

    def __init__(self, s: CoordinatorSettings, *, wall0: float = 0.0,
                 recovered: Recovered | None = None, pid: int = 0,
                 rss: Callable[[], int] = lambda: 0,
                 refused: Callable[[], dict[str, int]] = dict, auth: Auth | None = None) -> None:
        self.s = s
        self.keys = Keys(s.mission)
        self.wall0 = wall0
        self.pid, self._rss, self._refused = pid, rss, refused
        self.auth = auth if auth is not None else Auth(s.mission)  # signs, checks: see auth.py
        self.enc = self.auth.encoder("coordinator")
        self.recovered = recovered is not None
        self.m = recovered.mission if recovered else Mission(
            s.mission, s.mine, s.robots, s.planner, s.seed, started=wall0)
        self.plan_payload: bytes | None = recovered.plan_payload if recovered else None
        self.wake_at: float | None = None
        self.now = 0.0
        self.sim_now: float | None = 0.0 if s.clock == "sim" else None
        self.sensors_alive: set[str] = set()
        self.robot_tokens: set[str] = set()
        self._tally = Tally("coordinator")
        self.recovering_until: float | None = None
        self.join_deadline = 0.0
        self.mission_deadline: float | None = None
        self._fetch_wanted = False
        self._last_fetch: float | None = None
        self._fetch: Fetch | None = None
        self._fetches = 0
        self._out: list = []
        self._acks: set[str] = set()
        self._ignored: set[tuple[str, str]] = set()
        self._lost: set[str] = set()
        self._epochs: dict[str, int] = {}
        self._claims_init()
        self._contact_init()
        #: Once the mission is over: its exit code, the report, and until when to linger.
        self.code: int | None = None
        self.report: dict | None = None
        self._linger_until = 0.0
        self._report_extra: tuple = ({}, {})
        self.changed_after_report = False  # a result or account stored after the report
        self._gone = False  # Exit or Crash given: nothing more to do

    def _wall(self) -> float:
        return self.wall0 + self.now

    def _clock(self, now: float) -> None:
        self.now = now
        self.m.wall = self._wall()

    # -- the protocol of a core ---------------------------------------------------------

    def start(self, now: float) -> list:
        self._clock(now)
        self._out = []
        k, s, m = self.keys, self.s, self.m
        self._out += [fx.Declare(k.alive("coordinator", "main")),
                      fx.Subscribe(k.robot_states, latest=True), fx.Subscribe(k.robot_events),
                      fx.Watch(k.alive_all("robot")), fx.Watch(k.alive_all("sensors")),
                      fx.Subscribe(k.fault_notice), fx.Subscribe(k.fault("coordinator"))]
        if self.sim_now is not None:
            self._out.append(fx.Subscribe(k.clock_tick))
        if self.plan_payload is not None:
            self._out.append(fx.Serve(k.plan, self.plan_payload))
        self._out += [fx.Offer(k.plan, fixed=True), fx.Offer(k.snapshot)]
        if self.recovered:
            m.phase = "running"
            # Its store is its own past view: the robots dead there were seen to die.
            self.seen_dead |= {rid for rid, v in m.robots.items() if v.status == "dead"}
            self.recovering_until = now + s.recover_grace_s
            self._fetch_wanted = True
            self._log(fx.warning, f"coordinator restarted: recovered mission {s.mission} from "
                      f"{store_path(s)} (plan epoch {m.plans[-1].epoch}, "
                      f"{sum(len(r) for r in m.results.values())} result(s), "
                      f"{len(m.robots)} robot(s))")
        else:
            m.started = m.wall
            self._persist("save_meta", {"mission": s.mission, "mine": s.mine.name,
                                        "mine_source": s.mine.source, "planner": s.planner,
                                        "seed": s.seed, "robots": s.robots,
                                        "started_at": m.started})
            self._log(fx.info, f"coordinator for mission {s.mission}: mine {s.mine.name} "
                      f"({len(s.mine.rooms)} rooms), waiting for {s.robots} robot(s)")
        self.join_deadline = now + s.join_timeout_s
        self._set_wake()
        return self._out

    def handle(self, event: fx.Event, now: float) -> list:
        if self._gone:
            return []
        self._clock(max(now, self.now))
        self._out = []
        if isinstance(event, fx.Interrupt):
            if self.code is None:
                self._abort("stopped by a signal before the mission finished")
                self._finish(linger=False)
            else:
                self._exit()
        else:
            try:
                self._take(event)
            except ProtocolError as err:
                self._reject(err, getattr(event, "key", ""))
            if not self._gone:
                self._send_acks()
                self._step()
        self._set_wake()
        return self._out

    def _set_wake(self) -> None:
        if self._gone:
            self.wake_at = None
        elif self.code is not None:
            self.wake_at = self._linger_until
        elif self.m.phase == "joining":
            self.wake_at = self.join_deadline
        elif self.m.phase == "planning":
            self.wake_at = self.now  # planned: publish it as soon as the batch is out
        else:
            due = self.m.return_due()
            times = [t for t in (self.mission_deadline, self.recovering_until,
                                 None if due is None else self.now + due - self.m.wall,
                                 self.unreported_due(), self.overdue_wake(),
                                 self.stuck_wake()) if t is not None]
            if self._fetch_wanted and self._fetch is None:
                times.append(self.now if self._last_fetch is None
                             else self._last_fetch + FETCH_PERIOD_S)
            self.wake_at = min(times, default=None)

    # -- events -------------------------------------------------------------------------

    def _take(self, e: fx.Event) -> None:
        k = self.keys
        if isinstance(e, fx.Received):
            chunks = k.chunks(e.key)
            state = fx.key_matches(k.robot_states, e.key)
            robot = state or fx.key_matches(k.robot_events, e.key)
            env = self.auth.open(e.key, e.payload, sender=chunks[1] if robot else None)
            if env is None:
                return  # the network delivered it twice
            if robot:
                self._robot_message(chunks[1], state, env.msg, env.ts)
            elif e.key == k.fault("coordinator"):
                f = p.expect_type(env.msg, p.Fault)
                if f.action != "kill":
                    raise ProtocolError("shape", f"fault {f.action!r} is not one the "
                                        "coordinator takes")
                self._out.append(fx.Crash())
                self._gone = True
            elif e.key == k.fault_notice:
                msg = p.expect_type(env.msg, p.FaultNotice)
                self.m.on_fault(msg)
                self._event("fault", asdict(msg))
                self._log(fx.warning, f"fault injected: {msg.action} {msg.target} "
                          f"(pid {msg.pid})")
            elif e.key == k.clock_tick and self.sim_now is not None:
                tick = p.expect_type(env.msg, p.ClockTick)
                self.sim_now = max(self.sim_now, tick.now)
        elif isinstance(e, fx.Liveliness):
            chunks = k.chunks(e.key)
            if len(chunks) != 3:
                return
            if fx.key_matches(k.alive_all("robot"), e.key):
                self._robot_alive(chunks[2], e.alive)
            elif fx.key_matches(k.alive_all("sensors"), e.key):
                (self.sensors_alive.add if e.alive else self.sensors_alive.discard)(chunks[2])
        elif isinstance(e, fx.Asked):
            if e.key == k.snapshot:
                snap = p.Snapshot(mission=self.s.mission, phase=self.m.phase, state={
                    **self.m.snapshot(), **self.contact_extra(),
                    "rejected": {**self.rejected, **self._refused()}})
                self._out.append(fx.Answer(e.qid, k.snapshot, self._encode(snap, k.snapshot)))
            else:
                self._out.append(fx.Decline(e.qid))
        elif isinstance(e, (fx.Reply, fx.QueryDone)) and self._fetch is not None:
            if e.tag == self._fetch.tag:
                self._fetched(e)

    # -- the mission's course -----------------------------------------------------------

    def _step(self) -> None:
        """What the time and the mission now call for: plan, give up, finish."""
        m = self.m
        if self.code is not None:
            self._linger()
        elif m.phase == "joining":
            if len(m.joined()) >= self.s.robots and self.sensors_alive:
                try:
                    self._plan()
                except QlacsError as err:
                    self._abort(str(err))
                    self._finish()
            elif self.now >= self.join_deadline:
                self._abort(self._join_problem())
                self._finish()
        elif m.phase == "planning":
            self._publish_plan()
            self.mission_deadline = self.now + self.s.mission_timeout_s
        elif m.phase == "running":
            self._follow_plans()
            if self.recovering_until is not None:
                if self.now < self.recovering_until:
                    return
                self._after_recovery()
            if self.mission_deadline is None:
                self.mission_deadline = self.now + self.s.mission_timeout_s
            self.settle_unreported()
            self.check_overdue()
            self.check_stuck()
            if m.finished(self.robot_tokens - self.stuck) and not self._plan_behind() and (
                    self._fetch is None):
                m.phase = "finished"
                self._finish()
            elif self.now >= self.mission_deadline:
                self._abort(f"mission not finished within {self.s.mission_timeout_s:.0f} s")
                self._finish()

    def _join_problem(self) -> str:
        joined = self.m.joined()
        parts = [f"only {len(joined)} of {self.s.robots} robot(s) joined within "
                 f"{self.s.join_timeout_s:.0f} s ({', '.join(joined) or 'none'})"]
        if not self.sensors_alive:
            parts.append("no sensors process is running")
        return "; ".join(parts) if len(joined) < self.s.robots else parts[-1]

    def _abort(self, reason: str) -> None:
        self._log(fx.error, f"mission {self.s.mission} aborted: {reason}")
        self.m.abort_reason = reason
        self.m.phase = "aborted"
        self._out.append(fx.Put(self.keys.control, self._encode(p.Abort(reason=reason),
                                                                      self.keys.control)))

    def _after_recovery(self) -> None:
        """The grace is over: a robot of the plan still active in the store with no token died
        while we were down (under visibility: is out of contact, `contact`); all looked at."""
        self.recovering_until = None
        self.stuck_watch.touch_all()
        if self.carry:
            self.recovered_away()
            return
        for rid in self.m.plan.robots if self.m.plan else ():
            v = self.m.robots.get(rid)
            if v is not None and rid not in self.robot_tokens:
                # Dead in the store, or gone while we were down: as a token seen to vanish
                # (a shutdown is no exception: one on the key of a robot that died while we
                # were down, its thief's, had us refuse the survivors' plan naming it dead).
                self.saw_die(rid)
            if v is not None and v.status == "active" and rid not in self.robot_tokens:
                if self.m.on_lost(rid):
                    self._log(fx.warning, f"robot {rid} did not come back after the restart: "
                              "marked dead")
                    self._save_robot(rid)

    # -- the end --------------------------------------------------------------------------

    def _finish(self, linger: bool = True) -> None:
        """Log the end, write the report (through the store) and publish it (the exit code is
        the report's entry decision's: `qlacs_kernel.entry.exit_code`); then stay until
        the robots that shut down have seen their final ack and left (`_linger`), so none of
        them waits in vain for a coordinator that already exited."""
        m = self.m
        m.finished_at = self._wall()
        if m.phase not in ("finished", "aborted"):
            m.phase = "aborted"
        extra = {"coordinator_pid": self.pid, "coordinator_rss_bytes": self._rss(),
                 "store": str(store_path(self.s)), "clock": self.s.clock, **self.contact_extra()}
        if self.sim_now is not None:
            # Simulated seconds from the plan until the last robot was outside.
            ends = [v.final.t for v in m.robots.values()
                    if v.final is not None and v.final.t is not None]
            extra["sim_time_s"] = round(max([self.sim_now, *ends]), 6)
        rejected = {**self.rejected, **self._refused()}
        # Everything the report holds beyond the store's plans, robots and results, so that
        # `qlacs replay` rebuilds the same report from the run directory.
        self._event("finished", {"phase": m.phase, "finished_at": m.finished_at,
                                 "abort_reason": m.abort_reason,
                                 "disagreements": m.disagreements,
                                 "rejected": dict(rejected), "extra": extra,
                                 "senders": self._tally.senders,
                                 "unreachable": list(self.s.mine.unreachable),
                                 "failures": m.failures,
                                 "robot_states": {rid: {name: getattr(v, name)
                                                        for name in STATE_FIELDS}
                                                  for rid, v in m.robots.items()}})
        self._report_extra = (rejected, extra, self._tally.senders)
        self._write_report()
        self._linger_until = self.now + (LINGER_S if linger else 0.0)
        self._linger()

    def _write_report(self) -> None:
        self.report = self.m.report(*self._report_extra)
        self.code = exit_code(self.report["entry"])
        self._persist("write_report", self.report, self.s.report)
        if self.s.report is not None:
            self._log(fx.info, f"report written to {self.s.report}")
        self._out.append(fx.Put(self.keys.report, self._encode(p.Report(report=self.report),
                                                                      self.keys.report)))

    def _linger(self) -> None:
        if self.changed_after_report:
            # A robot counted dead came back while we lingered and handed over results (or
            # its account): they are stored and acknowledged, so the report must hold them
            # (found by the simulator: an acknowledged result missing from the report).
            self.changed_after_report = False
            self._log(fx.warning, "results came in after the report was written: written "
                      "again")
            self._write_report()
        waiting = {r for r in self.robot_tokens
                   if r in self.m.robots and self.m.robots[r].final is not None}
        if not waiting or self.now >= self._linger_until:
            self._exit()

    def _exit(self) -> None:
        r = self.report or {}
        self._log(fx.info, f"mission {self.s.mission} "
                  f"{'complete' if r.get('complete') else 'NOT complete'}, entry "
                  f"{r.get('entry_decision')}: makespan "
                  f"{r.get('makespan')}, missed {','.join(r.get('missed', [])) or 'none'}, "
                  f"duplicates {','.join(r.get('duplicates', [])) or 'none'}")
        self._out.append(fx.Exit(EXIT_ABORTED if self.code is None else self.code))
        self._gone = True
