"""Hazard classification by the default profile: never a false safe."""

from __future__ import annotations

import math

import pytest

from qlacs_kernel.hazards import PROFILES, classify
from sensor_sim.truth import GroundTruth

NORMAL = {"rc_mm": 1.0, "ch4": 0.1, "o2": 20.8, "co": 3.0, "h2s": 0.5, "no2": 0.1, "co2": 0.05}


@pytest.mark.parametrize("change, verdict", [
    ({}, "safe"),
    ({"ch4": 1.0}, "warning"),
    ({"ch4": 1.5}, "unsafe"),
    ({"o2": 19.4}, "unsafe"),
    ({"co": 35}, "warning"),
    ({"co": 200}, "unsafe"),
    ({"h2s": 20}, "unsafe"),
    ({"no2": 1.0}, "warning"),
    ({"co2": 0.5}, "unsafe"),
    ({"rc_mm": 5.0}, "warning"),
    ({"rc_mm": 25.0}, "unsafe"),
    ({"ch4": None}, "inconclusive"),
    ({"ch4": math.nan}, "inconclusive"),
    ({"o2": 140.0}, "inconclusive"),
    ({"co": -3.0}, "inconclusive"),
    ({"ch4": None, "co": 500}, "unsafe"),  # a certain hazard is not hidden by a failed sensor
])
def test_classify(change, verdict):
    v = classify({**NORMAL, **change})
    assert v.verdict == verdict
    assert bool(v.reasons) == (verdict != "safe")


def test_missing_reading_is_never_safe():
    readings = dict(NORMAL)
    del readings["rc_mm"]
    assert classify(readings).verdict == "inconclusive"


def test_profiles_differ_on_methane():
    assert classify({**NORMAL, "ch4": 1.3}, PROFILES["nsw"]).verdict == "warning"
    assert classify({**NORMAL, "ch4": 1.3}, PROFILES["queensland"]).verdict == "safe"
    assert classify({**NORMAL, "ch4": 0.6}, PROFILES["us-mnm-gassy"]).verdict == "warning"


def test_ground_truth_is_safe_unless_planted_and_reproducible():
    rooms = [f"r{i}" for i in range(200)]
    truth = GroundTruth(rooms, {"r7": {"ch4": 2.2}}, seed=3)
    again = GroundTruth(rooms, {"r7": {"ch4": 2.2}}, seed=3)
    for room in rooms:
        readings = {**truth.read(room, "rc"), **truth.read(room, "tg")}
        assert readings == {**again.read(room, "rc"), **again.read(room, "tg")}
        expected = "unsafe" if room == "r7" else "safe"
        assert classify(readings).verdict == expected, (room, readings)


def test_an_honest_verdict_is_never_better_than_what_its_readings_imply():
    """`implied` (what the coordinator checks a result's verdict against, issue 17) judges
    each reading as it stands: for every value and margin, the verdict a robot reaches with
    that margin is at least as bad, unless it is inconclusive."""
    from qlacs_kernel.claims import understated
    from qlacs_kernel.hazards import implied, rank
    for name, values in {"ch4": [0.1, 0.95, 1.0, 1.02, 1.45, 1.5, 1.6, 2.0],
                         "o2": [18.0, 19.4, 19.5, 19.6, 20.8], "rc_mm": [1.0, 5.0, 24.9, 25]
                         }.items():
        for value in values:
            for margin in (0.0, 0.01, 0.05, 0.2):
                readings = {**NORMAL, name: value}
                honest = classify(readings, margins={name: margin}).verdict
                assert honest == "inconclusive" or rank(honest) >= rank(
                    implied(readings).verdict), (name, value, margin)
                assert understated(honest, readings) is None, (name, value, margin)


def test_a_safe_verdict_beside_its_own_unsafe_reading_is_understated():
    from qlacs_kernel.claims import understated
    found = understated("safe", {**NORMAL, "ch4": 2.0})
    assert found is not None and found.verdict == "unsafe" and "(unsafe)" in found.reasons[0]
    assert understated("warning", {**NORMAL, "ch4": 1.2}) is None  # a warning is a warning
    assert understated("safe", {**NORMAL, "ch4": 1.2}).verdict == "warning"
    assert understated("safe", {"ch4": None, "co": math.nan}) is None  # nothing to judge
    assert understated("inconclusive", {**NORMAL, "ch4": 2.0}) is None
