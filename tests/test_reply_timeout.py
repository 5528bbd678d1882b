"""How long a robot waits for a sensor's reply (`qlacs_kernel.reply_timeout`), and the
shell's reading of only the newest state per robot (`qlacs_kernel.io.shell.newest_only`)."""

from __future__ import annotations

import pytest

from qlacs_kernel.io.bus import Delivery
from qlacs_kernel.io.shell import newest_only
from qlacs_kernel.reply_timeout import ReplyTimeout


def test_the_wait_is_the_configured_one_until_replies_say_otherwise():
    w = ReplyTimeout(1.0, 4.0)
    assert w.timeout == 1.0
    for _ in range(20):
        w.sample(0.005)  # an idle machine: milliseconds
    assert w.timeout == 1.0
    for _ in range(20):
        w.sample(0.9)  # a starved one: replies behind the others' work
    assert 1.0 < w.timeout <= 4.0


def test_silence_doubles_the_wait_up_to_the_ceiling_and_a_reply_resets_it():
    w = ReplyTimeout(1.0, 4.0)
    w.silent()
    assert w.timeout == 2.0
    w.silent()
    w.silent()
    assert w.timeout == 4.0  # the ceiling
    w.sample(0.01)
    assert w.timeout == 1.0
    with pytest.raises(ValueError):
        ReplyTimeout(2.0, 1.0)


def test_only_the_newest_of_a_latest_key_is_read_and_the_rest_keeps_its_order():
    def d(channel: str, key: str, payload: bytes) -> Delivery:
        return Delivery(channel, key, payload, True)

    batch = [d("latest", "s/R1", b"1"), d("sub", "e/R1", b"a"), d("latest", "s/R2", b"x"),
             d("latest", "s/R1", b"2"), d("sub", "e/R1", b"b"), d("latest", "s/R1", b"3")]
    kept = newest_only(batch)
    assert [(x.key, x.payload) for x in kept] == [
        ("e/R1", b"a"), ("s/R2", b"x"), ("e/R1", b"b"), ("s/R1", b"3")]
    plain = [d("sub", "e/R1", b"a"), d("sub", "e/R1", b"a")]  # events: every one is read
    assert newest_only(plain) == plain
