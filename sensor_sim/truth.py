"""Seeded ground truth and noisy sensor outputs. Pure: numpy Generators only, no I/O.

Each room gets a ground truth drawn from ranges typical of a ventilated, stable working (well
below every warning level of every profile), unless the mine file plants values for it. One
query of a sensor gives `SAMPLES` samples of each reading and one reading of the sensor's
built-in reference (see `qlacs_kernel.hazards`). Each output is the true (or reference) value
plus Gaussian noise of the instrument's sigma, bounded by its accuracy (a healthy instrument
meets its specification), and clipped at the physical floor. Every output is reproducible: the
noise of the n-th query of (room, kind) comes from a generator seeded with (seed, room, kind,
n), whatever order the queries arrive in.
"""

from __future__ import annotations

import functools
import math
import statistics
import zlib
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from qlacs_kernel.hazards import READINGS, SAMPLES, Reading, sensor_readings

#: Range a normal room's truth is drawn from (the noise comes from `hazards.READINGS`).
BASELINE: dict[str, tuple[float, float]] = {
    "rc_mm": (0.2, 2.5),
    "ch4": (0.02, 0.30),
    "o2": (20.4, 20.9),
    "co": (0.0, 8.0),
    "h2s": (0.0, 1.5),
    "no2": (0.0, 0.3),
    "co2": (0.03, 0.15),
}
_KINDS = {"rc": 1, "tg": 2}


def _room_code(room: str) -> int:
    return zlib.crc32(room.encode())


@functools.lru_cache(maxsize=1 << 16)
def _baseline(seed: int, room: str) -> dict[str, float]:
    """A normal room's truth (cached: the simulator and the invariants build the same mine's
    truth for every mission; callers copy it)."""
    rng = np.random.default_rng([seed, _room_code(room)])
    return {name: float(rng.uniform(lo, hi)) for name, (lo, hi) in BASELINE.items()}


@dataclass(frozen=True, slots=True)
class Output:
    """What a sensor's element gave for one query: samples and a reference reading per name."""

    samples: dict[str, list[float]]
    reference: dict[str, float]

    def values(self) -> dict[str, float | None]:
        """The median of each reading's samples; None where a sample is not a finite number."""
        return {name: _median(xs) for name, xs in self.samples.items()}


def _median(xs: list[float]) -> float | None:
    if not xs or not all(math.isfinite(x) for x in xs):
        return None
    return float(statistics.median(xs))


class GroundTruth:
    """The true value of every reading in every room of a mine."""

    def __init__(self, rooms: list[str], planted: Mapping[str, Mapping[str, float]],
                 seed: int) -> None:
        self.seed = seed
        self.truth: dict[str, dict[str, float]] = {}
        for room in rooms:
            values = dict(_baseline(seed, room))
            values.update({k: float(v) for k, v in planted.get(room, {}).items()})
            self.truth[room] = values
        self._count: dict[tuple[str, str], int] = {}
        #: Where the noise comes from: `noise` here; the simulator, which runs the same
        #: queries in many missions, hands in a memoised copy of the very same function.
        self.noise = noise

    def knows(self, room: str) -> bool:
        return room in self.truth

    def sample(self, room: str, kind: str) -> Output:
        """One query of sensor `kind` (rc or tg) in `room`: samples and reference readings."""
        n = self._count.get((room, kind), 0)
        self._count[(room, kind)] = n + 1
        specs = [READINGS[name] for name in sensor_readings(kind)]
        rows = self.noise(self.seed, room, kind, n)
        samples, reference = {}, {}
        for spec, row in zip(specs, rows):
            samples[spec.name] = [_floor(spec, self.truth[room][spec.name] + e)
                                  for e in row[:SAMPLES]]
            reference[spec.name] = _floor(spec, spec.reference + row[SAMPLES])
        return Output(samples, reference)

    def read(self, room: str, kind: str) -> dict[str, float | None]:
        """One noisy reading of sensor `kind` in `room`: the median of one query's samples."""
        return self.sample(room, kind).values()


def noise(seed: int, room: str, kind: str, n: int) -> list[list[float]]:
    """The noise of the n-th query of sensor `kind` in `room`: per reading of the sensor,
    `SAMPLES` sample errors and the reference's, each bounded by the instrument's accuracy."""
    rng = np.random.default_rng([seed, _room_code(room), _KINDS[kind], n])
    specs = [READINGS[name] for name in sensor_readings(kind)]
    sigma = np.array([[s.sigma] for s in specs])
    bound = np.array([[s.accuracy] for s in specs])
    return np.clip(rng.normal(0.0, sigma, (len(specs), SAMPLES + 1)), -bound, bound).tolist()


def _floor(spec: Reading, value: float) -> float:
    return max(spec.low, float(value))
