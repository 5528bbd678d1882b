"""A stolen identity in the simulator: a node holding R2's key (and only that) forges R1's
results and state, signed with the key it has, and tampers with R1's real results on the way.
Every forgery is refused by every receiver and counted under R1, and the mission's verdicts,
inspectors and makespan are those of the same mission without the thief."""

from __future__ import annotations

from dataclasses import replace

import msgpack
import pytest

from deploy.sim import invariants
from deploy.sim.mission import MISSION, SimSpec, simulate
from deploy.sim.world import World
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth, parse_refusal
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.keys import Keys
from qlacs_kernel.mine_io import load_mine

MINE = load_mine("2ee")
K = Keys(MISSION)


class Thief:
    """A sans-IO core with R2's signing key: for each result R1 publishes, it puts the opposite
    verdict signed with R2's key, the real bytes with the verdict flipped, and a state claiming
    R1 follows plan epoch 99."""

    def __init__(self, world: World) -> None:
        self.auth = Auth(MISSION, world.keyring.signer("R2"), world.keyring, incarnation=1)
        self.as_r1 = self.auth.encoder("R1")
        self.wake_at = None
        self.forged = 0

    def start(self, now: float) -> list:
        return [fx.Subscribe(K.robot_event("R1"))]

    def handle(self, ev, now: float) -> list:
        if isinstance(ev, fx.Interrupt):
            return [fx.Exit(0)]
        if not isinstance(ev, fx.Received):
            return []
        try:  # only R1's real results (not its own forgeries, which it hears too)
            env = p.decode(ev.payload)
            self.auth.check(ev.key, env)
        except ProtocolError:
            return []
        msg = env.msg
        if not isinstance(msg, p.RoomInspected):
            return []
        lie = replace(msg, verdict="safe" if msg.verdict != "safe" else "unsafe",
                      readings={"ch4": 0.12}, reasons=[])
        try:
            msgpack.unpackb(ev.payload, raw=False)
            return []  # unsigned: not the world this test is about
        except msgpack.ExtraData as signed:
            raw, signature = signed.unpacked, signed.extra
        raw["b"]["verdict"] = lie.verdict
        tampered = msgpack.packb(raw, use_bin_type=True) + signature
        state = p.RobotState(robot="R1", pid=1, entrance="F", status="moving", epoch=99,
                             room=msg.room, step=msg.step, cost=msg.cost, inspected=[],
                             ignored=[], q={})
        self.forged += 3
        return [fx.Put(ev.key, self.as_r1.encode(lie, 0.0, ev.key)),
                fx.Put(ev.key, tampered),
                fx.Put(K.robot_state("R1"), self.as_r1.encode(state, 0.0, K.robot_state("R1")))]


def _mission(seed: int, thief: bool):
    spec = SimSpec(mine=MINE, robots=3, time_scale=0.3)
    thieves: list[Thief] = []

    def add(world: World) -> None:
        def make(auth):
            thieves.append(Thief(world))
            return thieves[-1]
        world.add("thief", "operator", make)
        world.at(0.0, world.start, "thief")

    out = simulate(spec, [], seed=seed, extra=add if thief else None)
    assert out.report is not None and out.ended, (seed, out.codes)
    assert invariants.check(out, MINE, spec.seed) == []
    return out, sum(t.forged for t in thieves)


def _verdicts(report: dict) -> dict:
    return {room: (v["verdict"], v["inspected_by"]) for room, v in report["rooms"].items()}


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_forgeries_with_a_stolen_key_are_refused_counted_and_change_no_verdict(seed):
    clean, _ = _mission(seed, thief=False)
    attacked, forged = _mission(seed, thief=True)
    r = attacked.report
    assert forged >= 3
    assert _verdicts(r) == _verdicts(clean.report)
    assert r["makespan"] == clean.report["makespan"]
    assert {k: v for k, v in attacked.codes.items() if k != "thief"} == clean.codes
    bad = r["rejected_messages"]
    at_coordinator = bad["by_process"]["coordinator"]
    # Every forgery reached the coordinator and was refused there, as R1's, for its signature.
    assert at_coordinator == {"refused R1: bad-signature": forged}
    assert all(parse_refusal(kind) == ("R1", "bad-signature") for kind in bad["by_kind"])
    # The robots refused them too (R1's own key is its own: it ignores what comes on it).
    assert any("refused R1: bad-signature" in bad["by_process"].get(rid, {})
               for rid in ("R2", "R3"))
    assert clean.report["rejected_messages"]["total"] == 0
