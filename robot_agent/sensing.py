"""How a robot reads a room's sensors: bounded retries, plausibility checks, an honest verdict.

Independent of Zenoh: the agent supplies `query(room, kind, timeout_s)`, which returns the
decoded reply or None (no reply in time, or a reply it rejected). Each sensor is queried until
every one of its readings is trusted (`hazards.assess`), at most `attempts` times; a reading
trusted in any attempt counts. A reading never trusted makes the room `inconclusive` (never
`safe`) with the reason in the verdict, so the report can list the room for re-inspection. The
robot recomputes each value from the samples: the reply's own `values` are not relied on.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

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


@dataclass(frozen=True, slots=True)
class _SensorResult:
    trusted: dict[str, Assessed]
    doubts: dict[str, str]  # reading name -> why it is not trusted
    attempts: int


def read_room(query: Query, room: str, *, timeout_s: float, attempts: int,
              profile: Profile | None = None) -> RoomReading:
    """Read both sensors of `room` and classify it by `profile` (the default if None).

    Args:
        query: asks one sensor once (see `Query`).
        timeout_s: passed to every query: how long to wait for one reply.
        attempts: the most queries per sensor (1 or more).
    """
    if attempts < 1:
        raise ValueError(f"attempts must be 1 or more, got {attempts}")
    values: dict[str, float | None] = {}
    margins: dict[str, float] = {}
    doubts: dict[str, str] = {}
    tries: dict[str, int] = {}
    for kind in SENSOR_KINDS:
        result = _read_sensor(query, room, kind, timeout_s, attempts)
        tries[kind] = result.attempts
        doubts.update(result.doubts)
        for name in sensor_readings(kind):
            got = result.trusted.get(name)
            values[name] = got.value if got else None
            if got:
                margins[name] = got.margin
    verdict = classify(values, profile, margins=margins, doubts=doubts)
    problems = list(dict.fromkeys(doubts.values()))
    return RoomReading(values=values, verdict=verdict, problems=problems, attempts=tries)


def _read_sensor(query: Query, room: str, kind: str, timeout_s: float,
                 attempts: int) -> _SensorResult:
    """Query one sensor until all its readings are trusted or the attempts run out."""
    names = sensor_readings(kind)
    trusted: dict[str, Assessed] = {}
    last_problem: dict[str, str] = {}
    made = 0
    while made < attempts and len(trusted) < len(names):
        made += 1
        reply = query(room, kind, timeout_s)
        if reply is None or reply.room != room or reply.kind != kind:
            continue
        for name, judged in assess(kind, reply.samples, reply.reference).items():
            if judged.problem:
                last_problem[name] = judged.problem
            else:
                trusted.setdefault(name, judged)
    silent = f"{kind}: no reply after {made} attempt{'s' if made != 1 else ''}"
    doubts = {name: last_problem.get(name, silent) for name in names if name not in trusted}
    return _SensorResult(trusted, doubts, made)
