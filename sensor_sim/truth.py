"""Seeded ground truth and noisy readings. Pure: numpy Generators only, no I/O.

Each room gets a ground truth drawn from ranges typical of a ventilated, stable working (well
below every warning level of every profile), unless the mine file plants values for it. A reading
is the truth plus Gaussian noise of the instrument's typical precision, clipped at the physical
floor. Every reading is reproducible: the noise of the n-th query of (room, kind) comes from a
generator seeded with (seed, room, kind, n), whatever order the queries arrive in.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping

import numpy as np

from qlacs_kernel.hazards import READINGS, sensor_readings

#: Range a normal room's truth is drawn from, and the instrument noise (1 sigma).
BASELINE: dict[str, tuple[float, float, float]] = {
    "rc_mm": (0.2, 2.5, 0.1),
    "ch4": (0.02, 0.30, 0.01),
    "o2": (20.4, 20.9, 0.05),
    "co": (0.0, 8.0, 0.5),
    "h2s": (0.0, 1.5, 0.1),
    "no2": (0.0, 0.3, 0.02),
    "co2": (0.03, 0.15, 0.005),
}
_KINDS = {"rc": 1, "tg": 2}


def _room_code(room: str) -> int:
    return zlib.crc32(room.encode())


class GroundTruth:
    """The true value of every reading in every room of a mine."""

    def __init__(self, rooms: list[str], planted: Mapping[str, Mapping[str, float]],
                 seed: int) -> None:
        self.seed = seed
        self.truth: dict[str, dict[str, float]] = {}
        for room in rooms:
            rng = np.random.default_rng([seed, _room_code(room)])
            values = {name: float(rng.uniform(lo, hi)) for name, (lo, hi, _) in BASELINE.items()}
            values.update({k: float(v) for k, v in planted.get(room, {}).items()})
            self.truth[room] = values
        self._count: dict[tuple[str, str], int] = {}

    def knows(self, room: str) -> bool:
        return room in self.truth

    def read(self, room: str, kind: str) -> dict[str, float]:
        """One noisy reading of sensor `kind` (rc or tg) in `room`."""
        n = self._count.get((room, kind), 0)
        self._count[(room, kind)] = n + 1
        rng = np.random.default_rng([self.seed, _room_code(room), _KINDS[kind], n])
        out = {}
        for name in sensor_readings(kind):
            sigma = BASELINE[name][2]
            value = self.truth[room][name] + float(rng.normal(0.0, sigma))
            out[name] = round(max(READINGS[name].low, value), 4)
        return out
