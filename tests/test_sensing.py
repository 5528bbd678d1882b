"""Sensor faults, plausibility and the robot's reading of a room, without Zenoh.

The requirement under test: whatever fault a sensor has, a room's verdict is the true one (the
verdict of its ground truth) or `inconclusive`; never `safe` when the truth is not safe.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.hazards import (
    DEFAULT_PROFILE,
    INCONCLUSIVE,
    PROFILES,
    READINGS,
    SAFE,
    SAMPLES,
    assess,
    classify,
)
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.sensor_faults import MODES, SensorFault, parse_sensor_fault
from robot_agent.sensing import read_room
from sensor_sim.core import reading
from sensor_sim.corruption import FaultBox, check_rooms
from sensor_sim.truth import GroundTruth

REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 0.3
REPLY_S = 0.05  # fake time a good reply takes


class FakeSensors:
    """The simulator's truth and faults behind a `read_room` query, on a fake clock."""

    def __init__(self, truth: GroundTruth, faults: list[SensorFault], seed: int = 0) -> None:
        self.truth = truth
        self.now = 0.0
        self.box = FaultBox(np.random.default_rng(seed))
        for fault in faults:
            self.box.add(fault, self.now)
        self.calls: list[tuple[str, str]] = []

    def query(self, room: str, kind: str, timeout_s: float) -> p.SensorReading | None:
        self.calls.append((room, kind))
        fate = self.box.apply(room, kind, self.truth.sample(room, kind), self.now)
        if fate.output is None or fate.delay_s > timeout_s:
            self.now += timeout_s
            return None
        self.now += max(fate.delay_s, REPLY_S)
        return reading(room, kind, fate.output)  # as it goes on the wire (NaN as None)

    def read(self, room: str, attempts: int = 3, profile=None):
        return read_room(self.query, room, timeout_s=TIMEOUT_S, attempts=attempts,
                         profile=profile)


# ---------------------------------------------------------------------------------------------
# Fault specifications


@pytest.mark.parametrize("text, expected", [
    ("E:tg:nan", SensorFault("E", "tg", "nan", {})),
    ("*:rc:drift:rate=0.5", SensorFault("*", "rc", "drift", {"rate": 0.5})),
    ("A:tg:slow:delay=3", SensorFault("A", "tg", "slow", {"delay": 3.0})),
    ("A:*:slow", SensorFault("A", "*", "slow", {"delay": 2.0})),
    ("B:tg:spike:every=3,factor=0.5", SensorFault("B", "tg", "spike",
                                                  {"factor": 0.5, "every": 3.0})),
    ("C:rc:stuck", SensorFault("C", "rc", "stuck", {})),
    ("C:rc:stuck:value=4", SensorFault("C", "rc", "stuck", {"value": 4.0})),
    ("D:tg:dropout", SensorFault("D", "tg", "dropout", {"p": 1.0})),
    ("D:tg:flap:period=3", SensorFault("D", "tg", "flap", {"period": 3.0})),
    ("F:tg:range", SensorFault("F", "tg", "range", {})),
    ("x:1:tg:nan", SensorFault("x:1", "tg", "nan", {})),  # ":" is allowed in a room name
])
def test_parse_sensor_fault(text, expected):
    fault = parse_sensor_fault(text)
    assert fault == expected
    assert parse_sensor_fault(str(fault)) == fault
    assert SensorFault.from_params(fault.to_params()) == fault


def test_every_mode_round_trips_with_its_defaults():
    for mode in MODES:
        fault = parse_sensor_fault(f"*:*:{mode}")
        assert SensorFault.from_params(fault.to_params()) == fault
        assert set(fault.params) <= set(MODES[mode])


@pytest.mark.parametrize("text, message", [
    ("E:tg", "use ROOM:KIND:MODE"),
    ("E:xx:nan", "unknown sensor kind 'xx' (use rc, tg, *)"),
    ("E:tg:boom", "unknown mode 'boom' (use one of stuck, dropout, slow, spike, nan, range, "
                  "drift, flap, low, leak)"),
    ("E:tg:slow:delay=abc", "delay='abc' is not a number"),
    ("E:tg:slow:speed=3", "unknown parameter 'speed' for mode slow (use delay)"),
    ("E:tg:nan:x=1", "unknown parameter 'x' for mode nan (mode nan takes none)"),
    ("E:tg:dropout:p=2", "p must be a probability from 0 to 1, got 2"),
    ("E:tg:spike:every=1.5", "every must be a whole number, 1 or more, got 1.5"),
    ("E:tg:flap:period=0", "period must be a whole number, 1 or more, got 0"),
    ("E:tg:slow:delay=0", "delay must be seconds, more than 0 and at most 60, got 0"),
    ("E:tg:slow:delay=inf", "delay must be seconds"),
    ("E:tg:drift:rate=nan", "rate must be a finite number"),
    ("E:tg:slow:delay=1,delay=2", "parameter 'delay' given twice"),
    ("E:tg:slow:delay", "parameter 'delay' is not k=v"),
    ("E:tg:nan:", "parameter '' is not k=v"),
    ("bad room:tg:nan", "room 'bad room' is not a valid id"),
])
def test_parse_errors_name_the_bad_part(text, message):
    with pytest.raises(ConfigError) as err:
        parse_sensor_fault(text)
    assert message in str(err.value)
    assert str(err.value).startswith(f"sensor fault {text!r}: ")
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("params, message", [
    (["E", "tg", "nan"], "expected a table"),
    ({"room": "E", "kind": "tg"}, "'mode' must be a string, got None"),
    ({"room": "E", "kind": 3, "mode": "nan"}, "'kind' must be a string, got 3"),
    ({"room": "E", "kind": "tg", "mode": "slow", "delay": "3"}, "delay must be a number"),
    ({"room": "E", "kind": "tg", "mode": "slow", "delay": True}, "delay must be a number"),
    ({"room": "E", "kind": "tg", "mode": "slow", "params": {"delay": 3}},
     "params must be a number"),
    ({"room": "E", "kind": "tg", "mode": "slow", "wait": 3}, "unknown parameter 'wait'"),
    ({"room": "E", "kind": "tg", "mode": "melt"}, "unknown mode 'melt' (use one of"),
    ({"room": "E", "kind": "gas", "mode": "nan"}, "unknown sensor kind 'gas'"),
    ({"room": "", "kind": "tg", "mode": "nan"}, "room '' is not a valid id"),
])
def test_from_params_is_strict(params, message):
    with pytest.raises(ConfigError) as err:
        SensorFault.from_params(params)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_from_params_accepts_ints():
    fault = SensorFault.from_params({"room": "A", "kind": "tg", "mode": "flap", "period": 3})
    assert fault.params == {"period": 3.0}


def test_matches_and_unknown_rooms():
    assert parse_sensor_fault("*:tg:nan").matches("Q", "tg")
    assert not parse_sensor_fault("*:tg:nan").matches("Q", "rc")
    assert parse_sensor_fault("Q:*:nan").matches("Q", "rc")
    assert not parse_sensor_fault("Q:*:nan").matches("R", "rc")
    check_rooms([parse_sensor_fault("*:tg:nan"), parse_sensor_fault("A:rc:nan")], ["A"])
    with pytest.raises(ConfigError, match="no room 'Z' in this mine"):
        check_rooms([parse_sensor_fault("Z:rc:nan")], ["A"])


# ---------------------------------------------------------------------------------------------
# Plausibility of one reply


def _outputs(spec: str | None, seed: int = 1, queries: int = 1, room: str = "r"):
    truth = GroundTruth([room], {}, seed)
    sensors = FakeSensors(truth, [parse_sensor_fault(spec)] if spec else [])
    out = []
    for _ in range(queries):
        for kind in ("rc", "tg"):
            sensors.now += 1.0
            fate = sensors.box.apply(room, kind, truth.sample(room, kind), sensors.now)
            out.append((kind, fate))
    return truth.truth[room], out


def test_healthy_replies_are_trusted_and_their_margin_holds_the_truth():
    for seed in range(200):
        true, out = _outputs(None, seed)
        for kind, fate in out:
            for name, judged in assess(kind, fate.output.samples, fate.output.reference).items():
                assert judged.problem == "", (seed, name, judged)
                assert abs(judged.value - true[name]) <= judged.margin


@pytest.mark.parametrize("spec, words", [
    ("*:*:stuck", ["stuck", "failed its reference check"]),  # at the floor: the reference
    ("*:*:stuck:value=0", ["failed its reference check"]),
    ("*:*:stuck:value=25", ["stuck"]),
    ("*:*:spike:every=1", ["failed its reference check", "outside the plausible range",
                           "spike or unstable"]),
    ("*:*:spike", ["failed its reference check", "outside the plausible range",
                   "spike or unstable"]),
    ("*:*:nan", ["missing or not a number"]),
    ("*:*:range", ["outside the plausible range"]),
    ("*:*:drift:rate=50", ["failed its reference check", "outside the plausible range"]),
    ("*:*:drift:rate=-50", ["failed its reference check", "outside the plausible range"]),
])
def test_every_output_fault_is_caught(spec, words):
    for seed in range(20):
        _, out = _outputs(spec, seed, queries=2)
        for kind, fate in out:
            wire = p.decode(p.Encoder("s").encode(reading("r", kind, fate.output)),
                            expect=p.SensorReading).msg
            for name, judged in assess(kind, wire.samples, wire.reference).items():
                assert judged.value is None, (spec, seed, name, judged)
                assert any(w in judged.problem for w in words), judged.problem
                assert judged.problem.startswith(READINGS[name].label + ": ")


@pytest.mark.parametrize("samples, reference, words", [
    ({"ch4": [0.1, 0.11]}, {"ch4": 2.5}, "only 2 sample(s), 3 needed"),
    ({}, {"ch4": 2.5}, "no samples"),
    ({"ch4": "0.1"}, {"ch4": 2.5}, "no samples"),
    ({"ch4": [0.1, None, 0.1]}, {"ch4": 2.5}, "sample missing or not a number"),
    ({"ch4": [0.1, True, 0.1]}, {"ch4": 2.5}, "sample True is not a number"),
    ({"ch4": [0.1, math.inf, 0.1]}, {"ch4": 2.5}, "sample inf is not a number"),
    ({"ch4": [0.1, -0.2, 0.1]}, {"ch4": 2.5}, "outside the plausible range 0-100"),
    ({"ch4": [0.1, 0.1, 0.1]}, {"ch4": 2.5}, "stuck: all 3 samples read 0.1 %"),
    ({"ch4": [0.1, 0.5, 0.1]}, {"ch4": 2.5}, "spike or unstable"),
    ({"ch4": [0.1, 0.11, 0.12]}, {}, "reference reading missing or not a number"),
    ({"ch4": [0.1, 0.11, 0.12]}, {"ch4": 3.4},
     "methane CH4: failed its reference check (read 3.4 % for 2.5 %)"),
])
def test_assess_names_the_problem(samples, reference, words):
    judged = assess("tg", samples, reference)["ch4"]
    assert judged.value is None
    assert words in judged.problem


def test_a_floor_reading_is_not_stuck_but_a_sensor_stuck_at_the_floor_fails_its_reference():
    ok = assess("tg", {"co": [0.0, 0.0, 0.0]}, {"co": 100.4})["co"]
    assert ok.value == 0.0 and not ok.problem
    stuck = assess("tg", {"co": [0.0, 0.0, 0.0]}, {"co": 0.0})["co"]
    assert stuck.value is None and "failed its reference check" in stuck.problem


def test_the_margin_grows_with_the_reference_error():
    good = assess("tg", {"ch4": [1.0, 1.01, 1.02]}, {"ch4": 2.5})["ch4"]
    off = assess("tg", {"ch4": [1.0, 1.01, 1.02]}, {"ch4": 2.7})["ch4"]
    assert good.value == off.value == 1.01
    assert off.margin == pytest.approx(good.margin + 0.2)


def test_classify_with_margins_and_doubts():
    normal = {"rc_mm": 1.0, "ch4": 0.1, "o2": 20.8, "co": 3.0, "h2s": 0.5, "no2": 0.1,
              "co2": 0.05}
    near = classify({**normal, "ch4": 0.98}, margins={"ch4": 0.05})
    assert near.verdict == INCONCLUSIVE
    assert "too close to the 1 % warning level" in near.reasons[0]
    assert classify({**normal, "ch4": 0.9}, margins={"ch4": 0.05}).verdict == SAFE
    assert classify({**normal, "ch4": 1.2}, margins={"ch4": 0.05}).verdict == "warning"
    doubted = classify(normal, doubts={"co": "tg: no reply", "h2s": "tg: no reply"})
    assert doubted.verdict == INCONCLUSIVE
    assert doubted.reasons == ("tg: no reply (inconclusive)",)
    unsafe = classify({**normal, "ch4": 3.0}, doubts={"co": "tg: no reply"})
    assert unsafe.verdict == "unsafe"


# ---------------------------------------------------------------------------------------------
# A room, every fault mode, many rooms and seeds


#: Planted values far from every threshold of the default profile (more than a healthy
#: sensor's margin): with no fault their verdict must be called, not left inconclusive.
FAR = {
    "ch4": (0.5, 1.25, 3.0), "o2": (17.0, 21.5), "co": (15.0, 100.0, 400.0),
    "h2s": (5.0, 15.0, 40.0), "no2": (0.5, 3.0, 10.0), "co2": (0.2, 1.0),
    "rc_mm": (2.0, 15.0, 50.0),
}


def _planted_rooms(near=(-5, -2, -1, 0, 1, 2, 5)) -> dict[str, dict[str, float]]:
    """Rooms with one reading planted far from the thresholds of the default profile, or near
    one (at it, and a few instrument accuracies either side)."""
    rooms: dict[str, dict[str, float]] = {"clean": {}}
    for name, values in FAR.items():
        rooms.update({f"far-{name}={v:g}": {name: v} for v in values})
    for name, limit in PROFILES[DEFAULT_PROFILE].limits.items():
        acc = READINGS[name].accuracy
        for threshold in (t for t in (limit.warning, limit.unsafe) if t is not None):
            for k in near:
                rooms[f"near-{name}@{threshold:g}{k:+d}"] = {name: threshold + k * acc}
    return rooms


FAULTS = [
    "stuck", "stuck:value=0", "stuck:value=2.5", "stuck:value=20",
    "dropout", "dropout:p=0.5",
    "slow:delay=0.2", "slow:delay=3",
    "spike", "spike:every=1", "spike:every=1,factor=1.05", "spike:every=1,factor=0.97",
    "spike:every=3,factor=0.1", "spike:every=5",
    "nan", "range",
    "drift:rate=0.001", "drift:rate=-0.001", "drift:rate=0.02", "drift:rate=-0.02",
    "drift:rate=1", "drift:rate=-1",
    "flap", "flap:period=1", "flap:period=5",
]


def _check(true: dict[str, float], got, context) -> None:
    expected = classify(true).verdict
    assert got.verdict.verdict in (expected, INCONCLUSIVE), (context, true, got)
    if got.verdict.verdict == INCONCLUSIVE:
        assert got.verdict.reasons, context


@pytest.mark.parametrize("kind", ["tg", "rc", "*"])
@pytest.mark.parametrize("mode", FAULTS)
def test_every_fault_gives_the_true_verdict_or_inconclusive(mode, kind):
    planted = _planted_rooms()
    for seed in range(2):
        truth = GroundTruth(list(planted), planted, seed)
        sensors = FakeSensors(truth, [parse_sensor_fault(f"*:{kind}:{mode}")], seed)
        for room in planted:
            got = sensors.read(room)
            _check(truth.truth[room], got, (mode, kind, seed, room))
            assert all(1 <= n <= 3 for n in got.attempts.values())


def test_no_fault_default_truth_is_safe_and_far_values_are_called():
    planted = _planted_rooms()
    for seed in range(5):
        truth = GroundTruth(list(planted) + [f"r{i}" for i in range(40)], planted, seed)
        sensors = FakeSensors(truth, [])
        for room in truth.truth:
            got = sensors.read(room)
            _check(truth.truth[room], got, (seed, room))
            if not room.startswith("near-"):
                assert got.verdict.verdict == classify(truth.truth[room]).verdict, (room, got)
            assert got.attempts == {"rc": 1, "tg": 1} and not got.problems


def test_other_profiles_are_honoured():
    truth = GroundTruth(["a", "b"], {"a": {"ch4": 1.6}, "b": {"ch4": 0.5}}, 1)
    sensors = FakeSensors(truth, [])
    assert sensors.read("a", profile=PROFILES["nsw"]).verdict.verdict == "warning"
    assert sensors.read("a", profile=PROFILES["queensland"]).verdict.verdict == SAFE
    assert sensors.read("a", profile=PROFILES["us-mnm-gassy"]).verdict.verdict == "unsafe"
    # At a threshold the instrument cannot tell which side the truth is on.
    assert sensors.read("b", profile=PROFILES["us-mnm-gassy"]).verdict.verdict == INCONCLUSIVE


def test_the_planted_example_mine():
    mine = load_mine(str(REPO / "docs/examples/2ee-methane-in-E.json"))
    truth = GroundTruth(list(mine.rooms), mine.truth, 1)
    sensors = FakeSensors(truth, [])
    for room in mine.rooms:
        got = sensors.read(room)
        assert got.verdict.verdict == ("unsafe" if room == "E" else SAFE), (room, got)
    # A dead roof sensor does not hide the methane: E is still unsafe, A inconclusive.
    sensors = FakeSensors(truth, [parse_sensor_fault("*:rc:dropout")])
    assert sensors.read("E").verdict.verdict == "unsafe"
    assert sensors.read("A").verdict.verdict == INCONCLUSIVE


def test_retries_are_bounded_and_explained():
    truth = GroundTruth(["A"], {}, 1)
    sensors = FakeSensors(truth, [parse_sensor_fault("A:tg:dropout")])
    got = sensors.read("A", attempts=4)
    assert got.verdict.verdict == INCONCLUSIVE
    assert got.attempts == {"rc": 1, "tg": 4}
    assert sensors.calls.count(("A", "tg")) == 4
    assert got.problems == ["tg: no reply after 4 attempts"]
    assert got.verdict.reasons == ("tg: no reply after 4 attempts (inconclusive)",)
    assert got.values["ch4"] is None and got.values["rc_mm"] is not None
    with pytest.raises(ValueError):
        sensors.read("A", attempts=0)


def test_a_fault_that_comes_and_goes_is_retried_through():
    truth = GroundTruth(["A"], {}, 1)
    sensors = FakeSensors(truth, [parse_sensor_fault("A:tg:flap:period=2")])
    got = sensors.read("A")
    assert got.verdict.verdict == SAFE
    assert got.attempts == {"rc": 1, "tg": 3}


def test_problems_say_what_failed():
    truth = GroundTruth(["A"], {}, 1)
    sensors = FakeSensors(truth, [parse_sensor_fault("A:tg:stuck:value=3.4")])
    got = sensors.read("A")
    assert "methane CH4: stuck: all 3 samples read 3.4 %" in got.problems
    assert all(f"{problem} (inconclusive)" in got.verdict.reasons for problem in got.problems)
    sensors = FakeSensors(truth, [parse_sensor_fault("A:tg:drift:rate=0.9")])
    sensors.now = 1.0  # a second after the fault began
    got = sensors.read("A")
    assert any("failed its reference check" in x for x in got.problems), got.problems


def test_a_reply_for_another_sensor_is_not_used():
    truth = GroundTruth(["A", "B"], {"B": {"ch4": 3.0}}, 1)
    sensors = FakeSensors(truth, [])

    def crossed(room, kind, timeout_s):
        return sensors.query("B", kind, timeout_s)

    got = read_room(crossed, "A", timeout_s=TIMEOUT_S, attempts=2)
    assert got.verdict.verdict == INCONCLUSIVE
    assert got.attempts == {"rc": 2, "tg": 2}


def test_a_faulty_reply_survives_the_codec():
    truth = GroundTruth(["A"], {}, 1)
    for mode in ("nan", "range", "spike:factor=1e308,every=1"):
        box = FaultBox(np.random.default_rng(0))
        box.add(parse_sensor_fault(f"A:*:{mode}"))
        msg = reading("A", "tg", box.apply("A", "tg", truth.sample("A", "tg")).output)
        wire = p.decode(p.Encoder("sensors").encode(msg), expect=p.SensorReading).msg
        assert wire == msg
        assert all(j.value is None for j in assess("tg", wire.samples, wire.reference).values())


def test_samples_are_what_the_reply_carries():
    truth = GroundTruth(["A"], {}, 1)
    out = truth.sample("A", "tg")
    msg = reading("A", "tg", out)
    assert all(len(xs) == SAMPLES for xs in msg.samples.values())
    assert set(msg.reference) == set(msg.samples) == set(msg.values)
    nan = FaultBox(np.random.default_rng(0)).apply  # no faults: unchanged
    assert nan("A", "tg", out).output == out
    box = FaultBox(np.random.default_rng(0))
    box.add(parse_sensor_fault("A:tg:nan"))
    msg = reading("A", "tg", box.apply("A", "tg", out).output)
    assert msg.values["ch4"] is None and msg.samples["ch4"] == [None] * SAMPLES


def test_stuck_drift_and_spike_act_on_the_element_over_time():
    truth = GroundTruth(["A"], {}, 1)
    box = FaultBox(np.random.default_rng(0))
    box.add(parse_sensor_fault("A:rc:stuck"))
    first = box.apply("A", "rc", truth.sample("A", "rc")).output
    again = box.apply("A", "rc", truth.sample("A", "rc")).output
    stuck = first.samples["rc_mm"][0]
    assert first.samples["rc_mm"] == again.samples["rc_mm"] == [stuck] * SAMPLES
    assert first.reference["rc_mm"] == stuck
    box = FaultBox(np.random.default_rng(0))
    box.add(parse_sensor_fault("A:rc:drift:rate=0.5"), now=1.0)
    healthy = truth.sample("A", "rc")
    drifted = box.apply("A", "rc", healthy, now=5.0).output
    assert drifted.reference["rc_mm"] == pytest.approx(healthy.reference["rc_mm"] + 2.0)
    box = FaultBox(np.random.default_rng(0))
    box.add(parse_sensor_fault("A:rc:spike:every=2,factor=10"))
    healthy = truth.sample("A", "rc")
    spiked = box.apply("A", "rc", healthy).output
    assert spiked.samples["rc_mm"][1] == pytest.approx(10 * healthy.samples["rc_mm"][1])
    assert spiked.samples["rc_mm"][0] == healthy.samples["rc_mm"][0]
    assert spiked.reference["rc_mm"] == pytest.approx(10 * healthy.reference["rc_mm"])


def test_dropout_probability_and_clear():
    truth = GroundTruth(["A"], {}, 1)
    box = FaultBox(np.random.default_rng(7))
    box.add(parse_sensor_fault("A:tg:dropout:p=0.5"))
    fates = [box.apply("A", "tg", truth.sample("A", "tg")).output for _ in range(400)]
    silent = sum(f is None for f in fates)
    assert 150 < silent < 250
    box.clear()
    assert box.faults == []
    assert box.apply("A", "tg", truth.sample("A", "tg")).output is not None


def test_faults_combine():
    truth = GroundTruth(["A"], {}, 1)
    sensors = FakeSensors(truth, [parse_sensor_fault(t) for t in
                                  ("A:tg:slow:delay=0.1", "*:*:drift:rate=0.0001")])
    got = sensors.read("A")
    assert got.verdict.verdict == SAFE
    for a, b in itertools.pairwise(["stuck", "nan", "range"]):
        sensors = FakeSensors(truth, [parse_sensor_fault(f"A:tg:{a}"),
                                      parse_sensor_fault(f"A:tg:{b}")])
        assert sensors.read("A").verdict.verdict == INCONCLUSIVE
