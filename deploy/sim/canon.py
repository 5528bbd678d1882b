"""What the simulator's event log hashes of a message (`deploy.sim.world`): the same bytes on
any machine for the same run."""

from __future__ import annotations

import msgpack

#: Fields whose values are measured on the machine (not simulated): left out of the log hash.
VOLATILE = frozenset({"planning_time_s"})
UNLOGGED = frozenset({"report", "snapshot"})  # bodies too large and too machine-bound to log


def canon(payload: bytes) -> bytes:
    """A message as the event log hashes it: its envelope without what the machine measured
    (planning seconds), and no body for reports and snapshots, nor the signature (a plan's
    covers its planning seconds): msgpack of ``[t, from, i, seq, ts, body]``.

    Most messages carry neither, and their envelope ends with the body (the encoder's order),
    so the body's bytes are taken as they are rather than unpacked and packed again: the same
    bytes, at a fraction of the cost."""
    try:
        u = msgpack.Unpacker(raw=False)
        u.feed(payload)
        if u.read_map_header() == 7:
            head = {}
            for _ in range(6):
                name = u.unpack()
                head[name] = u.unpack()
            if (u.unpack() == "b" and head.keys() == _HEAD
                    and head["t"] not in _UNPACKED):
                start = u.tell()
                u.skip()
                five = msgpack.packb([head["t"], head["from"], head["i"], head["seq"],
                                      head["ts"]])
                return b"\x96" + five[1:] + payload[start:u.tell()]
    except Exception:
        pass
    return _canon_unpacked(payload)


_HEAD = frozenset({"v", "t", "from", "i", "seq", "ts"})
_UNPACKED = UNLOGGED | {"plan"}  # the messages whose body changes (plans: planning_time_s)


def _canon_unpacked(payload: bytes) -> bytes:
    try:
        env = msgpack.unpackb(payload, raw=False)
    except msgpack.ExtraData as signed:
        env = signed.unpacked
    except Exception:
        return payload
    if not isinstance(env, dict):
        return payload
    body = env.get("b")
    if env.get("t") in UNLOGGED:
        body = None
    elif isinstance(body, dict) and VOLATILE & body.keys():
        body = {k: v for k, v in body.items() if k not in VOLATILE}
    return msgpack.packb([env.get("t"), env.get("from"), env.get("i"), env.get("seq"),
                          env.get("ts"), body])
