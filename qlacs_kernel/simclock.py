"""The simulated clock (`--clock sim`): discrete events shared over Zenoh, so that the same seed
gives the same run whatever the machine's load.

Robots travel in simulated time: an edge of cost c takes c x time_scale simulated seconds. Only
the clock moves that time on, by a tick on ``clock/tick``; every robot says on
``clock/wait/<id>`` what it waits for (`protocol.ClockWait`). The clock moves only when the
fleet is *settled*:

- every live robot has taken in the last tick and is not busy (deciding, reading sensors and
  re-planning take no simulated time);
- every live robot has heard every decision every other live robot has made (so nobody acts on
  a stale view: the message travelling to it is part of "now");
- every live robot has seen every death the clock has seen, and every robot a fault killed is
  seen dead (a death is taken in, and re-planned around, at the simulated time it happened).

Then it jumps to the earliest time a robot waits for, or to the next timed fault, whichever
comes first. A robot whose liveliness vanished is no longer waited for: a dead robot never
blocks the clock. Robots that wait for the same time all go at once; what one of them decides
never depends on which goes first (the plan decides who inspects a room, never the clock).

This module is the clock's pure core (no I/O); `deploy.simclock` runs it over the bus.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from qlacs_kernel import protocol as p

WALL, SIM = "wall", "sim"
CLOCKS = (WALL, SIM)
#: Simulated times are rounded to this many decimals wherever they are computed (robots and
#: clock alike), so that 0.1 + 0.2 is 0.3 on both sides.
SIM_DIGITS = 9


@dataclass(frozen=True, slots=True)
class Tick:
    now: float
    seq: int


class ClockCore:
    """The clock's state: simulated time, the robots of the plan and what each waits for."""

    def __init__(self, robots: Iterable[str]) -> None:
        self.now = 0.0
        self.seq = 0
        self._waits: dict[str, p.ClockWait | None] = {r: None for r in robots}
        self.gone: set[str] = set()
        self._expected_gone: set[str] = set()

    @property
    def robots(self) -> list[str]:
        return list(self._waits)

    def update(self, wait: p.ClockWait) -> bool:
        """Take a robot's report; False if it is not a robot of the plan (or is gone)."""
        if wait.robot not in self._waits or wait.robot in self.gone:
            return False
        self._waits[wait.robot] = wait
        return True

    def lost(self, robot: str) -> None:
        """Its liveliness vanished (died, or shut down at the end): never waited for again."""
        if robot in self._waits:
            self.gone.add(robot)

    def expect_gone(self, robot: str) -> None:
        """A fault killed it: do not move on until its death is seen."""
        if robot in self._waits:
            self._expected_gone.add(robot)

    def live(self) -> list[str]:
        return [r for r in self._waits if r not in self.gone]

    def inspections(self) -> dict[str, int]:
        return {r: w.inspected for r, w in self._waits.items() if w is not None}

    def settled(self) -> bool:
        """May the clock move on (see the module docstring)?"""
        if self._expected_gone - self.gone:
            return False
        live = self.live()
        waits = [self._waits[r] for r in live]
        if any(w is None or w.busy or w.seen != self.seq or not self.gone <= set(w.gone)
               for w in waits):
            return False
        steps = {w.robot: w.step for w in waits if w is not None}
        return all(w.heard.get(q, 0) >= n for w in waits if w is not None
                   for q, n in steps.items() if q != w.robot)

    def next_time(self, timer: float | None = None) -> float | None:
        """The next simulated time anyone waits for (`timer`: the next timed fault); None if
        nobody waits for a time."""
        times = [w.until for r in self.live() if (w := self._waits[r]) is not None
                 and w.until is not None]
        if timer is not None:
            times.append(timer)
        return max(self.now, min(times)) if times else None

    def advance(self, t: float) -> Tick:
        self.now = round(max(self.now, t), SIM_DIGITS)
        self.seq += 1
        return Tick(self.now, self.seq)

    def blocking(self) -> list[str]:
        """Who keeps the clock from moving, in words (for a log line when it stalls)."""
        out = sorted(f"{r} (seen dead, not yet)" for r in self._expected_gone - self.gone)
        for r in self.live():
            w = self._waits[r]
            if w is None:
                out.append(f"{r} (not reported)")
            elif w.busy or w.seen != self.seq:
                out.append(f"{r} ({'busy' if w.busy else 'tick not taken in'})")
            elif not self.gone <= set(w.gone):
                out.append(f"{r} (deaths not taken in)")
        return out
