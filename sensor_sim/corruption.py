"""Sensor faults applied to the sensors' outputs. Pure: an injected Generator, the time passed
in with each call, no I/O.

Each fault acts on every sensor it matches and keeps, per sensor, what it has done so far (the
queries and outputs it has seen, the value it is stuck at). Faults apply in the order they were
installed. The modes and their parameters are described in `qlacs_kernel.sensor_faults`.

Time is what the caller says it is (`now`, seconds): the sensors core passes its own time, or the
simulated time a robot sends with its query, so that a drift reads the same on any machine.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.hazards import READINGS
from qlacs_kernel.sensor_faults import ANY, SensorFault
from sensor_sim.truth import Output

#: Maps (reading name, output index, value) to the value the faulty element gives.
Corruption = Callable[[str, int, float], float]


@dataclass(frozen=True, slots=True)
class Fate:
    """What becomes of one query: the output to send (None: no reply at all), and how late."""

    output: Output | None
    delay_s: float = 0.0


@dataclass(slots=True)
class _Track:
    """What one fault has done to one sensor so far."""

    queries: int = 0
    outputs: int = 0  # samples and reference readings, per reading name
    stuck: dict[str, float] = field(default_factory=dict)


@dataclass(slots=True)
class _Active:
    fault: SensorFault
    since: float  # the time it was installed (drift grows from here)
    tracks: dict[tuple[str, str], _Track] = field(default_factory=dict)


class FaultBox:
    """The faults in force on the sensors of one mine."""

    def __init__(self, rng: np.random.Generator) -> None:
        # Each dropout draw comes from its own generator, seeded by the query it decides
        # (room, kind, how many came before): the same seed drops the same queries whatever
        # order the robots ask in (the simulated clock relies on it).
        self._base = int(rng.integers(2**62))
        self._active: list[_Active] = []

    @property
    def faults(self) -> list[SensorFault]:
        return [a.fault for a in self._active]

    def add(self, fault: SensorFault, now: float = 0.0) -> None:
        """Install `fault` at time `now` (a drift grows from then)."""
        self._active.append(_Active(fault, now))

    def clear(self) -> None:
        self._active.clear()

    def apply(self, room: str, kind: str, output: Output, now: float = 0.0,
              robot: str | None = None) -> Fate:
        """What the faults make of one query's healthy `output`, asked at time `now` (by
        `robot`, if the query says: a fault on a robot's own sensor acts on its queries only,
        and keeps its state per robot, as the robot carries the sensor from room to room)."""
        silent, delay = False, 0.0
        for active in self._active:
            if not active.fault.matches(room, kind, robot):
                continue
            where = (f"@{robot}", kind) if active.fault.robot is not None else (room, kind)
            track = active.tracks.setdefault(where, _Track())
            params = active.fault.params
            mode = active.fault.mode
            if mode == "dropout":
                draw = np.random.default_rng(
                    [self._base, zlib.crc32(where[0].encode()), zlib.crc32(kind.encode()),
                     track.queries]).random()
                silent |= bool(draw < params["p"])
            elif mode == "flap":
                silent |= (track.queries // int(params["period"])) % 2 == 0
            elif mode == "slow":
                delay = max(delay, params["delay"])
            elif mode == "leak":
                output = _leak(output, params["factor"])
            else:
                corruption = _CORRUPTIONS[mode](active, track, now)
                output = _corrupt(output, track, corruption)
            track.queries += 1
        return Fate(None if silent else output, delay)


def _stuck(active: _Active, track: _Track, now: float) -> Corruption:
    value = active.fault.params.get("value")
    return lambda name, i, x: track.stuck.setdefault(name, x if value is None else value)


def _spike(active: _Active, track: _Track, now: float) -> Corruption:
    every, factor = int(active.fault.params["every"]), active.fault.params["factor"]
    return lambda name, i, x: x * factor if (i + 1) % every == 0 else x


def _nan(active: _Active, track: _Track, now: float) -> Corruption:
    return lambda name, i, x: math.nan


def _range(active: _Active, track: _Track, now: float) -> Corruption:
    return _out_of_range


def _drift(active: _Active, track: _Track, now: float) -> Corruption:
    offset = active.fault.params["rate"] * (now - active.since)
    return lambda name, i, x: x + offset


def _low(active: _Active, track: _Track, now: float) -> Corruption:
    factor = active.fault.params["factor"]
    return lambda name, i, x: x * factor


#: The modes that corrupt outputs (the others drop or delay the reply).
_CORRUPTIONS: dict[str, Callable[[_Active, _Track, float], Corruption]] = {
    "stuck": _stuck, "spike": _spike, "nan": _nan, "range": _range, "drift": _drift,
    "low": _low,
}


#: What a reading is in fresh air, which a leak draws in (0 for the readings not listed).
FRESH_AIR = {"o2": 20.9}


def _leak(output: Output, factor: float) -> Output:
    """The samples `factor` of the mine's air and the rest fresh air; the reference (the
    bump test's gas, applied at the head) untouched."""
    samples = {name: [factor * x + (1 - factor) * FRESH_AIR.get(name, 0.0) for x in xs]
               for name, xs in output.samples.items()}
    return Output(samples, dict(output.reference))


def _out_of_range(name: str, index: int, value: float) -> float:
    """Alternately below the floor and above the top of the reading's range."""
    spec = READINGS[name]
    span = spec.high - spec.low
    return spec.low - span if index % 2 == 0 else spec.high + span


def _corrupt(output: Output, track: _Track, fn: Corruption) -> Output:
    """Apply `fn` to every output in the order the element gives them: the samples of each
    reading, then its reference reading (numbered on from the sensor's earlier outputs)."""
    samples = {name: [fn(name, track.outputs + i, x) for i, x in enumerate(xs)]
               for name, xs in output.samples.items()}
    reference = {name: fn(name, track.outputs + len(output.samples.get(name, ())), x)
                 for name, x in output.reference.items()}
    track.outputs += 1 + max((len(xs) for xs in output.samples.values()), default=0)
    return Output(samples, reference)


def check_rooms(faults: Iterable[SensorFault], rooms: Iterable[str]) -> None:
    """Raise ConfigError for a fault naming a room the mine does not have."""
    known = set(rooms)
    for fault in faults:
        if fault.room != ANY and fault.room not in known:
            raise ConfigError(f"sensor fault '{fault}': no room {fault.room!r} in this mine")
