"""How a robot reads a room's sensors: bounded retries, plausibility checks, an honest verdict.

Independent of Zenoh: a `SensorRead` takes one reply (or silence) at a time, as the robot's core
receives them; `read_room` drives it with a `query(room, kind, timeout_s)` that returns the
decoded reply or None (no reply in time, or a reply it rejected). Each sensor is queried until
every one of its readings is trusted (`hazards.assess`), at most `attempts` times; a reading
trusted in any attempt counts. A reading never trusted makes the room `inconclusive` (never
`safe`) with the reason in the verdict, so the report can list the room for re-inspection. The
robot recomputes each value from the samples: the reply's own `values` are not relied on.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from qlacs_kernel import protocol as p
from qlacs_kernel.hazards import Assessed, Profile, Verdict, assess, classify, sensor_readings
from qlacs_kernel.keys import SENSOR_KINDS

#: query(room, kind, timeout_s) -> the reply, or None for no (acceptable) reply in time.
Query = Callable[[str, str, float], p.SensorReading | None]


@dataclass(frozen=True, slots=True)
class RoomReading:
    """A room's readings and verdict, with what went wrong with its sensors."""

    values: dict[str, float | None]  # trusted median per reading; None where untrusted
    verdict: Verdict
    problems: list[str]  # why readings could not be trusted, one line each
    attempts: dict[str, int]  # queries made per sensor kind
    #: Kinds not trusted because of the sensor itself: it failed its checks here, or it was
    #: suspect already (`qlacs_kernel.trust`); silence is not the sensor's fault.
    untrusted: list[str] = field(default_factory=list)


def read_room(query: Query, room: str, *, timeout_s: float, attempts: int,
              profile: Profile | None = None) -> RoomReading:
    """Read both sensors of `room` and classify it by `profile` (the default if None), asking
    `query` one reply at a time (the robot's core asks through the bus instead, with the same
    `SensorRead`s).

    Args:
        query: asks one sensor once (see `Query`).
        timeout_s: passed to every query: how long to wait for one reply.
        attempts: the most queries per sensor (1 or more).
    """
    reads = {kind: SensorRead(room, kind, attempts) for kind in SENSOR_KINDS}
    for kind, read in reads.items():
        while not read.done:
            read.take(query(room, kind, timeout_s))
    return room_reading(reads.values(), profile)


class SensorRead:
    """One sensor of one room, queried until all its readings are trusted or `attempts` replies
    (or silences) are in."""

    def __init__(self, room: str, kind: str, attempts: int) -> None:
        if attempts < 1:
            raise ValueError(f"attempts must be 1 or more, got {attempts}")
        self.room, self.kind, self.attempts = room, kind, attempts
        self.names = sensor_readings(kind)
        self.trusted: dict[str, Assessed] = {}
        self._problem: dict[str, str] = {}
        self.made = 0

    @property
    def done(self) -> bool:
        return self.made >= self.attempts or len(self.trusted) == len(self.names)

    def take(self, reply: p.SensorReading | None) -> None:
        """The outcome of one query: its reply, or None for no (acceptable) reply in time."""
        self.made += 1
        if reply is None or reply.room != self.room or reply.kind != self.kind:
            return
        for name, judged in assess(self.kind, reply.samples, reply.reference).items():
            if judged.problem:
                self._problem[name] = judged.problem
            else:
                self.trusted.setdefault(name, judged)

    @property
    def failed(self) -> bool:
        """Whether a reading stayed untrusted because the sensor's replies failed their checks
        (not because it was silent)."""
        return any(name in self._problem for name in self.names if name not in self.trusted)

    def doubts(self) -> dict[str, str]:
        """Why each reading not trusted is not: its last problem, or the silence."""
        made = self.made
        silent = f"{self.kind}: no reply after {made} attempt{'s' if made != 1 else ''}"
        return {name: self._problem.get(name, silent) for name in self.names
                if name not in self.trusted}


def room_reading(reads, profile: Profile | None = None,
                 suspect: Mapping[str, str] | None = None) -> RoomReading:
    """The room's values and verdict from its finished `SensorRead`s; `suspect`: the kinds of
    this robot's sensors that are suspect, with why: their readings are not trusted."""
    values: dict[str, float | None] = {}
    margins: dict[str, float] = {}
    doubts: dict[str, str] = {}
    tries: dict[str, int] = {}
    untrusted: list[str] = []
    suspect = suspect or {}
    for read in reads:
        tries[read.kind] = read.made
        if read.kind in suspect:
            why = f"{read.kind}: this robot's sensor is suspect ({suspect[read.kind]})"
            doubts.update({name: why for name in read.names})
            values.update({name: None for name in read.names})
            untrusted.append(read.kind)
            continue
        if read.failed:
            untrusted.append(read.kind)
        doubts.update(read.doubts())
        for name in read.names:
            got = read.trusted.get(name)
            values[name] = got.value if got else None
            if got:
                margins[name] = got.margin
    verdict = classify(values, profile, margins=margins, doubts=doubts)
    problems = list(dict.fromkeys(doubts.values()))
    return RoomReading(values=values, verdict=verdict, problems=problems, attempts=tries,
                       untrusted=untrusted)
