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
