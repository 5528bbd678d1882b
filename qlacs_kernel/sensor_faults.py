"""Sensor fault specifications: what the sensor simulator is told to do wrong, and where.

A fault names a room (``*``: every room), a sensor kind (rc, tg or ``*``) and a mode with its
numbers; or, instead of a room, a robot: that robot's own sensor of that kind, in whatever room
it reads it (robots carry their sensors; the sensors process learns who asks from the query's
``robot`` parameter). It has two equivalent forms, checked as strictly:

- text, for ``qlacs sensors --fault``: ``ROOM:KIND:MODE[:k=v,...]``, e.g. ``E:tg:nan``,
  ``*:rc:drift:rate=0.5``, ``A:tg:slow:delay=3``; a robot's sensor:
  ``robot-sensor:ROBOT:KIND:MODE[:k=v,...]``, e.g. ``robot-sensor:R2:tg:low:factor=0.1``;
- a flat dict, for bus messages (`protocol.Fault` params) and TOML tables:
  ``{"room": "A", "kind": "tg", "mode": "slow", "delay": 3.0}``, with ``"robot": "R2"`` (and
  no room) for a robot's sensor.

Modes and their parameters (defaults are filled in, so both forms of a fault compare equal):

=========  ==================================================================================
stuck      every output reads ``value``, or, without it, the first output the element gave
dropout    no reply at all with probability ``p`` (default 1) per query
slow       the reply comes ``delay`` seconds late (default 2; at most 60)
spike      every ``every``-th output (default 2) is multiplied by ``factor`` (default 10)
nan        every output is NaN
range      outputs are physically impossible: alternately below the floor and above the top
drift      ``rate`` units of the reading (default 0.1) are added per second since the fault
           was installed (a slow, steady offset, as an ageing gas cell shows)
flap       the sensor alternates ``period`` queries (default 2) with no reply and ``period``
           queries with a good one, starting with the silent ones
low        every output reads ``factor`` (default 0.5, more than 0 and below 1) times the
           truth: a poisoned catalytic head. Its samples pass every plausibility check; only
           the bump test against the reference gas can catch it (if the factor is far enough
           from 1)
leak       the samples read ``factor`` (default 0.5, more than 0 and below 1) of the mine's
           air, the rest fresh air: a cracked sample line. The bump test gas reaches the head
           directly and reads true, so nothing the robot checks catches it; only another
           robot's reading of the same room shows it (a disputed room, `qlacs_kernel.trust`).
           Not among `qlacs sim`'s random faults: it is the false safe no check can see
=========  ==================================================================================

An *output* is one sample or one reading of the sensor's built-in reference: a fault in the
element corrupts both, which is how a bump test catches it (see `qlacs_kernel.hazards`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.keys import SENSOR_KINDS, check_id

ANY = "*"
ROBOT_SENSOR = "robot-sensor"  # the text form's prefix of a fault on a robot's own sensor
KINDS = (*SENSOR_KINDS, ANY)
MAX_DELAY_S = 60.0


@dataclass(frozen=True, slots=True)
class _Param:
    """One parameter of a mode: its default (None: optional, no default) and what it accepts."""

    default: float | None
    accepts: Callable[[float], bool]
    need: str


_ANY_NUMBER = _Param(None, lambda x: True, "a finite number")
_COUNT = "a whole number, 1 or more"


def _count(default: float) -> _Param:
    return _Param(default, lambda x: x >= 1 and x == int(x), _COUNT)


MODES: dict[str, dict[str, _Param]] = {
    "stuck": {"value": _ANY_NUMBER},
    "dropout": {"p": _Param(1.0, lambda x: 0.0 <= x <= 1.0, "a probability from 0 to 1")},
    "slow": {"delay": _Param(2.0, lambda x: 0.0 < x <= MAX_DELAY_S,
                             f"seconds, more than 0 and at most {MAX_DELAY_S:g}")},
    "spike": {"factor": _Param(10.0, lambda x: True, "a finite number"), "every": _count(2)},
    "nan": {},
    "range": {},
    "drift": {"rate": _Param(0.1, lambda x: True, "a finite number (units per second)")},
    "flap": {"period": _count(2)},
    "low": {"factor": _Param(0.5, lambda x: 0.0 < x < 1.0, "more than 0 and below 1")},
    "leak": {"factor": _Param(0.5, lambda x: 0.0 < x < 1.0, "more than 0 and below 1")},
}


@dataclass(frozen=True)
class SensorFault:
    """One injected sensor fault; `params` holds every parameter of its mode that has a value.
    `robot` set: the fault is that robot's own sensor's, in every room (`room` is then ``*``)."""

    room: str
    kind: str
    mode: str
    params: dict[str, float] = field(default_factory=dict)
    robot: str | None = None

    def matches(self, room: str, kind: str, robot: str | None = None) -> bool:
        """Whether this fault acts on sensor `kind` read in `room` (by `robot`, if known)."""
        if self.robot is not None and self.robot != robot:
            return False
        return self.room in (ANY, room) and self.kind in (ANY, kind)

    def to_params(self) -> dict[str, Any]:
        """The flat dict form (a bus message's params, a TOML table)."""
        where = {"robot": self.robot} if self.robot is not None else {"room": self.room}
        return {**where, "kind": self.kind, "mode": self.mode, **self.params}

    @classmethod
    def from_params(cls, data: Mapping[str, Any]) -> SensorFault:
        """Build a fault from its flat dict form; raises ConfigError naming the bad part."""
        where = f"sensor fault {dict(data)!r}" if isinstance(data, Mapping) else "sensor fault"
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a table of room, kind, mode and parameters, "
                              f"got {type(data).__name__}")
        names = {}
        robot = data.get("robot")
        if "robot" in data and "room" in data:
            raise ConfigError(f"{where}: give a room or a robot, not both")
        for key in ("room" if robot is None else "robot", "kind", "mode"):
            value = data.get(key)
            if not isinstance(value, str):
                raise ConfigError(f"{where}: {key!r} must be a string, got {value!r}")
            names[key] = value
        given = {k: v for k, v in data.items() if k not in names}
        for key, value in given.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ConfigError(f"{where}: {key} must be a number, got {value!r}")
        return _build(where, names.get("room", ANY), names["kind"], names["mode"],
                      {k: float(v) for k, v in given.items()}, robot)

    def __str__(self) -> str:
        args = ",".join(f"{k}={v:g}" for k, v in self.params.items())
        where = f"{ROBOT_SENSOR}:{self.robot}" if self.robot is not None else self.room
        return f"{where}:{self.kind}:{self.mode}" + (f":{args}" if args else "")


def parse_sensor_fault(text: str) -> SensorFault:
    """Parse ``ROOM:KIND:MODE[:k=v,...]``; raises ConfigError naming the bad part.

    It is read from the right, because a room name may itself contain ``:`` or ``=``.
    """
    where = f"sensor fault {text!r}"
    parts = text.split(":")
    robot = None
    if parts[0] == ROBOT_SENSOR and len(parts) >= 4:
        robot = parts[1]
        parts = ["*", *parts[2:]]
    args: dict[str, float] = {}
    if len(parts) >= 4 and parts[-1] not in MODES and (parts[-2] in MODES or "=" in parts[-1]):
        args = _parse_args(where, parts.pop())
    if len(parts) < 3 or (robot is not None and len(parts) != 3):
        raise ConfigError(f"{where}: use ROOM:KIND:MODE[:k=v,...] or {ROBOT_SENSOR}:ROBOT:KIND:"
                          "MODE[:k=v,...], e.g. E:tg:nan or robot-sensor:R2:tg:low:factor=0.1")
    mode, kind = parts.pop(), parts.pop()
    return _build(where, ":".join(parts), kind, mode, args, robot)


def _parse_args(where: str, text: str) -> dict[str, float]:
    args: dict[str, float] = {}
    for item in text.split(","):
        key, eq, raw = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ConfigError(f"{where}: parameter {item!r} is not k=v")
        if key in args:
            raise ConfigError(f"{where}: parameter {key!r} given twice")
        try:
            args[key] = float(raw)
        except ValueError:
            raise ConfigError(f"{where}: {key}={raw!r} is not a number") from None
    return args


def _build(where: str, room: str, kind: str, mode: str, given: dict[str, float],
           robot: str | None = None) -> SensorFault:
    """Check every part and fill in the mode's defaults."""
    for name, what in ((room, "room"), (robot, "robot")):
        if name is not None and (what == "robot" or name != ANY):
            try:
                check_id(name, what)
            except ConfigError as err:
                raise ConfigError(f"{where}: {err}") from None
    if kind not in KINDS:
        raise ConfigError(f"{where}: unknown sensor kind {kind!r} (use {', '.join(KINDS)})")
    if mode not in MODES:
        raise ConfigError(f"{where}: unknown mode {mode!r} (use one of {', '.join(MODES)})")
    spec = MODES[mode]
    params: dict[str, float] = {}
    for key, value in given.items():
        if key not in spec:
            takes = f"use {', '.join(spec)}" if spec else f"mode {mode} takes none"
            raise ConfigError(f"{where}: unknown parameter {key!r} for mode {mode} ({takes})")
        if not math.isfinite(value) or not spec[key].accepts(value):
            raise ConfigError(f"{where}: {key} must be {spec[key].need}, got {value:g}")
    for key, param in spec.items():
        value = given.get(key, param.default)
        if value is not None:
            params[key] = float(value)
    return SensorFault(room, kind, mode, params, robot)
