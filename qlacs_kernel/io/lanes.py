"""Which lane a put or a reply takes on the bus: may it be dropped, or must it wait, and at
which priority. Zenoh queues each priority of a link apart, and a router that forwards a put
that must wait into a full queue stops reading the link it came on."""

from __future__ import annotations

import zenoh


def reliable_put(session: zenoh.Session, key: str, payload: bytes, latest: bool = False
                 ) -> None:
    """Put with congestion control BLOCK, at priority DATA_HIGH: results and plans must not be
    dropped under load. `latest` (`effects.Put.latest`: superseded, or sent again until it is
    answered), DROP at DATA: a router forwarding it to a robot too slow to read does not stop
    reading the link it came on (with BLOCK for states too, 64 robots' states filled the
    queues towards the slowest robots, and robots at the outside closed their own links,
    "Unable to push non droppable network message", a lease later). In a queue of their own,
    the few puts that must wait are never behind the many that may be dropped."""
    if latest:
        session.put(key, payload, congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.DATA)
    else:
        session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.DATA_HIGH)


def reliable_reply(query: zenoh.Query, key: str, payload: bytes) -> None:
    """Answer `query` in the lane of the puts that must wait (`reliable_put`), so that a sensor
    reading or a plan is never behind a slow robot's full queue of states (at 128 robots on
    two cores, sensor replies came 8-16 s late, and rooms went inconclusive)."""
    query.reply(key, payload, congestion_control=zenoh.CongestionControl.BLOCK,
                priority=zenoh.Priority.DATA_HIGH)
