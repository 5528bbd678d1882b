"""The bus's lanes (`qlacs_kernel.io.lanes`): what may be dropped, what waits, and at which
priority; and the queues every session gives each priority."""

from __future__ import annotations

import json

import zenoh

from qlacs_kernel.io.bus import TX_QUEUE_BATCHES, BusSettings
from qlacs_kernel.io.lanes import reliable_put, reliable_reply


class _Session:
    def put(self, key, payload, congestion_control, priority):
        self.got = (congestion_control, priority)


class _Query:
    def reply(self, key, payload, congestion_control, priority):
        self.got = (congestion_control, priority)


def test_a_latest_put_is_dropped_under_congestion_and_every_other_waits_in_a_lane_of_its_own():
    session = _Session()
    reliable_put(session, "k", b"x", latest=True)
    assert session.got == (zenoh.CongestionControl.DROP, zenoh.Priority.DATA)
    reliable_put(session, "k", b"x")  # in a queue of its own, never behind the droppable
    assert session.got == (zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA_HIGH)


def test_a_reply_waits_in_the_lane_of_the_puts_that_wait():
    query = _Query()
    reliable_reply(query, "k", b"x")
    assert query.got == (zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA_HIGH)


def test_every_priority_of_a_link_queues_the_same_room_for_bursts():
    for mode in ("client", "peer", "router"):
        sizes = json.loads(BusSettings(mode=mode).zenoh_config().get_json(
            "transport/link/tx/queue/size"))
        assert len(sizes) == 8 and set(sizes.values()) == {TX_QUEUE_BATCHES}, (mode, sizes)
