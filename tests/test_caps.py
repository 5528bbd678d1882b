"""Per-sender caps (`qlacs_kernel.caps`): sizes per kind of key, message and byte budgets per
sender, every drop counted by reason and sender. Pure: the time is passed in."""

from __future__ import annotations

import pytest

from qlacs_kernel.caps import Budget, Caps, sender_of, size_cap
from qlacs_kernel.codec import MAX_LARGE_PAYLOAD, MAX_PAYLOAD

M = "qlacs/m1"


@pytest.mark.parametrize(("key", "sender", "cap"), [
    (f"{M}/robot/R2/state", "R2", MAX_PAYLOAD),
    (f"{M}/robot/R2/event", "R2", MAX_PAYLOAD),
    (f"{M}/robot/R2/plan", "R2", MAX_LARGE_PAYLOAD),
    (f"{M}/clock/wait/R3", "R3", MAX_PAYLOAD),
    (f"{M}/plan", "coordinator", MAX_LARGE_PAYLOAD),
    (f"{M}/report", "coordinator", MAX_LARGE_PAYLOAD),
    (f"{M}/ack/R1", "coordinator", MAX_PAYLOAD),
    (f"{M}/control", "coordinator", MAX_PAYLOAD),
    (f"{M}/clock/tick", "rendezvous", MAX_PAYLOAD),
    (f"{M}/fault/R1", "operator", MAX_PAYLOAD),
])
def test_each_key_has_its_sender_and_its_largest_size(key, sender, cap):
    assert sender_of(key) == sender and size_cap(key) == cap


def test_an_oversized_message_is_dropped_and_counted_with_its_sender():
    caps = Caps()
    assert caps.admit(f"{M}/robot/R2/state", MAX_PAYLOAD + 1, 0.0) == "oversized"
    assert caps.admit(f"{M}/robot/R2/state", MAX_PAYLOAD, 0.0) is None
    assert caps.counts() == {"capped oversized from R2": 1}


def test_a_flooding_sender_is_held_to_its_budget_and_the_others_are_not():
    caps = Caps(Budget(messages_per_s=100, messages_burst=10, bytes_per_s=1e9,
                       bytes_burst=1e9))
    flood = [caps.admit(f"{M}/robot/R2/state", 300, 0.0) for _ in range(50)]
    assert flood.count(None) == 10 and set(flood[10:]) == {"over message rate"}
    assert caps.admit(f"{M}/robot/R1/state", 300, 0.0) is None  # R1 has its own budget
    assert caps.admit(f"{M}/robot/R2/event", 300, 0.0) is None  # and R2's results theirs
    assert caps.admit(f"{M}/robot/R2/state", 300, 0.005) == "over message rate"
    assert caps.admit(f"{M}/robot/R2/state", 300, 0.011) is None  # one message per 10 ms
    assert caps.counts() == {"capped over message rate from R2": 41}


def test_bytes_a_sender_may_owe_one_large_message_then_wait():
    caps = Caps(Budget(messages_per_s=1e6, messages_burst=1e6, bytes_per_s=1000,
                       bytes_burst=2000))
    key = f"{M}/robot/R2/event"
    assert caps.admit(key, 5000, 0.0) is None  # the bucket was full: it passes, in debt
    assert caps.admit(key, 10, 1.0) == "over byte rate"  # 3000 owed, 1000 paid back
    assert caps.admit(key, 10, 3.5) is None  # paid back
    assert caps.counts() == {"capped over byte rate from R2": 1}


def test_time_going_backwards_gives_no_tokens():
    caps = Caps(Budget(messages_per_s=1, messages_burst=1, bytes_per_s=1e9, bytes_burst=1e9))
    key = f"{M}/robot/R1/state"
    assert caps.admit(key, 1, 10.0) is None
    assert caps.admit(key, 1, 5.0) == "over message rate"
    assert caps.admit(key, 1, 10.5) == "over message rate"
    assert caps.admit(key, 1, 11.0) is None


def test_a_real_simulated_mission_is_never_capped():
    """Every put of a 2EE mission at a fast time scale passes the default caps of every
    receiver (the caps must never cost a healthy fleet a message)."""
    from deploy.sim import mission as sim
    from deploy.sim import world
    from qlacs_kernel.mine_io import load_mine

    caps: dict[str, Caps] = {}
    refused: list[tuple[str, str, str]] = []

    class Watched(world.World):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.observers.append(self._cap)

        def _cap(self, kind, name, key, payload, now):
            if kind != "put":
                return
            for dst in self.nodes:
                if dst != name:
                    why = caps.setdefault(dst, Caps()).admit(key, len(payload), now)
                    if why:
                        refused.append((dst, key, why))

    real = sim.World
    sim.World = Watched
    try:
        out = sim.simulate(sim.SimSpec(mine=load_mine("2ee"), robots=3, time_scale=0.0),
                           [], seed=1)
    finally:
        sim.World = real
    assert out.report is not None and out.report["complete"]
    assert len(caps) == 5 and refused == []  # every process heard, none refused
