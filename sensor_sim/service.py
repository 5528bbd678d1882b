"""The sensors process: one wildcard queryable answering ``qlacs/<m>/sensor/<room>/<kind>``, and
fault commands taken on ``qlacs/<m>/fault/sensors``.

A reply carries, beside each value, the samples behind it and the sensor's reading of its
built-in reference, so the robot can judge it. Faults corrupt, drop or delay replies. A dropped
query is finalised with no reply. A late reply is built at once and kept, with its query, until
it is due: Zenoh ends a query only when its object is dropped, so the querier waits for it (up
to its own timeout) while this loop goes on answering everyone else.
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import os
import signal
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from qlacs_kernel import protocol as p
from qlacs_kernel.bus import (
    BusSettings,
    Delivery,
    Inbox,
    Rejections,
    StopFlag,
    close_or_exit,
    open_session,
)
from qlacs_kernel.errors import ConfigError, ProtocolError
from qlacs_kernel.keys import SENSOR_KINDS, Keys
from qlacs_kernel.mine import Mine
from qlacs_kernel.sensor_faults import SensorFault
from sensor_sim.corruption import FaultBox, check_rooms
from sensor_sim.truth import GroundTruth, Output

log = logging.getLogger(__name__)
FAULT_TARGET = "sensors"
_FAULT_STREAM = 0x5EF  # keeps the dropout draws apart from the truth's generators
_IDLE_S = 0.2


@dataclass(frozen=True, slots=True)
class SensorSettings:
    mission: str
    bus: BusSettings
    mine: Mine
    seed: int = 1
    ident: str = "main"
    faults: tuple[SensorFault, ...] = ()
    #: sim: faults that change with time (a drift) follow the simulated time each robot
    #: sends with its query (`?t=`), so that the same seed reads the same on any machine.
    clock: str = "wall"

    def __post_init__(self) -> None:
        check_rooms(self.faults, self.mine.rooms)


def reading(room: str, kind: str, output: Output) -> p.SensorReading:
    """The reply to one query; what is not a finite number goes on the wire as None."""
    return p.SensorReading(
        room=room, kind=kind, values=output.values(),
        samples={n: [p.finite_or_none(x) for x in xs] for n, xs in output.samples.items()},
        reference={n: p.finite_or_none(x) for n, x in output.reference.items()})


def _sim_time(query: zenoh.Query, last: float) -> float:
    """The simulated time a robot sent with its query (`?t=`), else the last one seen."""
    try:
        t = float(query.parameters.get("t") or "nan")
    except (TypeError, ValueError):
        return last
    return t if math.isfinite(t) and t >= 0 else last


class _Server:
    """Answers queries, holds late replies until due, and takes fault commands."""

    def __init__(self, settings: SensorSettings) -> None:
        self.keys = Keys(settings.mission)
        self.rooms = list(settings.mine.rooms)
        self.truth = GroundTruth(self.rooms, settings.mine.truth, settings.seed)
        self._sim_now = 0.0
        self._sim = settings.clock == "sim"
        self.faults = FaultBox(np.random.default_rng([settings.seed, _FAULT_STREAM]))
        for fault in settings.faults:
            self.faults.add(fault, self._now())
        self.enc = p.Encoder(f"sensors-{settings.ident}")
        self.rejected = Rejections("sensors")
        self.served = 0
        self._late: list[tuple[float, int, Any, str, bytes]] = []
        self._seq = itertools.count()

    def on_query(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        chunks = self.keys.chunks(key)
        if len(chunks) != 3 or chunks[0] != "sensor":
            self._refuse(query, f"not a sensor key: {key}")
            return
        room, kind = chunks[1], chunks[2]
        if kind not in SENSOR_KINDS or not self.truth.knows(room):
            self._refuse(query, f"no sensor {kind!r} in room {room!r}")
            return
        self._sim_now = _sim_time(query, self._sim_now)
        fate = self.faults.apply(room, kind, self.truth.sample(room, kind), self._now())
        if fate.output is None:
            query.drop()  # the querier's get ends with no reply
            return
        payload = self.enc.encode(reading(room, kind, fate.output))
        if fate.delay_s > 0:
            due = time.monotonic() + fate.delay_s
            heapq.heappush(self._late, (due, next(self._seq), query, key, payload))
            return
        self._reply(query, key, payload)

    def _now(self) -> float:
        """The time faults follow: the simulated one robots send, or the monotonic clock."""
        return self._sim_now if self._sim else time.monotonic()

    def wait_s(self) -> float:
        """How long the loop may wait for the next delivery without delaying a late reply."""
        if not self._late:
            return _IDLE_S
        return min(_IDLE_S, max(0.0, self._late[0][0] - time.monotonic()))

    def send_due(self) -> None:
        while self._late and self._late[0][0] <= time.monotonic():
            _, _, query, key, payload = heapq.heappop(self._late)
            self._reply(query, key, payload)

    def drop_late(self) -> None:
        """At shutdown: end every query still waiting for its late reply."""
        for _, _, query, _, _ in self._late:
            query.drop()
        self._late.clear()

    def on_fault(self, d: Delivery) -> None:
        if not d.put:
            return
        try:
            self._command(p.decode(d.payload, expect=p.Fault).msg)
        except ProtocolError as err:
            self.rejected.add(err, d.key)

    def _command(self, msg: p.Fault) -> None:
        if msg.target != FAULT_TARGET:
            raise ProtocolError("fault", f"target {msg.target!r} is not {FAULT_TARGET!r}")
        if msg.action == "clear":
            self.faults.clear()
            log.warning("sensor faults cleared")
        elif msg.action == "sensor":
            try:
                fault = SensorFault.from_params(msg.params)
                check_rooms([fault], self.rooms)
            except ConfigError as err:
                raise ProtocolError("fault", str(err)) from None
            self.faults.add(fault, self._now())
            log.warning("sensor fault installed: %s", fault)
        elif msg.action == "kill":  # `qlacs fault kill:sensors` from another host
            log.warning("fault injected: killing this sensors process (SIGKILL)")
            os.kill(os.getpid(), signal.SIGKILL)
        else:
            raise ProtocolError("fault", f"action {msg.action!r} is not for the sensors "
                                "(use sensor, clear or kill)")

    def _refuse(self, query: zenoh.Query, why: str) -> None:
        with query:
            query.reply_err(why)

    def _reply(self, query: zenoh.Query, key: str, payload: bytes) -> None:
        with query:
            query.reply(key, payload)
        self.served += 1


def serve(settings: SensorSettings, session: zenoh.Session, stop: StopFlag) -> int:
    server = _Server(settings)
    keys = server.keys
    inbox = Inbox(session, stop)
    inbox.serve(keys.sensors_all, "sensor")
    inbox.subscribe(keys.fault(FAULT_TARGET), "fault")
    token = session.liveliness().declare_token(keys.alive("sensors", settings.ident))
    log.info("sensors for %d rooms of %s ready (mission %s)%s", len(server.rooms),
             settings.mine.name, settings.mission,
             "".join(f"; fault {f}" for f in settings.faults))
    try:
        while not stop.is_set():
            d = inbox.get(timeout=server.wait_s())
            server.send_due()
            if d is None:
                continue
            if d.channel == "fault":
                server.on_fault(d)
            elif d.query is not None:
                server.on_query(d.query)
    finally:
        server.drop_late()
        token.undeclare()
        inbox.close()
    log.info("sensors stopped after %d readings; rejected messages: %s", server.served,
             server.rejected.counts or "none")
    return 0


def run(settings: SensorSettings) -> int:
    stop = StopFlag().install()
    session = open_session(settings.bus)
    code = 1
    try:
        code = serve(settings, session, stop)
    finally:
        close_or_exit(session, code)
    return code
