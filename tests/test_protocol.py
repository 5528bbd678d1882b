"""Every message round-trips; anything malformed is rejected with a ProtocolError of a kind."""

from __future__ import annotations

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError

SAMPLES = [
    p.RobotState(robot="R1", pid=12, entrance="F", status="moving", epoch=1, room="F", step=1,
                 cost=0.0, inspected=["F"], ignored=[], q={"F": {"inspect": 50.0}}),
    p.RoomInspected(robot="R1", room="E", epoch=1, step=2, cost=1.5, verdict="unsafe",
                    reasons=["methane CH4 2 % >= 1.5 % (unsafe)"], readings={"ch4": 2.0,
                                                                            "o2": None}, q=50.0),
    p.RoomIgnored(robot="R2", room="C", epoch=1, step=3, cost=4, q=100.0),
    p.RobotShutdown(robot="R2", pid=3, entrance="C", exit="F", path=["C", "G", "F", "H"],
                    inspected=["C", "G"], ignored=["F"], cost=5.0, q_values={}, rss_bytes=1,
                    learning_bytes=10),
    p.Plan(epoch=1, planner="minmax", seed=1, mine="m", outside="H", rooms=["A"],
           routes={"R1": [["A", 0], ["H", 1.0]]}, makespan=1, lower_bound=1,
           planning_time_s=0.1),
    p.Ack(robot="R1", rooms=["A"], final=True, disputed={"E": ["R2", "R3"]}),
    p.ReplanCommit(robot="R1", base_epoch=1, dead=["R2"], step=1, room="F", cost=1.0,
                   inspected=["E"], detected={"R2": 1.0}, recheck=["E"],
                   disputed={"E": ["R2", "R3"]}),
    p.SensorReading(room="A", kind="tg", values={"ch4": 0.1, "co": None}),
    p.Abort(reason="x"),
    p.Snapshot(mission="m", phase="running", state={"robots": [], "rooms": {}}),
    p.Report(report={"schema": "qlacs.report/1"}),
    p.RoomInspected(robot="R3", room="A", epoch=2, step=1, cost=2.0, verdict="safe", reasons=[],
                    readings={"ch4": 0.1}, q=50.0, inspected_at=1_800_000_012.5),
    p.RelayDropped(robot="R2", room="G", left=1, at=1_800_000_003.25, t=3.25),
]


def test_an_optional_field_added_later_is_left_out_while_none():
    """`inspected_at` (sent under visibility only) is not in the body while None, so a
    result under --comms full has the bytes it always had (the simulator's hashes)."""
    msg = SAMPLES[1]
    assert msg.inspected_at is None
    body = msgpack.unpackb(p.Encoder("R1").encode(msg))["b"]
    assert "inspected_at" not in body and "t" in body  # only the marked field is left out
    stamped = msgpack.unpackb(p.Encoder("R3").encode(SAMPLES[-2]))["b"]
    assert stamped["inspected_at"] == 1_800_000_012.5


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: m.TAG)
def test_round_trip(msg):
    enc = p.Encoder(getattr(msg, "robot", "coordinator"))
    env = p.decode(enc.encode(msg))
    assert env.msg == msg
    assert env.seq == 1


def _env(**over):
    env = {"v": p.VERSION, "i": 0, "t": "ack", "from": "coordinator", "seq": 1, "ts": 1.0,
           "b": {"robot": "R1", "rooms": [], "final": False}}
    env.update(over)
    return msgpack.packb(env)


@pytest.mark.parametrize("payload, kind", [
    (b"\xc1\xff garbage", "malformed"),
    (b"", "malformed"),
    (msgpack.packb([1, 2, 3]), "malformed"),
    (_env(v=1), "version"),
    (_env(t="robot.teleport"), "type"),
    (_env(b={"robot": "R1", "rooms": "A", "final": False}), "shape"),
    (_env(b={"robot": "R1", "rooms": []}), "shape"),
    (_env(b={"robot": "R1", "rooms": [], "final": False, "extra": 1}), "shape"),
    (_env(b={"robot": "R1", "rooms": [], "final": 1}), "shape"),
    (_env(seq="1"), "shape"),
    (msgpack.packb({"v": p.VERSION, "i": 0, "t": "ack", "from": "c", "seq": 1, "ts": 1.0,
                    "b": {"robot": "R1", "rooms": ["x" * (1 << 20)], "final": False}}),
     "oversized"),
])
def test_rejections(payload, kind):
    with pytest.raises(ProtocolError) as err:
        p.decode(payload)
    assert err.value.kind == kind


def _state(**over):
    body = {"robot": "R1", "pid": 1, "entrance": "F", "status": "moving", "epoch": 1,
            "room": "F", "step": 1, "cost": 0.0, "inspected": ["F"], "ignored": [],
            "q": {"F": {"inspect": 50.0}}}
    body.update(over)
    return msgpack.packb({"v": p.VERSION, "i": 0, "t": "robot.state", "from": "R1", "seq": 1,
                          "ts": 1.0, "b": body})


@pytest.mark.parametrize("over", [
    {"q": {"F": {"inspect": "50"}}},  # an inner value of the wrong type
    {"q": {"F": [50.0]}},  # an inner map that is a list
    {"q": {1: {"inspect": 50.0}}},  # a key that is not a string
    {"q": {"F": {1: 50.0}}},  # an inner key that is not a string
    {"q": {"F": {"inspect": True}}},  # a bool is not a number
    {"q": {"F": "ab"}},  # an inner map that is a string (whose items are strings)
    {"q": {"F": None}},
    {"q": {"F": {"inspect": 50.0}, "G": {"ignore": [1.0]}}},  # one bad value of many
    {"ignored": ["F", True]},
    {"inspected": ["F", 2]},  # one bad item in a list
    {"step": True},  # a bool is not an int
    {"step": 1.5},  # nor is a float
    {"entrance": 3},  # str | None
    {"cost": None},
])
def test_nested_shapes_are_checked(over):
    assert p.decode(_state()).msg.q == {"F": {"inspect": 50.0}}
    with pytest.raises(ProtocolError) as err:
        p.decode(_state(**over))
    assert err.value.kind in ("shape", "malformed")


def test_optional_fields_accept_none_and_ints_pass_as_floats():
    msg = p.decode(_state(entrance=None, room=None, cost=3)).msg
    assert msg.entrance is None and msg.room is None and msg.cost == 3


def test_sender_must_match_key():
    payload = p.Encoder("R1").encode(SAMPLES[2].__class__(
        robot="R1", room="C", epoch=1, step=3, cost=4, q=100.0))
    assert p.decode(payload, sender="R1").msg.robot == "R1"
    with pytest.raises(ProtocolError) as err:
        p.decode(payload, sender="R2")
    assert err.value.kind == "sender"
    # A body that claims another robot than its envelope is refused too.
    forged = p.Encoder("R2").encode(SAMPLES[2])  # body says R2, sent as R2 on R1's key
    with pytest.raises(ProtocolError):
        p.decode(forged, sender="R1")


def test_unexpected_type_on_a_key():
    with pytest.raises(ProtocolError) as err:
        p.decode(p.Encoder("c").encode(p.Abort(reason="x")), expect=p.Plan)
    assert err.value.kind == "type"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_decoder_never_crashes_on_bytes(data):
    try:
        p.decode(data)
    except ProtocolError:
        pass


json_values = st.recursive(st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1)
                           | st.floats() | st.text(),
                           lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(), c,
                                                                               max_size=4),
                           max_leaves=20)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([m.TAG for m in SAMPLES]), st.dictionaries(st.text(max_size=12),
                                                                 json_values, max_size=8))
def test_decoder_never_crashes_on_bodies(tag, body):
    raw = msgpack.packb({"v": p.VERSION, "i": 0, "t": tag, "from": "x", "seq": 1, "ts": 0.0,
                         "b": body})
    try:
        p.decode(raw)
    except ProtocolError:
        pass
