"""Hazard rules: classify a room's readings as safe, warning, unsafe or inconclusive.

Thresholds come from a named profile (see DESIGN.md, "Hazard thresholds"). A missing, non-finite
or physically impossible reading makes the room `inconclusive`, never silently `safe`: a room is
only `safe` when every reading the profile asks for is present, plausible and below warning.

Plausibility of a sensor reply (`assess`): a sensor sends `SAMPLES` samples per reading and one
reading of its built-in reference (a bump test: a known gas, or a known target for the roof
gauge). A healthy instrument is never further than its `accuracy` from the truth, on the samples
as on the reference; a fault of the element (stuck, drift, spike, NaN, out of range) shows on the
reference too. A reading is trusted only if its samples are all finite and in the physical range,
not all identical (stuck), spread no more than a healthy instrument spreads, and the reference
reads within `tolerance` of its known value. Its value is then the median, with a `margin` that
bounds the true value; `classify` calls a reading whose margin straddles a threshold
`inconclusive` rather than guess.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

SAFE, WARNING, UNSAFE, INCONCLUSIVE = "safe", "warning", "unsafe", "inconclusive"
VERDICTS = (SAFE, WARNING, UNSAFE, INCONCLUSIVE)
_RANK = {SAFE: 0, WARNING: 1, UNSAFE: 2, INCONCLUSIVE: 3}


def rank(verdict: str) -> int:
    """How bad a verdict is: safe < warning < unsafe < inconclusive (unknown: the worst)."""
    return _RANK.get(verdict, len(_RANK))


#: Samples a sensor takes per reading; a reply with fewer is not trusted.
SAMPLES = 3


@dataclass(frozen=True, slots=True)
class Reading:
    """What one named reading means: unit, the plausible physical range, its sensor, and the
    instrument behind it: its accuracy (the largest error of a healthy instrument), and its
    reference (bump-test) value with the tolerance a reference reading must meet."""

    name: str
    label: str
    unit: str
    low: float
    high: float
    sensor: str  # rc (roof crack) or tg (toxic gas)
    accuracy: float
    reference: float
    tolerance: float

    @property
    def sigma(self) -> float:
        """The instrument's noise (1 sigma): its accuracy is a 3-sigma bound."""
        return self.accuracy / 3.0


# Bump gases as commonly used for multi-gas detectors (2.5 % CH4, 18 % O2, 100 ppm CO, 25 ppm
# H2S); the roof gauge checks itself against a 25 mm reference target.
READINGS: dict[str, Reading] = {r.name: r for r in (
    Reading("rc_mm", "roof displacement", "mm", 0.0, 500.0, "rc", 0.3, 25.0, 1.0),
    Reading("ch4", "methane CH4", "%", 0.0, 100.0, "tg", 0.03, 2.5, 0.25),
    Reading("o2", "oxygen O2", "%", 0.0, 100.0, "tg", 0.15, 18.0, 0.5),
    Reading("co", "carbon monoxide CO", "ppm", 0.0, 10_000.0, "tg", 1.5, 100.0, 10.0),
    Reading("h2s", "hydrogen sulphide H2S", "ppm", 0.0, 10_000.0, "tg", 0.3, 25.0, 2.5),
    Reading("no2", "nitrogen dioxide NO2", "ppm", 0.0, 1_000.0, "tg", 0.06, 10.0, 1.0),
    Reading("co2", "carbon dioxide CO2", "%", 0.0, 100.0, "tg", 0.015, 2.5, 0.25),
)}


@dataclass(frozen=True, slots=True)
class Limit:
    """Warning and unsafe levels of one reading; `below` for oxygen (too little is the hazard)."""

    warning: float | None
    unsafe: float
    below: bool = False


@dataclass(frozen=True, slots=True)
class Profile:
    """Named thresholds, and what to do about a reading past its warning level (`actions`:
    reading name -> the instruction; the entry decision lists it with every warning)."""

    name: str
    description: str
    limits: Mapping[str, Limit]
    actions: Mapping[str, str]


_COMMON = {
    "o2": Limit(None, 19.5, below=True),
    "co": Limit(35.0, 200.0),
    "h2s": Limit(10.0, 20.0),
    "no2": Limit(1.0, 5.0),
    "co2": Limit(None, 0.5),
    "rc_mm": Limit(5.0, 25.0),
}


#: What to do about a room with a warning (never an unsafe: nobody enters that room).
_ACTIONS = {
    "ch4": ("de-energise electrical equipment and stop all work there but ventilation until "
            "methane is below {warning:g} %"),
    "co": "ventilate and re-test; enter only with a personal CO monitor, for as short as possible",
    "h2s": "ventilate and re-test; enter only with a personal H2S monitor",
    "no2": "ventilate (diesel exhaust, blasting fumes) and re-test; enter only with a personal "
           "gas monitor",
    "rc_mm": "the roof is moving: have the ground support examined before anyone works there",
}


def _profile(name: str, description: str, ch4: Limit) -> Profile:
    limits = {"ch4": ch4, **_COMMON}
    actions = {k: text.format(warning=limits[k].warning) for k, text in _ACTIONS.items()
               if limits[k].warning is not None}
    return Profile(name, description, limits, actions)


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


def classify(readings: Mapping[str, float | None], profile: Profile | None = None, *,
             margins: Mapping[str, float] | None = None,
             doubts: Mapping[str, str] | None = None) -> Verdict:
    """The room's verdict from its readings, with one reason per reading that is not safe.

    The worst finding wins: inconclusive > unsafe > warning > safe. An inconclusive reading
    beside an unsafe one still reports the unsafe reason, so nothing alarming is hidden.

    Args:
        readings: value per reading name.
        profile: the thresholds (default profile if None).
        margins: how far the true value may be from the reading (see `assess`); a reading
            whose margin reaches across a threshold is inconclusive, not guessed.
        doubts: readings that cannot be trusted, with why; they are inconclusive and the why is
            their reason (a why shared by several readings is given once).
    """
    profile = profile or PROFILES[DEFAULT_PROFILE]
    margins, doubts = margins or {}, doubts or {}
    worst, reasons = SAFE, []
    for name, limit in profile.limits.items():
        spec = READINGS[name]
        if name in doubts:
            level, why = INCONCLUSIVE, f"{doubts[name]} (inconclusive)"
        else:
            level, why = _judge(spec, limit, readings.get(name), margins.get(name, 0.0))
        if level != SAFE and why not in reasons:
            reasons.append(why)
        if _RANK[level] > _RANK[worst]:
            worst = level
    # An unsafe finding is certain even if another reading failed: report it as unsafe.
    if worst == INCONCLUSIVE and any(r.endswith("(unsafe)") for r in reasons):
        worst = UNSAFE
    return Verdict(worst, tuple(reasons))


def implied(readings: Mapping[str, object], profile: Profile | None = None) -> Verdict:
    """The least a result's own readings say: each reading it gives judged as it stands (no
    margin); one not given, not a number or implausible is passed over (the result says why
    it was not trusted). An honest verdict is never better: a reading past a level by more
    than its margin is judged past it, and one within its margin of a level is inconclusive."""
    profile = profile or PROFILES[DEFAULT_PROFILE]
    worst, reasons = SAFE, []
    for name, limit in profile.limits.items():
        value, spec = readings.get(name), READINGS[name]
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or not math.isfinite(value) or not spec.low <= value <= spec.high):
            continue
        level, why = _judge(spec, limit, value, 0.0)
        if level != SAFE:
            reasons.append(why)
        if _RANK[level] > _RANK[worst]:
            worst = level
    return Verdict(worst, tuple(reasons))


def _judge(spec: Reading, limit: Limit, value: float | None,
           margin: float) -> tuple[str, str]:
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return INCONCLUSIVE, f"{spec.label}: no reading (inconclusive)"
    if not math.isfinite(value):
        return INCONCLUSIVE, f"{spec.label}: reading {value} is not a number (inconclusive)"
    if not spec.low <= value <= spec.high:
        return INCONCLUSIVE, (f"{spec.label}: {value:g} {spec.unit} is outside the plausible "
                              f"range {spec.low:g}-{spec.high:g} (inconclusive)")
    close = _straddled(limit, value, margin)
    if close:
        level, threshold = close
        return INCONCLUSIVE, (f"{spec.label} {value:.4g} ± {margin:.2g} {spec.unit} is too close "
                              f"to the {threshold:g} {spec.unit} {level} level to call "
                              "(inconclusive)")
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


def _straddled(limit: Limit, value: float, margin: float) -> tuple[str, float] | None:
    """The first threshold the true value, somewhere in value ± margin, may lie on either side
    of; None if the reading is on one side of every threshold."""
    for level, threshold in ((UNSAFE, limit.unsafe), (WARNING, limit.warning)):
        if threshold is not None and value - margin < threshold <= value + margin:
            return level, threshold
    return None


@dataclass(frozen=True, slots=True)
class Assessed:
    """One reading of a sensor reply as judged: its value and margin, or why it is not trusted."""

    value: float | None  # the median of the samples; None if they cannot be trusted
    margin: float = 0.0  # the true value lies within value ± margin
    problem: str = ""  # why the reading is not trusted ("" if it is)


def assess(kind: str, samples: Mapping[str, Sequence[object]],
           reference: Mapping[str, object]) -> dict[str, Assessed]:
    """Judge every reading of sensor `kind` from a reply's samples and reference readings."""
    return {name: _assess_one(READINGS[name], samples.get(name), reference.get(name))
            for name in sensor_readings(kind)}


def _assess_one(spec: Reading, samples: object, ref: object) -> Assessed:
    values, problem = _samples(spec, samples)
    ref_value, ref_problem = _reference(spec, ref)
    if problem or ref_problem:
        return Assessed(None, problem=f"{spec.label}: {problem or ref_problem}")
    value = _median(values)
    return Assessed(value, _margin(spec, value, abs(ref_value - spec.reference)))


def _median(values: Sequence[float]) -> float:
    """statistics.median, which loads fractions and decimal into every robot (half a MB of
    its memory, issue 16): the middle value, or the mean of the two middle ones."""
    data = sorted(values)
    n = len(data)
    if n == 0:
        raise ValueError("no median of no values")
    if n % 2:
        return data[n // 2]
    return (data[n // 2 - 1] + data[n // 2]) / 2


def _margin(spec: Reading, value: float, ref_error: float) -> float:
    """How far the truth may be from a trusted median `value`, given the error its reference
    reading showed. The median of healthy samples is within the accuracy; a fault small enough
    to pass the reference check shifts the reading by at most the reference error plus the
    reference's own accuracy (an offset), or by that much times value/reference (a gain error).
    The accuracy counts twice so a gain error's share of the noise is covered too."""
    scale = max(1.0, abs(value) / spec.reference)
    return 2.0 * spec.accuracy + (ref_error + spec.accuracy) * scale


def _samples(spec: Reading, samples: object) -> tuple[list[float], str]:
    """The samples as numbers, or why they cannot be trusted."""
    if not isinstance(samples, (list, tuple)) or not samples:
        return [], "no samples"
    if len(samples) < SAMPLES:
        return [], f"only {len(samples)} sample(s), {SAMPLES} needed"
    values = []
    for x in samples:
        value, bad = _measurement(spec, x)
        if bad:
            return [], f"sample {bad}"
        values.append(value)
    # A clean-air gas cell reads its floor steadily; a cell stuck there fails its reference.
    if len(set(values)) == 1 and values[0] != spec.low:
        return [], f"stuck: all {len(values)} samples read {values[0]:.4g} {spec.unit}"
    spread, healthy = max(values) - min(values), 2.0 * spec.accuracy
    if spread > healthy * (1.0 + 1e-9):  # the slack absorbs float rounding only
        return [], (f"spike or unstable: samples spread over {spread:.3g} {spec.unit}, a "
                    f"healthy sensor's over at most {healthy:g} {spec.unit}")
    return values, ""


def _reference(spec: Reading, ref: object) -> tuple[float, str]:
    """The reference reading as a number, or why the sensor failed its reference check."""
    value, bad = _measurement(spec, ref)
    if bad:
        return value, f"reference reading {bad}"
    if abs(value - spec.reference) > spec.tolerance:
        return value, (f"failed its reference check (read {value:.4g} {spec.unit} for "
                       f"{spec.reference:g} {spec.unit})")
    return value, ""


def _measurement(spec: Reading, x: object) -> tuple[float, str]:
    """One output as a number, or why it cannot be a real measurement."""
    if x is None:  # on the wire, NaN and infinity become None
        return math.nan, "missing or not a number"
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return math.nan, f"{x!r} is not a number"
    if not math.isfinite(x):
        return math.nan, f"{x} is not a number"
    if not spec.low <= x <= spec.high:
        return math.nan, (f"{x:.4g} {spec.unit} is outside the plausible range "
                          f"{spec.low:g}-{spec.high:g}")
    return float(x), ""


def sensor_readings(kind: str) -> list[str]:
    """The reading names a sensor kind (rc or tg) reports."""
    return [r.name for r in READINGS.values() if r.sensor == kind]


def disagree(name: str, a: float, b: float) -> bool:
    """Whether two trusted readings of `name` cannot both be right: they are further apart
    than the largest margins two instruments that passed their checks may have (`_margin`
    with a reference error at the tolerance's edge)."""
    spec = READINGS[name]
    return abs(a - b) > (_margin(spec, a, spec.tolerance) + _margin(spec, b, spec.tolerance))
