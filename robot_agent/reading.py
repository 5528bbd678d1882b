"""A robot reading a room's sensors through the bus, as part of its core: both sensors asked
at once, each asked again until its readings are trusted or its attempts are spent
(`sensing.SensorRead`). How long a query waits follows the replies' round trips
(`reply_timeout`), from the configured timeout up to a lease. A sensor that stays silent makes
the robot ask whether anyone answers at all (the coordinator's or any robot's plan queryable,
within a lease): if no one does, the link is cut, and the robot decides nothing until it is
back in contact."""

from __future__ import annotations

from dataclasses import dataclass, field

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.keys import SENSOR_KINDS
from qlacs_kernel.reply_timeout import ReplyTimeout
from robot_agent.sensing import SensorRead, room_reading


@dataclass
class _Read:
    step: int
    room: str
    cost: float
    reads: dict[str, SensorRead]
    pending: dict[str, tuple[str, float]] = field(default_factory=dict)  # tag -> (kind, asked)
    found: dict[str, p.SensorReading] = field(default_factory=dict)  # tag -> first valid reply
    silent: set[str] = field(default_factory=set)  # kinds waiting for the contact probe


class Reading:
    """The ``read`` phase of `RobotCore` (a mixin: it shares the core's state)."""

    def __init__(self) -> None:
        self.reading: _Read | None = None
        floor = self.s.sensor_timeout_s
        self.sensor_wait = ReplyTimeout(floor, max(floor, self.s.lease_ms / 1000.0))

    def start_reading(self, step: int, room: str, now: float) -> None:
        cost = self.brain.route[step][1]
        self.reading = _Read(step, room, cost, {k: SensorRead(room, k, self.s.sensor_attempts)
                                                for k in SENSOR_KINDS})
        for kind in SENSOR_KINDS:
            self._ask_sensor(kind, now)

    def abort_reading(self) -> None:
        """The readings may be stale and the room may no longer be ours (we were frozen or are
        cut off): decided again once we know."""
        if self.reading is not None:
            self.reading = None
            self.phase = "decide"

    def _ask_sensor(self, kind: str, now: float) -> None:
        rd = self.reading
        # Who asks (the sensors apply a fault of this robot's own sensor to its queries), and on
        # the simulated clock the time now: the sensors use it for faults that change with
        # time (a drift).
        params = (("robot", self.s.robot),) + ((("t", repr(self.sim_now)),) if self.sim else ())
        tag = self.ask("sensor", self.keys.sensor(rd.room, kind), self.sensor_wait.timeout,
                       params)
        rd.pending[tag] = (kind, now)

    def on_reply(self, what: str, ev: fx.Reply, now: float) -> None:
        if what != "sensor":
            self.recovery_reply(what, ev)
            return
        rd = self.reading
        if rd is None or ev.tag not in rd.pending or ev.payload is None or ev.tag in rd.found:
            return
        kind, asked = rd.pending[ev.tag]
        try:
            msg = self.auth.open(ev.key, ev.payload, expect=p.SensorReading, fresh=False).msg
        except ProtocolError as err:
            self.reject(err, self.keys.sensor(rd.room, kind))
            return
        if msg.room == rd.room and msg.kind == kind:
            rd.found[ev.tag] = msg
            self.sensor_wait.sample(now - asked)

    def on_done(self, what: str, tag: str, now: float) -> None:
        if what != "sensor":
            self.recovery_done(what, tag, now)
            return
        rd = self.reading
        if rd is None or tag not in rd.pending:
            return
        kind, asked = rd.pending.pop(tag)
        found = rd.found.pop(tag, None)
        rd.reads[kind].take(found)
        if found is None:
            self.sensor_wait.silent()
            self.warn(f"sensor {kind} in {rd.room}: no valid reply within {now - asked:.1f} s")
            rd.silent.add(kind)
            self.probe("read", now)
            return
        self._next(kind, now)

    def contact_for_reading(self, answered: bool, now: float) -> None:
        """The probe a silent sensor started has its answer."""
        rd = self.reading
        if rd is None:
            return
        if not answered:
            # Neither the sensors nor the coordinator: our link is cut, and the others will
            # soon count us dead and take our rooms. Decide nothing until they are back;
            # then, as after a freeze, find out whether this room is still ours.
            kinds = ", ".join(sorted(rd.silent))
            self.enter_cut_off(f"sensor {kinds} in {rd.room} did not answer", now)
            self.abort_reading()
            return
        silent, rd.silent = rd.silent, set()
        for kind in sorted(silent):
            self._next(kind, now)

    def _next(self, kind: str, now: float) -> None:
        rd = self.reading
        if rd is None:
            return  # finished by the kind before
        if not rd.reads[kind].done:
            self._ask_sensor(kind, now)
        elif not rd.pending and not rd.silent and all(r.done for r in rd.reads.values()):
            self.reading = None
            suspect = {k: s.why for k, s in self.brain.trust.suspect.get(self.s.robot, {}).items()}
            self.inspected(rd.step, rd.room, rd.cost,
                           room_reading(rd.reads.values(), suspect=suspect), now)
