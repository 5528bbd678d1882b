"""A robot's durable store and store and forward, in its core driven by hand (issue 15): what
it keeps it asks to persist; a core given those records after a restart goes on from where it
was and sends again what the store had not acknowledged; under --comms visibility it keeps the
results a relay brings only as their own robot signed them."""

from __future__ import annotations

from dataclasses import replace

import pytest
from test_robot_core import COORDINATOR, K, Robot, plan_message

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth, HashKeyring
from qlacs_kernel.errors import ConfigError
from robot_agent.core import RobotCore
from robot_agent.state import RobotSettings
from robot_agent.store import MemoryStore, RobotStore


def _apply(store: MemoryStore, actions: list) -> None:
    with store.batch():
        for a in actions:
            if isinstance(a, fx.Persist):
                getattr(store, a.op)(*a.args)


class Kept(Robot):
    """A `Robot` whose shell keeps its store: every Persist of each event is applied."""

    def __init__(self, rid: str, **kw) -> None:
        self.store = MemoryStore()
        super().__init__(rid, **kw)

    def feed(self, event, at: float | None = None) -> list:
        out = super().feed(event, at)
        _apply(self.store, out)
        return out


def test_a_result_is_kept_before_it_leaves_and_dropped_once_acknowledged():
    r = Kept("R2")
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    assert {"plan", "progress"} <= set(r.store.load())
    rc, tg = r.queries()
    r.answer(rc)
    r.answer(tg)
    # The event that completes the reading both sends the result and keeps it (the shell
    # writes every Persist of a batch before any put leaves).
    assert r.puts("robot.inspected") and any(
        isinstance(a, fx.Persist) and a.args[0] == "own/0/C" for a in r.out)
    assert "own/0/C" in r.store.load()
    ack = COORDINATOR.encode(p.Ack(robot="R2", rooms=["C"], final=False), 0.0)
    r.feed(fx.Received(K.ack("R2"), ack))
    assert "own/0/C" not in r.store.load()



def test_a_restarted_core_goes_on_from_where_it_was_and_sends_again_what_was_not_acked():
    r = Kept("R2", time_scale=2.0)
    r.feed(fx.Received(K.plan, plan_message(["R1", "R2"])))
    rc, tg = r.queries()
    r.answer(rc)
    r.answer(tg)
    (result,) = r.puts("robot.inspected")
    store = r.store
    # The process dies; a new one is given what the store holds.
    core = RobotCore(RobotSettings(robot="R2", mission="m1", time_scale=2.0),
                     stored=store.load())
    out = core.start(10.0)
    assert core.run.step == 1 and core.run.inspected == ["C"] and core.brain.epoch == 1
    assert any("restarted" in a.text for a in out if isinstance(a, fx.Log))
    claimed = [p.decode(a.payload).msg for a in out if isinstance(a, fx.Put)
               and p.decode(a.payload).msg.TAG == "robot.claimed"]
    assert not claimed  # C is not inspected again
    out = core.handle(fx.Wake(), 11.5)
    again = [p.decode(a.payload).msg for a in out if isinstance(a, fx.Put)
             and p.decode(a.payload).msg.TAG == "robot.inspected"]
    assert again == [result]  # re-sent until the store acknowledges it
    out = core.handle(fx.Wake(), 12.0)  # B is one cost unit (2 s) on from C
    claims = [p.decode(a.payload).msg for a in out if isinstance(a, fx.Put)
              and p.decode(a.payload).msg.TAG == "robot.claimed"]
    assert [c.room for c in claims] == ["B"]


def test_a_first_start_with_an_empty_store_is_an_ordinary_start():
    core = RobotCore(RobotSettings(robot="R1", mission="m1"), stored={})
    core.start(0.0)
    assert core.brain.epoch == 0 and core.run.step == 0


RING = HashKeyring(3)


def _auth(name: str) -> Auth:
    return Auth("m1", RING.signer(name), RING, incarnation=1)


def test_a_relay_is_kept_only_as_its_robot_signed_it():
    """Under visibility R3 carries R1's results that R2 hands on; one R2 forged is refused
    and not carried, and R3 never re-signs: what it relays is R1's own envelope."""
    core = RobotCore(RobotSettings(robot="R3", mission="m1", comms="visibility:max=5"),
                     auth=_auth("R3"))
    core.start(0.0)
    coordinator = _auth("coordinator").encoder("coordinator")
    plan = p.decode(plan_message(["R1", "R2", "R3"])).msg
    core.handle(fx.Received(K.plan, coordinator.encode(plan, 0.0, K.plan)), 0.0)
    (a, ca), (b, cb) = plan.routes["R1"][0], plan.routes["R1"][1]
    mine = p.RoomInspected(robot="R1", room=a, epoch=1, step=0, cost=ca, verdict="safe",
                           reasons=[], readings={"ch4": 0.1}, q=50.0)
    real = _auth("R1").encoder("R1").encode(mine, 0.0, K.robot_event("R1"))
    forged = _auth("R2").encoder("R1").encode(replace(mine, room=b, step=1, cost=cb), 0.0,
                                             K.robot_event("R1"))
    relay = p.ResultRelay(robot="R2", of="R1", results=[real, forged])
    core.handle(fx.Received(K.robot_event("R2"), _auth("R2").encoder("R2").encode(
        relay, 0.0, K.robot_event("R2"))), 0.5)
    assert core.held == {"R1": {a: real}}
    assert core.brain.inspected_by.get(a) == "R1"  # what it carries it knows inspected
    assert core.rejected.counts == {"refused R1: bad-signature": 1}
    # Base comes in range: R3 hands R1's own envelope on (R1's token is not up to it).
    core.handle(fx.Liveliness(K.alive("coordinator", "coordinator"), True), 1.0)
    out = core.handle(fx.Wake(), 2.5)
    relays = [p.decode(x.payload).msg for x in out if isinstance(x, fx.Put)
              and p.decode(x.payload).msg.TAG == "robot.relay"]
    assert relays and relays[-1].of == "R1" and relays[-1].results == [real]


def test_the_file_store_keeps_its_records_across_a_reopen(tmp_path):
    path = tmp_path / "R1.db"
    store = RobotStore.open(path)
    with store.batch():
        store.put("plan", b"p")
        store.put("own/0/C", b"c")
    store.drop("own/0/C")
    store.put("held/R2/B", b"b")
    store.close()
    again = RobotStore.open(path)
    assert again.load() == {"held/R2/B": b"b", "plan": b"p"}
    again.close()


def test_a_store_file_that_is_no_store_is_one_line(tmp_path):
    bad = tmp_path / "R1.db"
    bad.write_text("not a database " * 100)
    with pytest.raises(ConfigError, match="robot store"):
        RobotStore.open(bad)


def test_an_unreadable_store_is_one_line_and_an_ordinary_start():
    core = RobotCore(RobotSettings(robot="R1", mission="m1"),
                     stored={"plan": b"\xc1 garbage", "progress": b"\x90"})
    out = core.start(0.0)
    assert core.brain.epoch == 0 and core.run.step == 0
    assert any("store is unreadable" in a.text for a in out if isinstance(a, fx.Log))
