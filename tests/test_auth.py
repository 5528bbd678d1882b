"""End-to-end authentication (`qlacs_kernel.auth`): what is signed, what is refused and why, the
replay window, both backends (the simulator's keyed hash, the certificates' ECDSA), and the
coordinator's core refusing forged bytes, relayed ones included."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import msgpack
import pytest

from coordinator.core import CoordinatorCore, CoordinatorSettings
from deploy import certs
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth, AuthError, HashKeyring, parse_refusal, refusal_lines
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.io.bus import BusSettings
from qlacs_kernel.io.security import Identity
from qlacs_kernel.io.signing import process_auth
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine_io import load_mine

K = Keys("m1")
RING = HashKeyring(7)
RESULT = p.RoomInspected(robot="R1", room="E", epoch=1, step=2, cost=1.5, verdict="unsafe",
                         reasons=["methane"], readings={"ch4": 2.0}, q=50.0)


def auth(name: str, mission: str = "m1", incarnation: int = 1, ring=RING) -> Auth:
    return Auth(mission, ring.signer(name), ring, incarnation=incarnation)


def refused(receiver: Auth, key: str, payload: bytes, **kw) -> AuthError:
    with pytest.raises(AuthError) as err:
        receiver.open(key, payload, **kw)
    return err.value


def test_a_signed_envelope_is_accepted_once_and_names_its_incarnation():
    raw = auth("R1", incarnation=5).encoder("R1").encode(RESULT, 0.0, K.robot_event("R1"))
    coordinator = auth("coordinator")
    env = coordinator.open(K.robot_event("R1"), raw, sender="R1")
    assert env.msg == RESULT and env.incarnation == 5 and env.signature
    assert coordinator.open(K.robot_event("R1"), raw, sender="R1") is None  # the duplicate
    assert coordinator.duplicates == 1


def test_a_tampered_body_is_refused_as_a_bad_signature():
    raw = auth("R1").encoder("R1").encode(RESULT, 0.0, K.robot_event("R1"))
    with pytest.raises(msgpack.ExtraData) as signed:  # the signature follows the envelope
        msgpack.unpackb(raw, raw=False)
    env, signature = signed.value.unpacked, signed.value.extra
    env["b"]["verdict"] = "safe"
    forged = msgpack.packb(env, use_bin_type=True) + signature
    err = refused(auth("coordinator"), K.robot_event("R1"), forged)
    assert err.kind == "refused R1: bad-signature"


def test_another_robots_key_cannot_sign_as_r1():
    stolen = auth("R2")  # R2's identity, claiming R1
    raw = stolen.encoder("R1").encode(RESULT, 0.0, K.robot_event("R1"))
    assert refused(auth("coordinator"), K.robot_event("R1"), raw).reason == "bad-signature"


def test_bytes_of_another_mission_or_key_are_refused():
    raw = auth("R1", mission="other").encoder("R1").encode(RESULT, 0.0,
                                                            "qlacs/other/robot/R1/event")
    assert refused(auth("coordinator"), K.robot_event("R1"), raw).reason == "bad-signature"
    mine = auth("R1").encoder("R1").encode(RESULT, 0.0, K.robot_state("R1"))
    assert refused(auth("coordinator"), K.robot_event("R1"), mine).reason == "bad-signature"


def test_the_window_takes_reordered_numbers_and_refuses_old_ones():
    enc = auth("R1").encoder("R1")
    sent = [enc.encode(RESULT, 0.0, K.robot_event("R1")) for _ in range(1100)]
    rx = auth("coordinator")
    assert rx.open(K.robot_event("R1"), sent[5]) is not None
    assert rx.open(K.robot_event("R1"), sent[2]) is not None  # late, inside the window
    assert rx.open(K.robot_event("R1"), sent[1099]) is not None
    assert refused(rx, K.robot_event("R1"), sent[3]).reason == "replayed"  # 1096 behind
    assert rx.open(K.robot_event("R1"), sent[200]) is not None  # 899 behind: still in


def test_a_restarted_process_is_heard_and_a_forgotten_incarnation_refused():
    rx = auth("R1")
    ack = p.Ack(robot="R1", rooms=[], final=False)
    lives = [auth("coordinator", incarnation=i).encoder("coordinator") for i in range(1, 7)]
    first = lives[0].encode(ack, 0.0, K.ack("R1"))
    late = lives[0].encode(ack, 0.0, K.ack("R1"))  # still on its way when the process restarts
    assert rx.open(K.ack("R1"), first) is not None
    assert rx.open(K.ack("R1"), lives[1].encode(ack, 0.0, K.ack("R1"))) is not None
    assert rx.open(K.ack("R1"), late) is not None  # a late message of its previous life
    assert rx.open(K.ack("R1"), first) is None  # a replay of it: the window's duplicate
    for life in lives[2:]:  # four more restarts: the first life is forgotten
        assert rx.open(K.ack("R1"), life.encode(ack, 0.0, K.ack("R1"))) is not None
    assert refused(rx, K.ack("R1"), late).reason == "old-incarnation"


def test_a_stolen_key_under_a_new_incarnation_does_not_silence_its_owner():
    owner = auth("R2", incarnation=10).encoder("R2")
    thief = auth("R2", incarnation=99).encoder("R2")  # the same key, started later
    rx = auth("coordinator")
    state = K.robot_state("R2")
    assert rx.open(state, owner.encode(RESULT, 0.0, state)) is not None
    assert rx.open(state, thief.encode(RESULT, 0.0, state)) is not None
    assert rx.open(state, owner.encode(RESULT, 0.0, state)) is not None  # still heard


def test_unsigned_messages_are_refused_in_a_signed_mission_and_taken_in_a_plain_one():
    raw = p.Encoder("R1").encode(RESULT, 0.0)
    assert refused(auth("coordinator"), K.robot_event("R1"), raw).reason == "unsigned"
    assert Auth("m1").open(K.robot_event("R1"), raw).msg == RESULT


def test_replies_are_checked_but_may_repeat():
    plan = p.Plan(epoch=1, planner="minmax", seed=1, mine="m", outside="H", rooms=["A"],
                  routes={"R1": [["A", 0], ["H", 1.0]]}, makespan=1, lower_bound=1,
                  planning_time_s=0.1)
    raw = auth("coordinator").encoder("coordinator").encode(plan, 0.0, K.plan)
    rx = auth("R2")
    for key in (K.plan, K.robot_plan("R1"), K.plan):  # a plan is signed for the plan key
        assert rx.open(key, raw, fresh=False).msg == plan


def test_refusals_are_named_by_sender_and_reason():
    kinds = {"refused R2: bad-signature": 3, "refused R2: replayed": 1,
             "refused R1: unsigned": 2, "malformed": 4}
    assert parse_refusal("refused R2: bad-signature") == ("R2", "bad-signature")
    assert parse_refusal("malformed") is None
    assert refusal_lines(kinds) == [
        "refused 2 message(s) claiming to be R1: unsigned",
        "refused 4 message(s) claiming to be R2: bad signature (3), replayed (1)"]


# -- the certificates' backend -------------------------------------------------------------


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("certs")
    certs.init(directory, 2, [])
    return directory


def test_ecdsa_signs_as_the_certificate_and_refuses_the_rest(fleet, tmp_path):
    r1 = process_auth("m1", Identity(fleet, "R1"), 1)
    r2 = process_auth("m1", Identity(fleet, "R2"), 1)
    coordinator = process_auth("m1", Identity(fleet, "coordinator"), 1)
    good = r1.encoder("R1").encode(RESULT, 0.0, K.robot_event("R1"))
    assert coordinator.open(K.robot_event("R1"), good, sender="R1").msg == RESULT
    forged = r2.encoder("R1").encode(RESULT, 0.0, K.robot_event("R1"))
    assert refused(coordinator, K.robot_event("R1"), forged).reason == "bad-signature"
    # A certificate of another CA in the directory is not trusted: its name is unknown.
    other = tmp_path / "other"
    certs.init(other, 3, [])
    (fleet / "R3.pem").write_bytes((other / "R3.pem").read_bytes())
    try:
        checker = process_auth("m1", Identity(fleet, "coordinator"), 1)
    finally:
        (fleet / "R3.pem").unlink()
    r3 = replace(r1, signer=process_auth("m1", Identity(other, "R3"), 1).signer)
    raw = r3.encoder("R3").encode(replace(RESULT, robot="R3"), 0.0, K.robot_event("R3"))
    assert refused(checker, K.robot_event("R3"), raw).reason == "unknown-sender"


# -- the coordinator's core ----------------------------------------------------------------


class Coordinator:
    """A planned coordinator core whose robots sign with the simulator's keys."""

    def __init__(self, tmp_path: Path) -> None:
        s = CoordinatorSettings(mission="m1", bus=BusSettings(), mine=load_mine("2ee"),
                                robots=2, report=tmp_path / "report.json",
                                join_timeout_s=10.0)
        self.core = CoordinatorCore(s, wall0=1e9, auth=auth("coordinator"))
        self.enc = {r: auth(r).encoder(r) for r in ("R1", "R2")}
        self.now = 0.0
        self.core.start(0.0)
        for rid, entrance in (("R1", "F"), ("R2", "C")):
            self.feed(fx.Liveliness(K.alive("robot", rid), True))
            self.send(rid, K.robot_state(rid), p.RobotState(
                robot=rid, pid=1, entrance=entrance, status="waiting", epoch=0, room=entrance,
                step=0, cost=0.0, inspected=[], ignored=[], q={}))
        self.feed(fx.Liveliness(K.alive("sensors", "main"), True))
        self.feed(fx.Wake())
        assert self.core.m.plan is not None

    def feed(self, event) -> list:
        self.actions = self.core.handle(event, self.now)
        return self.actions

    def send(self, rid: str, key: str, msg: p.Message, enc: p.Encoder | None = None) -> list:
        return self.feed(fx.Received(key, (enc or self.enc[rid]).encode(msg, 0.0, key)))

    def stored(self) -> list[tuple]:
        return [a.args for a in self.actions if isinstance(a, fx.Persist)
                and a.op == "add_result"]


def test_the_coordinator_refuses_a_forged_result_and_counts_who_it_claimed(tmp_path):
    c = Coordinator(tmp_path)
    thief = auth("R2").encoder("R1")
    c.send("R1", K.robot_event("R1"), replace(RESULT, verdict="safe"), enc=thief)
    assert not c.stored() and "E" not in c.core.m.results
    assert c.core.rejected == {"refused R1: bad-signature": 1}
    c.send("R1", K.robot_event("R1"), RESULT)  # the real one is taken
    assert [args[:2] for args in c.stored()] == [("E", "R1")]


def test_a_relay_with_a_forged_inner_result_is_refused_whole(tmp_path):
    c = Coordinator(tmp_path)
    c.feed(fx.Liveliness(K.alive("robot", "R1"), False))  # R1 is dead: R2 relays for it
    forged = auth("R2").encoder("R1").encode(replace(RESULT, verdict="safe"), 0.0,
                                            K.robot_event("R1"))
    real = auth("R1").encoder("R1").encode(replace(RESULT, room="G"), 0.0, K.robot_event("R1"))
    relay = p.ResultRelay(robot="R2", of="R1", results=[real, forged])
    c.send("R2", K.robot_event("R2"), relay)
    assert not c.stored()
    assert c.core.rejected == {"refused R1: bad-signature": 1}
    c.send("R2", K.robot_event("R2"), replace(relay, results=[real]))
    assert [args[:2] for args in c.stored()] == [("G", "R1")]


def test_a_plain_decode_error_is_still_its_own_kind():
    with pytest.raises(ProtocolError) as err:
        auth("coordinator").open(K.robot_event("R1"), b"\xc1 garbage")
    assert err.value.kind == "malformed"


# -- a robot's core ------------------------------------------------------------------------


def test_a_robot_obeys_no_abort_another_key_signed():
    from robot_agent.core import RobotCore
    from robot_agent.state import RobotSettings

    robot = RobotCore(RobotSettings(robot="R1", mission="m1"), auth=auth("R1"))
    robot.start(0.0)
    forged = auth("R2").encoder("coordinator").encode(p.Abort(reason="forged"), 0.0, K.control)
    robot.handle(fx.Received(K.control, forged), 0.1)
    assert robot.run.aborted is None
    real = auth("coordinator").encoder("coordinator").encode(p.Abort(reason="real"), 0.0,
                                                             K.control)
    robot.handle(fx.Received(K.control, real), 0.2)
    assert robot.run.aborted == "real"
    assert robot.rejected.counts == {"refused coordinator: bad-signature": 1}
