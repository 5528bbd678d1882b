"""A mission followed over the bus (read-only), one progress line per step: what `qlacs run`
and `qlacs launch` show while the mission runs.

`Lines` decides what to say and when, from deliveries and the time passed in (no I/O);
`Progress` feeds it from an inbox on the mission's bus."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from deploy.lost import LostRule
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.io.bus import Delivery, Inbox
from qlacs_kernel.keys import Keys, natural_key

#: How long a line waits for the lines it depends on (an inspection for its plan, a shutdown
#: for the robot's inspections) before it is shown anyway: a re-plan reaches the plan key only
#: once the coordinator has fetched it from the survivors (up to 1.5 s).
HOLD_S = 3.0


@dataclass
class _Held:
    since: float
    ready: Callable[[], bool]
    text: str
    t: float | None
    then: Callable[[], None] = lambda: None  # what showing it makes true


class Lines:
    """The progress lines of one mission, in mission-clock order, each after every line it
    depends on: the plan before an inspection under it, a robot's inspections before its
    shutdown. Each subscription has its own thread into the inbox, so deliveries of different
    keys come in any order (the plan was shown after inspections under it, "R2 shut down"
    before "R2 inspected D"); a line whose dependencies are not shown yet is held, at most
    HOLD_S. A robot whose token vanished is LOST by `deploy.lost.LostRule`.

    Stamps never decrease: the wall time since the start when shown, or on the simulated
    clock the time a robot stamped (a line heard late shows the time of the line before it,
    the earliest it can be placed at)."""

    def __init__(self, keys: Keys, emit: Callable[[str], None],
                 on_plan: Callable[[], None] = lambda: None,
                 on_inspected: Callable[[str], None] = lambda robot: None) -> None:
        self.keys = keys
        self.emit = emit
        self.auth = Auth(keys.mission)  # the launcher's, in a secure mission: checks signatures
        self.on_plan = on_plan
        self.on_inspected = on_inspected
        self.epoch = 0  # the newest plan heard
        self.shown_epoch = 0  # the newest plan shown
        self.t0: float | None = None  # wall: the time 0 of the stamps
        self.clock = None  # the simulated clock's server, whose time the lines show
        self.lost = LostRule()
        #: Under --comms visibility a vanished token is a robot out of contact, not LOST
        #: (the coordinator counts it dead only once it is overdue: docs/comms.md).
        self.visibility = False
        self.away: set[str] = set()  # robots whose token is gone (out of contact with base)
        self.seen_alive: set[str] = set()
        self.inspected: dict[str, set[str]] = {}  # robot -> rooms heard inspected
        self.shown: dict[str, set[str]] = {}  # robot -> rooms whose line is out
        self._held: list[_Held] = []
        self._last_t = 0.0
        self.now = 0.0

    @property
    def shutdown(self) -> set[str]:
        return self.lost.shutdown

    # -- saying -------------------------------------------------------------------------------

    def say(self, text: str, t: float | None = None) -> None:
        """One progress line, stamped with the wall time since the start, or on the simulated
        clock with simulated time (`t`, else the clock's time now)."""
        if self.clock is not None:
            t = self.clock.now if t is None else t
            self._last_t = max(self._last_t, t)
            self.emit(f"[t={self._last_t:7.2f}] {text}")
        else:
            if self.t0 is None:
                self.t0 = self.now
            self._last_t = max(self._last_t, self.now - self.t0)
            self.emit(f"[{self._last_t:6.2f}s] {text}")

    def _hold(self, ready: Callable[[], bool], text: str, t: float | None = None,
              then: Callable[[], None] = lambda: None) -> None:
        self._held.append(_Held(self.now, ready, text, t, then))
        self.release()

    def release(self, force: bool = False) -> None:
        """Show every held line that may be shown now, in order; `force`: all of them."""
        moved = True
        while moved and self._held:
            moved = False
            for h in list(self._held):
                if force or h.ready() or self.now - h.since >= HOLD_S:
                    self._held.remove(h)
                    self.say(h.text, h.t)
                    h.then()
                    moved = True
                    break  # showing one may make an earlier-held one ready

    def tick(self, now: float) -> None:
        """Time passes: held lines whose wait is over, robots that are now LOST."""
        self.now = now
        self.release()
        for rid in self.lost.due(now):
            self.say(f"{rid} LOST (its liveliness token vanished)")

    def close(self) -> None:
        """The end: every held line. Tokens that vanished within the grace are not called
        LOST: the launcher closes this after it stopped every process itself (before, a
        mission whose coordinator refused to start ended with every robot LOST)."""
        self.release(force=True)

    # -- hearing ------------------------------------------------------------------------------

    def take(self, d: Delivery, now: float) -> None:
        self.now = now
        try:
            self._take(d)
        except ProtocolError:
            pass  # not ours to count; the coordinator counts rejections

    def _take(self, d: Delivery) -> None:
        chunks = self.keys.chunks(d.key)
        if d.channel == "alive" and len(chunks) == 3:
            self._token(chunks[2], d.put)
        elif d.channel == "plan":
            self._plan(self.auth.open(d.key, d.payload, expect=p.Plan, fresh=False).msg)
        elif d.channel == "control":
            self.say("ABORT: " + self.auth.open(d.key, d.payload, expect=p.Abort,
                                                fresh=False).msg.reason)
        elif d.channel == "event" and len(chunks) == 3:
            # What the view shows is signed by who it names; a repeat is shown once anyway.
            self._event(self.auth.open(d.key, d.payload, sender=chunks[1], fresh=False).msg)

    def _token(self, rid: str, up: bool) -> None:
        if up and rid not in self.seen_alive:
            self.seen_alive.add(rid)
            self.say(f"{rid} is up")
        elif self.visibility:
            if up == (rid in self.away) and rid not in self.shutdown:
                if up:
                    self.away.discard(rid)
                else:
                    self.away.add(rid)
                self.say(f"{rid} {'back in' if up else 'out of'} contact with base")
        elif up:
            if self.lost.back(rid):
                self.say(f"{rid} is reachable again")
        else:
            self.lost.vanished(rid, self.now)

    def _plan(self, plan: p.Plan) -> None:
        if plan.epoch <= self.epoch:
            return
        self.epoch = plan.epoch
        for rid in plan.dead:  # the death first: the re-plan comes from it
            if self.lost.confirm(rid):
                self.say(f"{rid} LOST (its liveliness token vanished)")
        if plan.epoch == 1:
            self.on_plan()
            lines = [f"plan epoch 1 ({plan.planner}): makespan {plan.makespan:g}, "
                     f"lower bound {plan.lower_bound:g}"]
        else:
            lines = [f"plan epoch {plan.epoch}, re-planned by {plan.by} in "
                     f"{plan.planning_time_s:.3f} s without {', '.join(plan.dead)}: "
                     f"makespan {plan.makespan:g}"]
        for rid in sorted(plan.routes, key=natural_key):
            walk = plan.routes[rid]
            rooms = [r for r, _ in walk]
            shown = "-".join(rooms) if len(rooms) <= 14 else (
                "-".join(rooms[:6]) + f"-...({len(rooms) - 12} more)...-"
                + "-".join(rooms[-6:]))
            lines.append(f"  {rid}: {shown} (cost {walk[-1][1]:g})")
        epoch = plan.epoch

        def shown_epoch() -> None:
            self.shown_epoch = max(self.shown_epoch, epoch)

        # Plans come on one key, in order (an older one is dropped above): nothing to wait for.
        for i, text in enumerate(lines):
            self._hold(lambda: True, text,
                       then=shown_epoch if i == len(lines) - 1 else (lambda: None))

    def _event(self, msg: p.Message) -> None:
        if isinstance(msg, p.RoomInspected) and msg.room not in self.inspected.get(
                msg.robot, ()):
            self.inspected.setdefault(msg.robot, set()).add(msg.room)
            verdict = msg.verdict.upper() if msg.verdict == "unsafe" else msg.verdict
            robot, room, epoch = msg.robot, msg.room, max(1, msg.epoch)
            self._hold(lambda: self.shown_epoch >= epoch,
                       f"{robot} inspected {room} at cost {msg.cost:g}: {verdict}", msg.t,
                       then=lambda: self.shown.setdefault(robot, set()).add(room))
            self.on_inspected(robot)  # a fault after it (its line first, if it can be)
        elif isinstance(msg, p.RobotShutdown) and msg.robot not in self.shutdown:
            # Called LOST before: the report has it dead, recalled (the robot may not know).
            recalled = msg.status == "recalled" or msg.robot in self.lost.called
            self.lost.shut_down(msg.robot)
            robot, rooms = msg.robot, set(msg.inspected)
            if recalled:
                text = (f"{robot} is back but was declared dead: recalled, its "
                        f"{len(rooms)} result(s) kept")
            else:
                text = f"{robot} shut down outside via {msg.exit} (cost {msg.cost:g})"
            self._hold(lambda: self.shown_epoch >= 1 and rooms <= self.shown.get(robot, set()),
                       text, msg.t)


class Progress(Lines):
    """`Lines` fed from the mission's bus: robot events, plans, aborts, robot tokens."""

    def __init__(self, keys: Keys, session, emit: Callable[[str], None],
                 on_plan: Callable[[], None] = lambda: None,
                 on_inspected: Callable[[str], None] = lambda robot: None,
                 gate: Callable[[str, int], bool] | None = None) -> None:
        super().__init__(keys, emit, on_plan, on_inspected)
        self.now = self.t0 = time.monotonic()
        self.inbox = Inbox(session, gate=gate)  # gate: per-sender caps (shell.CapGate)
        self.inbox.subscribe(keys.robot_events, "event")
        self.inbox.subscribe(keys.plan, "plan")
        self.inbox.subscribe(keys.control, "control")
        self.inbox.watch_liveliness(keys.alive_all("robot"), "alive")

    def say(self, text: str, t: float | None = None) -> None:
        self.now = max(self.now, time.monotonic())
        super().say(text, t)

    def pump(self, timeout: float) -> None:
        d = self.inbox.get(timeout)
        for item in ([d] if d else []) + self.inbox.drain():
            self.take(item, time.monotonic())
        self.tick(time.monotonic())

    def close(self) -> None:
        self.pump(0.0)
        super().close()
        self.inbox.close()
