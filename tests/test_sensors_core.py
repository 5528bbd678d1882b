"""The sensors' sans-IO core driven by hand: queries (`Asked`) and fault commands (`Received`)
in, replies, declines, log lines and the end out, on a time given with each event."""

from __future__ import annotations

import logging
import random
import statistics

import pytest

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.hazards import READINGS, assess
from qlacs_kernel.keys import SENSOR_KINDS, Keys
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.sensor_faults import parse_sensor_fault
from sensor_sim.core import SensorsCore, reading
from sensor_sim.truth import GroundTruth

MISSION = "m1"
KEYS = Keys(MISSION)
MINE = load_mine("2ee")
_qids = iter(range(1, 1_000_000))


#: One encoder for every fault a test sends: a receiver drops a sequence number it has heard.
OPERATOR = p.Encoder("test")

def make(*faults: str, seed: int = 1, sim_clock: bool = False, now: float = 0.0,
         **kw) -> SensorsCore:
    core = SensorsCore(MISSION, MINE, seed=seed, faults=[parse_sensor_fault(f) for f in faults],
                       sim_clock=sim_clock, **kw)
    core.start(now)
    return core


def ask(core: SensorsCore, room: str, kind: str, now: float = 0.0, key: str | None = None,
        **params: str) -> tuple[int, list]:
    qid = next(_qids)
    return qid, core.handle(fx.Asked(qid, key or KEYS.sensor(room, kind), params), now)


def answered(actions: list, qid: int) -> p.SensorReading:
    """The reading answered to `qid` (the only action there)."""
    assert len(actions) == 1, actions
    a = actions[0]
    assert isinstance(a, fx.Answer) and a.qid == qid, a
    return p.decode(a.payload, expect=p.SensorReading).msg


def read(core: SensorsCore, room: str, kind: str, now: float = 0.0,
         **params: str) -> dict[str, float | None]:
    """The reference readings of one query answered at once."""
    qid, actions = ask(core, room, kind, now, **params)
    return answered(actions, qid).reference


def command(core: SensorsCore, action: str, params: dict, now: float = 0.0,
            target: str = "sensors") -> list:
    payload = OPERATOR.encode(p.Fault(action=action, target=target, params=params))
    return core.handle(fx.Received(KEYS.fault("sensors"), payload), now)


def logs(actions: list, level: int = logging.WARNING) -> list[str]:
    return [a.text for a in actions if isinstance(a, fx.Log) and a.level == level]


def test_start_offers_the_sensor_keys_takes_fault_commands_and_says_it_is_alive():
    core = SensorsCore(MISSION, MINE, faults=[parse_sensor_fault("A:tg:nan")])
    actions = core.start(5.0)
    assert actions[:4] == [fx.Offer(KEYS.sensors_all), fx.Subscribe(KEYS.fault("sensors")),
                           fx.Subscribe(KEYS.report), fx.Declare(KEYS.alive("sensors", "main"))]
    assert logs(actions, logging.INFO) == [
        f"sensors for 7 rooms of {MINE.name} ready (mission m1); fault A:tg:nan"]
    assert core.wake_at is None


def test_the_sensors_end_when_the_missions_report_is_published():
    """As the coordinator ends with the mission: a report on the report key (from the
    coordinator) stops the sensors; anything else there is rejected and they go on."""
    core = make()
    core.start(0.0)
    fake = p.Encoder("R1").encode(p.Report(report={"mission": "m1"}))
    assert not any(isinstance(a, fx.Exit) for a in core.handle(
        fx.Received(KEYS.report, fake), 1.0))
    report = p.Encoder("coordinator").encode(p.Report(report={"mission": "m1"}))
    actions = core.handle(fx.Received(KEYS.report, report), 2.0)
    assert fx.Exit(0) in actions
    assert "the mission's report is published: stopping" in logs(actions, logging.INFO)


def test_a_known_sensor_gets_the_seeded_reading():
    core = make(seed=3)
    truth = GroundTruth(list(MINE.rooms), MINE.truth, 3)
    for room in ("A", "G"):
        for kind in SENSOR_KINDS:
            qid, actions = ask(core, room, kind)
            assert actions[0].key == KEYS.sensor(room, kind)
            assert answered(actions, qid) == reading(room, kind, truth.sample(room, kind))
    assert core.served == 4


def test_envelopes_are_stamped_with_the_core_s_time():
    core = make(wall_offset=1000.0)
    qid, actions = ask(core, "A", "tg", now=2.5)
    assert p.decode(actions[0].payload).ts == 1002.5


def test_an_unknown_key_gets_an_error_reply():
    core = make()
    qid, actions = ask(core, "Z", "tg")
    assert actions == [fx.Decline(qid, "no sensor 'tg' in room 'Z'")]
    qid, actions = ask(core, "A", "xx")
    assert actions == [fx.Decline(qid, "no sensor 'xx' in room 'A'")]
    key = f"qlacs/{MISSION}/robot/A/tg"
    qid, actions = ask(core, "", "", key=key)
    assert actions == [fx.Decline(qid, f"not a sensor key: {key}")]
    assert core.served == 0


def test_dropout_declines_with_no_reply():
    core = make("A:tg:dropout:p=1")
    qid, actions = ask(core, "A", "tg")
    assert actions == [fx.Decline(qid)]  # no error: the querier's get ends with nothing
    qid, actions = ask(core, "A", "rc")  # another sensor is not touched
    answered(actions, qid)
    assert core.served == 1


def test_a_slow_reply_is_answered_only_once_its_delay_has_passed():
    core = make("A:tg:slow:delay=2")
    qid, actions = ask(core, "A", "tg", now=10.0)
    assert actions == [] and core.wake_at == 12.0
    other, actions = ask(core, "B", "tg", now=10.5)  # the others are answered meanwhile
    answered(actions, other)
    assert core.wake_at == 12.0
    assert core.handle(fx.Wake(), 11.99) == [] and core.wake_at == 12.0
    late = core.handle(fx.Wake(), 12.0)
    assert answered(late, qid).room == "A"
    assert core.wake_at is None and core.served == 2
    assert core.handle(fx.Wake(), 20.0) == []


def test_late_replies_go_out_in_the_order_they_are_due_on_any_event():
    core = make("A:tg:slow:delay=3", "B:tg:slow:delay=1")
    first, _ = ask(core, "A", "tg", now=0.0)
    second, _ = ask(core, "B", "tg", now=0.5)
    assert core.wake_at == 1.5
    actions = command(core, "clear", {}, now=4.0)  # any event lets due replies out
    assert [a.qid for a in actions if isinstance(a, fx.Answer)] == [second, first]
    assert logs(actions) == ["sensor faults cleared"]


def test_a_fault_command_installs_a_fault_and_clear_removes_it():
    core = make()
    qid, actions = ask(core, "C", "tg")
    assert answered(actions, qid).values["ch4"] is not None
    actions = command(core, "sensor", parse_sensor_fault("C:tg:nan").to_params())
    assert logs(actions) == ["sensor fault installed: C:tg:nan"]
    assert [str(f) for f in core.faults.faults] == ["C:tg:nan"]
    qid, actions = ask(core, "C", "tg")
    assert answered(actions, qid).values["ch4"] is None
    command(core, "clear", {})
    qid, actions = ask(core, "C", "tg")
    assert answered(actions, qid).values["ch4"] is not None


def test_bad_fault_commands_are_rejected_counted_and_logged_once_per_kind():
    core = make()
    bad = [
        core.handle(fx.Received(KEYS.fault("sensors"), b"\x93not a fault"), 0.0),
        command(core, "sensor", {"room": "A", "kind": "tg", "mode": "melt"}),
        command(core, "sensor", {"room": "Z", "kind": "tg", "mode": "nan"}),
        command(core, "drop", {"p": 1.0}),
        command(core, "clear", {}, target="R1"),
    ]
    assert all(not any(isinstance(a, (fx.Crash, fx.Exit)) for a in acts) for acts in bad)
    assert core.faults.faults == []
    warned = [text for acts in bad for text in logs(acts)]
    assert len(warned) == len(core.rejected) >= 2
    assert all(t.startswith(f"sensors rejected a message on {KEYS.fault('sensors')}: ")
               for t in warned)
    assert sum(core.rejected.values()) == 5 and core.rejected["fault"] == 4


def test_a_kill_fault_crashes_the_process():
    core = make()
    assert command(core, "kill", {}) == [fx.Crash()]


def test_interrupt_declines_what_is_late_and_says_what_was_done():
    core = make("A:tg:slow:delay=5", refused=lambda: {"access-denied put": 2})
    ask(core, "B", "rc")
    late, _ = ask(core, "A", "tg")
    core.handle(fx.Received(KEYS.fault("sensors"), b"junk"), 0.0)
    actions = core.handle(fx.Interrupt(), 1.0)
    assert actions[0] == fx.Decline(late)
    assert logs(actions, logging.INFO) == [
        "sensors stopped after 1 readings; rejected messages: "
        f"{ {**core.rejected, 'access-denied put': 2} }"]
    assert actions[-1] == fx.Exit(0)
    assert core.wake_at is None
    quiet = make().handle(fx.Interrupt(), 0.0)
    assert logs(quiet, logging.INFO) == ["sensors stopped after 0 readings; rejected messages: "
                                         "none"]


def test_a_fault_naming_a_room_the_mine_lacks_is_refused_at_once():
    with pytest.raises(ConfigError):
        SensorsCore(MISSION, MINE, faults=[parse_sensor_fault("Z:tg:nan")])


def test_drift_follows_the_core_s_time_or_the_simulated_one():
    plain = make()
    healthy = [read(plain, "A", "rc")["rc_mm"] for _ in range(2)]
    wall = make("A:rc:drift:rate=0.5", now=100.0)
    assert read(wall, "A", "rc", now=104.0, t="1")["rc_mm"] == pytest.approx(healthy[0] + 2.0)
    sim = make("A:rc:drift:rate=0.5", sim_clock=True, now=100.0)
    assert read(sim, "A", "rc", now=104.0, t="6")["rc_mm"] == pytest.approx(healthy[0] + 3.0)
    # A `t` that is not a time keeps the last one seen.
    assert read(sim, "A", "rc", now=200.0, t="soon")["rc_mm"] == pytest.approx(healthy[1] + 3.0)


def _replies(order: list[tuple[str, str]], seed: int) -> dict:
    """Every reply of one core, per sensor, in the order that sensor was asked."""
    core = make("*:tg:dropout:p=0.5", "B:rc:spike:every=2,factor=10", "*:rc:drift:rate=0.1",
                seed=seed, sim_clock=True)
    out: dict[tuple[str, str], list] = {}
    for i, (room, kind) in enumerate(order):
        qid, actions = ask(core, room, kind, now=float(i), t="7.5")
        out.setdefault((room, kind), []).append(
            None if actions == [fx.Decline(qid)] else answered(actions, qid))
    return out


def test_the_same_seed_gives_the_same_replies_whatever_order_the_queries_come_in():
    order = [(room, kind) for room in MINE.rooms for kind in SENSOR_KINDS for _ in range(4)]
    shuffled = order[:]
    random.Random(5).shuffle(shuffled)
    assert shuffled != order
    first = _replies(order, seed=9)
    assert _replies(shuffled, seed=9) == first
    assert any(r is None for rs in first.values() for r in rs)  # the dropout did drop some
    assert any(r is not None for rs in first.values() for r in rs)
    assert _replies(order, seed=10) != first


# ---------------------------------------------------------------------------------------------
# A robot's own sensor (issue 14 section 2)

def test_a_robot_s_own_sensor_fault_follows_that_robot_from_room_to_room():
    core = make("robot-sensor:R2:tg:nan")
    for room in ("A", "E", "G"):
        assert all(x is None for x in read(core, room, "tg", robot="R2").values())
        assert all(x is not None for x in read(core, room, "tg", robot="R1").values())
        assert all(x is not None for x in read(core, room, "rc", robot="R2").values())
    # A query that does not say who asks meets no robot's fault.
    assert all(x is not None for x in read(core, "A", "tg").values())


def test_low_reads_a_factor_of_the_truth_passes_plausibility_and_fails_only_the_bump_test():
    healthy, low = make(seed=4), make("robot-sensor:R1:tg:low:factor=0.1", seed=4)
    qid, actions = ask(healthy, "E", "tg", robot="R1")
    good = answered(actions, qid)
    qid, actions = ask(low, "E", "tg", robot="R1")
    bad = answered(actions, qid)
    for name, xs in good.samples.items():
        assert bad.samples[name] == pytest.approx([0.1 * x for x in xs])
        assert bad.reference[name] == pytest.approx(0.1 * good.reference[name])
    problems = {n: a.problem for n, a in assess("tg", bad.samples, bad.reference).items()}
    assert all("failed its reference check" in why for why in problems.values()), problems
    # Near 1 it passes the bump test too: the margin must then cover the error.
    near = make("robot-sensor:R1:tg:low:factor=0.99", seed=4)
    qid, actions = ask(near, "E", "tg", robot="R1")
    close = answered(actions, qid)
    for name, judged in assess("tg", close.samples, close.reference).items():
        healthy_median = statistics.median(good.samples[name])  # within accuracy of the truth
        assert not judged.problem, name
        assert abs(judged.value - healthy_median) <= judged.margin + READINGS[name].accuracy


def test_a_robot_sensor_fault_comes_over_the_bus_and_reads_back_in_its_text_form():
    core = make()
    fault = parse_sensor_fault("robot-sensor:R3:*:low:factor=0.25")
    assert str(fault) == "robot-sensor:R3:*:low:factor=0.25"
    assert fault.to_params() == {"robot": "R3", "kind": "*", "mode": "low", "factor": 0.25}
    command(core, "sensor", fault.to_params())
    assert core.faults.faults == [fault]
    ref = read(core, "B", "rc", robot="R3")
    assert ref["rc_mm"] == pytest.approx(0.25 * read(make(), "B", "rc", robot="R3")["rc_mm"])


@pytest.mark.parametrize("text, message", [
    ("robot-sensor:R2:tg:low:factor=1", "factor must be more than 0 and below 1"),
    ("robot-sensor:R2:tg:low:factor=0", "factor must be more than 0 and below 1"),
    ("robot-sensor:R2:xx:nan", "unknown sensor kind 'xx'"),
    ("robot-sensor:*:tg:nan", "robot '*' is not a valid id"),
    ("robot-sensor:R2:tg:low:rate=2", "unknown parameter 'rate' for mode low"),
])
def test_bad_robot_sensor_faults_name_the_problem(text, message):
    with pytest.raises(ConfigError, match=message.replace("*", r"\*")):
        parse_sensor_fault(text)
