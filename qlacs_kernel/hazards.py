"""Hazard rules: classify a room's readings as safe, warning, unsafe or inconclusive.

Thresholds come from a named profile (see DESIGN.md, "Hazard thresholds"). A missing, non-finite
or physically impossible reading makes the room `inconclusive`, never silently `safe`: a room is
only `safe` when every reading the profile asks for is present, plausible and below warning.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

SAFE, WARNING, UNSAFE, INCONCLUSIVE = "safe", "warning", "unsafe", "inconclusive"
VERDICTS = (SAFE, WARNING, UNSAFE, INCONCLUSIVE)
_RANK = {SAFE: 0, WARNING: 1, UNSAFE: 2, INCONCLUSIVE: 3}


@dataclass(frozen=True, slots=True)
class Reading:
    """What one named reading means: unit, the plausible physical range, its sensor."""

    name: str
    label: str
    unit: str
    low: float
    high: float
    sensor: str  # rc (roof crack) or tg (toxic gas)


READINGS: dict[str, Reading] = {r.name: r for r in (
    Reading("rc_mm", "roof displacement", "mm", 0.0, 500.0, "rc"),
    Reading("ch4", "methane CH4", "%", 0.0, 100.0, "tg"),
    Reading("o2", "oxygen O2", "%", 0.0, 100.0, "tg"),
    Reading("co", "carbon monoxide CO", "ppm", 0.0, 10_000.0, "tg"),
    Reading("h2s", "hydrogen sulphide H2S", "ppm", 0.0, 10_000.0, "tg"),
    Reading("no2", "nitrogen dioxide NO2", "ppm", 0.0, 1_000.0, "tg"),
    Reading("co2", "carbon dioxide CO2", "%", 0.0, 100.0, "tg"),
)}


@dataclass(frozen=True, slots=True)
class Limit:
    """Warning and unsafe levels of one reading; `below` for oxygen (too little is the hazard)."""

    warning: float | None
    unsafe: float
    below: bool = False


@dataclass(frozen=True, slots=True)
class Profile:
    name: str
    description: str
    limits: Mapping[str, Limit]


_COMMON = {
    "o2": Limit(None, 19.5, below=True),
    "co": Limit(35.0, 200.0),
    "h2s": Limit(10.0, 20.0),
    "no2": Limit(1.0, 5.0),
    "co2": Limit(None, 0.5),
    "rc_mm": Limit(5.0, 25.0),
}


def _profile(name: str, description: str, ch4: Limit) -> Profile:
    return Profile(name, description, {"ch4": ch4, **_COMMON})


PROFILES: dict[str, Profile] = {p.name: p for p in (
    _profile("us-coal", "US coal (30 CFR 75.323 methane; NIOSH CO/H2S/NO2; O2 19.5 %)",
             Limit(1.0, 1.5)),
    _profile("nsw", "New South Wales coal (CH4 1.25 % / 2 %)", Limit(1.25, 2.0)),
    _profile("queensland", "Queensland coal (CH4 2.5 % unsafe)", Limit(None, 2.5)),
    _profile("us-mnm-gassy", "US metal/non-metal gassy mines (CH4 0.5 % / 1.0 %)",
             Limit(0.5, 1.0)),
)}
DEFAULT_PROFILE = "us-coal"


@dataclass(frozen=True, slots=True)
class Verdict:
    verdict: str
    reasons: tuple[str, ...]


def classify(readings: Mapping[str, float | None], profile: Profile | None = None) -> Verdict:
    """The room's verdict from its readings, with one reason per reading that is not safe.

    The worst finding wins: inconclusive > unsafe > warning > safe. An inconclusive reading
    beside an unsafe one still reports the unsafe reason, so nothing alarming is hidden.
    """
    profile = profile or PROFILES[DEFAULT_PROFILE]
    worst, reasons = SAFE, []
    for name, limit in profile.limits.items():
        spec = READINGS[name]
        value = readings.get(name)
        level, why = _judge(spec, limit, value)
        if level != SAFE:
            reasons.append(why)
        if _RANK[level] > _RANK[worst]:
            worst = level
    # An unsafe finding is certain even if another reading failed: report it as unsafe.
    if worst == INCONCLUSIVE and any(r.endswith("(unsafe)") for r in reasons):
        worst = UNSAFE
    return Verdict(worst, tuple(reasons))


def _judge(spec: Reading, limit: Limit, value: float | None) -> tuple[str, str]:
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return INCONCLUSIVE, f"{spec.label}: no reading (inconclusive)"
    if not math.isfinite(value):
        return INCONCLUSIVE, f"{spec.label}: reading {value} is not a number (inconclusive)"
    if not spec.low <= value <= spec.high:
        return INCONCLUSIVE, (f"{spec.label}: {value:g} {spec.unit} is outside the plausible "
                              f"range {spec.low:g}-{spec.high:g} (inconclusive)")
    text = f"{spec.label} {value:.4g} {spec.unit}"
    if limit.below:
        if value < limit.unsafe:
            return UNSAFE, f"{text} < {limit.unsafe:g} {spec.unit} (unsafe)"
        if limit.warning is not None and value < limit.warning:
            return WARNING, f"{text} < {limit.warning:g} {spec.unit} (warning)"
        return SAFE, ""
    if value >= limit.unsafe:
        return UNSAFE, f"{text} >= {limit.unsafe:g} {spec.unit} (unsafe)"
    if limit.warning is not None and value >= limit.warning:
        return WARNING, f"{text} >= {limit.warning:g} {spec.unit} (warning)"
    return SAFE, ""


def sensor_readings(kind: str) -> list[str]:
    """The reading names a sensor kind (rc or tg) reports."""
    return [r.name for r in READINGS.values() if r.sensor == kind]
