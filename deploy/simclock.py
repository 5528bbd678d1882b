"""The simulated clock of `qlacs run --clock sim`, served from the launcher's own session.

One thread: it learns the robots of the mission from the first plan, takes every robot's
`ClockWait`, follows robot liveliness, and publishes a `ClockTick` whenever the fleet is settled
(`qlacs_kernel.simclock`). Timed faults fire at their simulated time, and faults after a robot's
N-th inspection at the moment the clock sees that inspection, both while the clock stands still:
the same seed fires them at the same point of the mission on any machine.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.io.bus import Delivery, Inbox, StopFlag
from qlacs_kernel.io.lanes import reliable_put
from qlacs_kernel.keys import Keys
from qlacs_kernel.simclock import ClockCore

log = logging.getLogger(__name__)

STALL_LOG_S = 10.0  # a clock that has not moved for this long says who holds it


class ClockServer:
    """Runs the simulated clock until `close()`. `injector` is the launcher's FaultInjector
    (its `fire_sim` and `next_at`); `now` is the simulated time of the last tick."""

    def __init__(self, session, keys: Keys, injector, on_tick: Callable[[float], None]
                 = lambda now: None, auth: Auth | None = None,
                 gate: Callable[[str, int], bool] | None = None) -> None:
        self._session = session
        self._keys = keys
        self._injector = injector
        self._on_tick = on_tick
        self._auth = auth or Auth(keys.mission)  # its own: its replay windows are its own
        self._enc = self._auth.encoder("clock")
        self._stop = StopFlag()
        self._inbox = Inbox(session, self._stop, gate)  # gate: per-sender caps
        self._inbox.subscribe(keys.clock_waits, "wait")
        self._inbox.subscribe(keys.plan, "plan")
        self._inbox.watch_liveliness(keys.alive_all("robot"), "alive")
        self.core: ClockCore | None = None
        self._gone_early: set[str] = set()
        self.rejected = 0
        self.now = 0.0
        self._thread = threading.Thread(target=self._run, name="sim-clock", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._inbox.close()

    def _run(self) -> None:
        moved = time.monotonic()
        warned = False
        while not self._stop.is_set():
            d = self._inbox.get(timeout=0.05)
            for item in ([d] if d is not None else []) + self._inbox.drain():
                try:
                    self._handle(item)
                except ProtocolError:
                    self.rejected += 1
            if self._step():
                moved, warned = time.monotonic(), False
            elif (self.core is not None and not warned
                  and time.monotonic() - moved > STALL_LOG_S and self.core.live()):
                warned = True
                log.warning("simulated clock at %.2f s has not moved for %.0f s; waiting for: "
                            "%s", self.core.now, STALL_LOG_S,
                            ", ".join(self.core.blocking()) or "nothing (no one waits for a time)")

    def _handle(self, d: Delivery) -> None:
        chunks = self._keys.chunks(d.key)
        if d.channel == "alive":
            if not d.put and len(chunks) == 3:
                if self.core is None:
                    self._gone_early.add(chunks[2])
                else:
                    self.core.lost(chunks[2])
        elif d.channel == "plan" and self.core is None:
            plan = self._auth.open(d.key, d.payload, expect=p.Plan, fresh=False).msg
            self.core = ClockCore(sorted(plan.routes))
            for rid in self._gone_early:
                self.core.lost(rid)
            self._injector.start(0.0)
        elif d.channel == "wait" and len(chunks) == 3 and self.core is not None:
            env = self._auth.open(d.key, d.payload, expect=p.ClockWait, sender=chunks[2])
            if env is not None:  # not a duplicate
                self.core.update(env.msg)

    def _step(self) -> bool:
        """Fire what is due, or move the clock on; True if something happened."""
        core = self.core
        if core is None or not core.settled():
            return False
        killed = self._injector.fire_sim(core.now, core.inspections())
        if killed is not None:
            for rid in killed:
                core.expect_gone(rid)
            return True  # settle again: the survivors take the faults in at this time
        t = core.next_time(self._injector.next_at())
        if t is None:
            return False
        tick = core.advance(t)
        self.now = tick.now
        reliable_put(self._session, self._keys.clock_tick,
                     self._enc.encode(p.ClockTick(now=tick.now, seq=tick.seq),
                                      key=self._keys.clock_tick))
        self._on_tick(tick.now)
        return True
