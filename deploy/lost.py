"""When a robot is LOST, one rule for every view of a running mission (`qlacs run`'s progress
lines, `qlacs status`): its liveliness token vanished, and no shutdown of that robot was heard
within LOST_GRACE_S.

A robot withdraws its token only after its shutdown was acknowledged, and Zenoh delivers the
two in that order; but each subscription has its own thread into a process's inbox, so the
token's DELETE can be handled before the shutdown event. Called LOST at once, a robot that had
shut down normally was reported LOST (1 run in 3 with 12 robots, no faults). Pure: the time is
passed in."""

from __future__ import annotations

#: How long a vanished robot token waits for that robot's shutdown before it is called lost.
LOST_GRACE_S = 0.5


class LostRule:
    """Vanished tokens, waiting for a shutdown or the grace to pass."""

    def __init__(self, grace_s: float = LOST_GRACE_S) -> None:
        self.grace_s = grace_s
        self.shutdown: set[str] = set()
        self.lost: set[str] = set()  # called LOST (and not back since)
        #: Ever called LOST: the coordinator counted them dead too (it does at once), so one
        #: that shuts down later is `recalled` in the report, whatever it says of itself.
        self.called: set[str] = set()
        self._vanished: dict[str, float] = {}  # robot -> when its token vanished

    def vanished(self, rid: str, now: float) -> None:
        if rid not in self.shutdown and rid not in self.lost:
            self._vanished.setdefault(rid, now)

    def back(self, rid: str) -> bool:
        """Its token is there again; True if it had been called LOST."""
        self._vanished.pop(rid, None)
        if rid in self.lost:
            self.lost.discard(rid)
            return True
        return False

    def shut_down(self, rid: str) -> None:
        self.shutdown.add(rid)
        self._vanished.pop(rid, None)
        self.lost.discard(rid)

    def pending(self, rid: str) -> bool:
        """Its token vanished and the grace is not over: not known yet."""
        return rid in self._vanished

    def confirm(self, rid: str) -> bool:
        """Another source says it died (a plan leaves it out): LOST now, without the grace, if
        its token is gone; True if that is news."""
        if rid in self._vanished:
            del self._vanished[rid]
            self.lost.add(rid)
            self.called.add(rid)
            return True
        return False

    def due(self, now: float) -> list[str]:
        """The robots that are LOST as of `now` and were not said to be before, in the order
        their tokens vanished."""
        out = [rid for rid, at in self._vanished.items() if at <= now - self.grace_s]
        for rid in out:
            del self._vanished[rid]
            self.lost.add(rid)
            self.called.add(rid)
        return out
