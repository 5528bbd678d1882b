"""A mission followed over the bus (read-only), one progress line per step: what `qlacs run`
and `qlacs launch` show while the mission runs."""

from __future__ import annotations

import time
from collections.abc import Callable

from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.io.bus import Delivery, Inbox
from qlacs_kernel.keys import Keys, natural_key

#: How long a vanished robot token waits for that robot's shutdown before it is called lost.
LOST_GRACE_S = 0.5


class Progress:
    """Follows the mission over the bus (read-only) and reports each step to `emit`.

    A robot withdraws its token only after its shutdown was acknowledged, and Zenoh delivers
    the two in that order; but each subscription has its own thread into the inbox, so the
    token's DELETE can be handled before the shutdown event. A vanished token is therefore
    called LOST only if no shutdown of that robot follows within LOST_GRACE_S (before, a robot
    that shut down normally was sometimes reported LOST)."""

    def __init__(self, keys: Keys, session, emit: Callable[[str], None],
                 on_plan: Callable[[], None] = lambda: None,
                 on_inspected: Callable[[str], None] = lambda robot: None) -> None:
        self.keys = keys
        self.emit = emit
        self.on_plan = on_plan
        self.on_inspected = on_inspected
        self.epoch = 0
        self.t0 = time.monotonic()
        self.clock = None  # the simulated clock's server, whose time the lines show
        self.inbox = Inbox(session)
        self.inbox.subscribe(keys.robot_events, "event")
        self.inbox.subscribe(keys.plan, "plan")
        self.inbox.subscribe(keys.control, "control")
        self.inbox.watch_liveliness(keys.alive_all("robot"), "alive")
        self.shutdown: set[str] = set()
        self.seen_alive: set[str] = set()
        self.inspected: dict[str, set[str]] = {}
        self._vanished: dict[str, float] = {}  # robot -> when its token vanished

    def pump(self, timeout: float) -> None:
        d = self.inbox.get(timeout)
        for item in ([d] if d else []) + self.inbox.drain():
            try:
                self._show(item)
            except ProtocolError:
                pass  # not ours to count; the coordinator counts rejections
        self._lost(time.monotonic() - LOST_GRACE_S)

    def _lost(self, before: float) -> None:
        """Say LOST for robots whose token vanished before `before` and that did not shut
        down meanwhile."""
        for rid, at in list(self._vanished.items()):
            if rid in self.shutdown:
                del self._vanished[rid]
            elif at <= before:
                del self._vanished[rid]
                self.say(f"{rid} LOST (its liveliness token vanished)")

    def say(self, text: str, t: float | None = None) -> None:
        """One progress line, stamped with the wall time since start, or on the simulated
        clock with simulated time (`t`, else the clock's time now)."""
        if self.clock is not None:
            t = self.clock.now if t is None else t
            self.emit(f"[t={t:7.2f}] {text}")
        else:
            self.emit(f"[{time.monotonic() - self.t0:6.2f}s] {text}")

    def _show(self, d: Delivery) -> None:
        chunks = self.keys.chunks(d.key)
        if d.channel == "alive" and len(chunks) == 3:
            rid = chunks[2]
            if d.put and rid not in self.seen_alive:
                self.seen_alive.add(rid)
                self.say(f"{rid} is up")
            elif d.put:
                if self._vanished.pop(rid, None) is None:
                    self.say(f"{rid} is reachable again")
            elif rid not in self.shutdown:
                self._vanished.setdefault(rid, time.monotonic())
        elif d.channel == "plan":
            plan = p.decode(d.payload, expect=p.Plan).msg
            if plan.epoch <= self.epoch:
                return
            self.epoch = plan.epoch
            if plan.epoch == 1:
                self.on_plan()
                self.say(f"plan epoch 1 ({plan.planner}): makespan {plan.makespan:g}, "
                          f"lower bound {plan.lower_bound:g}")
            else:
                self.say(f"plan epoch {plan.epoch}, re-planned by {plan.by} in "
                          f"{plan.planning_time_s:.3f} s without {', '.join(plan.dead)}: "
                          f"makespan {plan.makespan:g}")
            for rid in sorted(plan.routes, key=natural_key):
                walk = plan.routes[rid]
                rooms = [r for r, _ in walk]
                shown = "-".join(rooms) if len(rooms) <= 14 else (
                    "-".join(rooms[:6]) + f"-...({len(rooms) - 12} more)...-"
                    + "-".join(rooms[-6:]))
                self.say(f"  {rid}: {shown} (cost {walk[-1][1]:g})")
        elif d.channel == "control":
            self.say(f"ABORT: {p.decode(d.payload, expect=p.Abort).msg.reason}")
        elif d.channel == "event" and len(chunks) == 3:
            msg = p.decode(d.payload, sender=chunks[1]).msg
            if isinstance(msg, p.RoomInspected) and msg.room not in self.inspected.get(
                    msg.robot, ()):
                self.inspected.setdefault(msg.robot, set()).add(msg.room)
                self.on_inspected(msg.robot)
                self.say(f"{msg.robot} inspected {msg.room} at cost {msg.cost:g}: "
                         f"{msg.verdict.upper() if msg.verdict == 'unsafe' else msg.verdict}",
                         msg.t)
            elif isinstance(msg, p.RobotShutdown) and msg.robot not in self.shutdown:
                self.shutdown.add(msg.robot)
                if msg.status == "recalled":
                    self.say(f"{msg.robot} is back but was declared dead: recalled, its "
                             f"{len(msg.inspected)} result(s) kept", msg.t)
                else:
                    self.say(f"{msg.robot} shut down outside via {msg.exit} "
                             f"(cost {msg.cost:g})", msg.t)

    def close(self) -> None:
        self.pump(0.0)
        self._lost(float("inf"))
        self.inbox.close()
