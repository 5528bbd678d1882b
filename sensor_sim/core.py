"""The sensors' sans-IO core: queries on ``qlacs/<m>/sensor/<room>/<kind>`` and fault commands
on ``qlacs/<m>/fault/sensors`` in, replies and log lines out (`qlacs_kernel.effects`); it ends
when the coordinator publishes the mission's report.

A reply carries, beside each value, the samples behind it and the sensor's reading of its
built-in reference, so the robot can judge it. Faults corrupt, drop or delay replies; a fault
on a robot's own sensor acts on the queries that robot makes (its ``?robot=`` parameter). A dropped
query is declined with no reply. A late reply is built at once and kept, with its query, until
the time it is due: the core asks to be woken then (`wake_at`) and answers, while it goes on
answering everyone else. A kill fault is a `Crash`.

Time is the `now` of each event. With the simulated clock, faults that change with time (a
drift) follow the simulated time each robot sends with its query (``?t=``) instead, so that
the same seed reads the same on any machine.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable, Iterable, Mapping

import numpy as np

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.errors import ConfigError, ProtocolError, Tally
from qlacs_kernel.keys import SENSOR_KINDS, Keys
from qlacs_kernel.mine import Mine
from qlacs_kernel.sensor_faults import SensorFault
from sensor_sim.corruption import FaultBox, check_rooms
from sensor_sim.truth import GroundTruth, Output

FAULT_TARGET = "sensors"
_FAULT_STREAM = 0x5EF  # keeps the dropout draws apart from the truth's generators


def reading(room: str, kind: str, output: Output) -> p.SensorReading:
    """The reply to one query; what is not a finite number goes on the wire as None."""
    return p.SensorReading(
        room=room, kind=kind, values=output.values(),
        samples={n: [p.finite_or_none(x) for x in xs] for n, xs in output.samples.items()},
        reference={n: p.finite_or_none(x) for n, x in output.reference.items()})


def sim_time(params: Mapping[str, str], last: float) -> float:
    """The simulated time a robot sent with its query (`?t=`), else the last one seen."""
    try:
        t = float(params.get("t") or "nan")
    except (TypeError, ValueError):
        return last
    return t if math.isfinite(t) and t >= 0 else last


class SensorsCore:
    """The sensors of one mine, for one mission.

    Args:
        sim_clock: faults follow the simulated time robots send (``?t=``), not `now`.
        wall_offset: added to `now` to stamp envelopes (unix seconds); the Zenoh shell passes
            the wall time at monotonic 0, the simulator nothing (envelopes carry virtual time).
        refused: counts of messages refused outside the core (the secure profile's access
            control), read once, for the last log line.
    """

    wake_at: float | None

    def __init__(self, mission: str, mine: Mine, *, seed: int = 1, ident: str = "main",
                 faults: Iterable[SensorFault] = (), sim_clock: bool = False,
                 wall_offset: float = 0.0,
                 refused: Callable[[], dict[str, int]] | None = None,
                 auth: Auth | None = None) -> None:
        self.keys = Keys(mission)
        self.mine = mine
        self.rooms = list(mine.rooms)
        self.ident = ident
        self.truth = GroundTruth(self.rooms, mine.truth, seed)
        self.initial = tuple(faults)
        check_rooms(self.initial, self.rooms)
        self.faults = FaultBox(np.random.default_rng([seed, _FAULT_STREAM]))
        self.sim_clock = sim_clock
        self.wall_offset = wall_offset
        self.refused = refused
        self.auth = auth if auth is not None else Auth(mission)  # signs, checks: see auth.py
        self.enc = self.auth.encoder(f"sensors-{ident}")
        self.served = 0
        self._tally = Tally("sensors")
        self.wake_at = None
        self._sim_now = 0.0
        self._late: list[tuple[float, int, int, str, bytes]] = []  # due, order, qid, key, reply
        self._order = itertools.count()

    # -- the protocol of `qlacs_kernel.effects` ----------------------------------------------

    def start(self, now: float) -> list:
        for fault in self.initial:
            self.faults.add(fault, self._fault_time(now))
        return [
            fx.Offer(self.keys.sensors_all),
            fx.Subscribe(self.keys.fault(FAULT_TARGET)),
            fx.Subscribe(self.keys.report),
            fx.Declare(self.keys.alive("sensors", self.ident)),
            fx.info(f"sensors for {len(self.rooms)} rooms of {self.mine.name} ready (mission "
                    f"{self.keys.mission}){''.join(f'; fault {f}' for f in self.initial)}"),
        ]

    def handle(self, event: fx.Event, now: float) -> list:
        actions = self._due(now)
        if isinstance(event, fx.Asked):
            actions += self._asked(event, now)
        elif isinstance(event, fx.Received):
            actions += self._received(event, now)
        elif isinstance(event, fx.Interrupt):
            actions += self._stop()
        self.wake_at = self._late[0][0] if self._late else None
        return actions

    # -- queries ---------------------------------------------------------------------------

    def _asked(self, q: fx.Asked, now: float) -> list:
        chunks = self.keys.chunks(q.key)
        if len(chunks) != 3 or chunks[0] != "sensor":
            return [fx.Decline(q.qid, f"not a sensor key: {q.key}")]
        room, kind = chunks[1], chunks[2]
        if kind not in SENSOR_KINDS or not self.truth.knows(room):
            return [fx.Decline(q.qid, f"no sensor {kind!r} in room {room!r}")]
        self._sim_now = sim_time(q.params, self._sim_now)
        fate = self.faults.apply(room, kind, self.truth.sample(room, kind),
                                 self._fault_time(now), robot=q.params.get("robot") or None)
        if fate.output is None:
            return [fx.Decline(q.qid)]  # the querier's get ends with no reply
        payload = self.enc.encode(reading(room, kind, fate.output), ts=self.wall_offset + now,
                                  key=q.key)
        if fate.delay_s > 0:
            heapq.heappush(self._late, (now + fate.delay_s, next(self._order), q.qid, q.key,
                                        payload))
            return []
        self.served += 1
        return [fx.Answer(q.qid, q.key, payload)]

    def _due(self, now: float) -> list:
        """The late replies whose time has come, oldest due first."""
        out = []
        while self._late and self._late[0][0] <= now:
            _, _, qid, key, payload = heapq.heappop(self._late)
            out.append(fx.Answer(qid, key, payload))
            self.served += 1
        return out

    def _fault_time(self, now: float) -> float:
        """The time faults follow: the simulated one robots send, or the core's."""
        return self._sim_now if self.sim_clock else now

    # -- fault commands --------------------------------------------------------------------

    def _received(self, msg: fx.Received, now: float) -> list:
        try:
            report = msg.key == self.keys.report
            env = self.auth.open(msg.key, msg.payload, expect=p.Report if report else p.Fault,
                                 sender="coordinator" if report else None)
            if env is None:
                return []  # the network delivered it twice
            if report:
                # The mission is over (finished or aborted): nobody will read a sensor again.
                # The sensors end, as the coordinator does (before, they ran until stopped).
                return [fx.info("the mission's report is published: stopping"), *self._stop()]
            return self._command(env.msg, now)
        except ProtocolError as err:
            return self._reject(err, msg.key)

    def _command(self, msg: p.Fault, now: float) -> list:
        if msg.target != FAULT_TARGET:
            raise ProtocolError("fault", f"target {msg.target!r} is not {FAULT_TARGET!r}")
        if msg.action == "clear":
            self.faults.clear()
            return [fx.warning("sensor faults cleared")]
        if msg.action == "sensor":
            try:
                fault = SensorFault.from_params(msg.params)
                check_rooms([fault], self.rooms)
            except ConfigError as err:
                raise ProtocolError("fault", str(err)) from None
            self.faults.add(fault, self._fault_time(now))
            return [fx.warning(f"sensor fault installed: {fault}")]
        if msg.action == "kill":  # `qlacs fault kill:sensors` from another host
            return [fx.Crash()]
        raise ProtocolError("fault", f"action {msg.action!r} is not for the sensors "
                            "(use sensor, clear or kill)")

    def _reject(self, err: ProtocolError, key: str) -> list:
        """Count a rejected message; log the first of each kind only."""
        line = self._tally.add(err, key)
        return [fx.warning(line)] if line else []

    @property
    def rejected(self) -> dict[str, int]:
        """The messages this core rejected, per kind."""
        return self._tally.counts

    # -- the end ---------------------------------------------------------------------------

    def _stop(self) -> list:
        """End every query still waiting for its late reply, say what was done, exit."""
        actions: list = [fx.Decline(qid) for _, _, qid, _, _ in sorted(self._late)]
        self._late.clear()
        counts = {**self.rejected, **(self.refused() if self.refused else {})}
        actions += [fx.info(f"sensors stopped after {self.served} readings; rejected messages: "
                            f"{counts or 'none'}"), fx.Exit(0)]
        return actions
