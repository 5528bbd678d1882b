"""The sensors process: one wildcard queryable answering ``qlacs/<m>/sensor/<room>/<kind>``."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import zenoh

from qlacs_kernel import protocol as p
from qlacs_kernel.bus import BusSettings, Inbox, StopFlag, close_or_exit, open_session
from qlacs_kernel.keys import SENSOR_KINDS, Keys
from qlacs_kernel.mine import Mine
from sensor_sim.truth import GroundTruth

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class SensorSettings:
    mission: str
    bus: BusSettings
    mine: Mine
    seed: int = 1
    ident: str = "main"


def serve(settings: SensorSettings, session: zenoh.Session, stop: StopFlag) -> int:
    keys = Keys(settings.mission)
    truth = GroundTruth(list(settings.mine.rooms), settings.mine.truth, settings.seed)
    enc = p.Encoder(f"sensors-{settings.ident}")
    inbox = Inbox(session)
    inbox.serve(keys.sensors_all, "sensor")
    token = session.liveliness().declare_token(keys.alive("sensors", settings.ident))
    log.info("sensors for %d rooms of %s ready (mission %s)", len(truth.truth),
             settings.mine.name, settings.mission)
    served = 0
    try:
        while not stop.is_set():
            d = inbox.get(timeout=0.2)
            if d is None or d.query is None:
                continue
            with d.query as query:
                served += _answer(query, keys, truth, enc)
    finally:
        token.undeclare()
        inbox.close()
    log.info("sensors stopped after %d readings", served)
    return 0


def _answer(query: zenoh.Query, keys: Keys, truth: GroundTruth, enc: p.Encoder) -> int:
    chunks = keys.chunks(str(query.key_expr))
    if len(chunks) != 3 or chunks[0] != "sensor":
        query.reply_err(f"not a sensor key: {query.key_expr}")
        return 0
    room, kind = chunks[1], chunks[2]
    if kind not in SENSOR_KINDS or not truth.knows(room):
        query.reply_err(f"no sensor {kind!r} in room {room!r}")
        return 0
    msg = p.SensorReading(room=room, kind=kind, values=truth.read(room, kind))
    query.reply(str(query.key_expr), enc.encode(msg))
    return 1


def run(settings: SensorSettings) -> int:
    stop = StopFlag().install()
    session = open_session(settings.bus)
    code = 1
    try:
        code = serve(settings, session, stop)
    finally:
        close_or_exit(session, code)
    return code
