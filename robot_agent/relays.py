"""Relay radios a robot drops on its way (``--comms visibility:relays=K``, issue 15): the
robot's core decides and announces each drop, so that what the coordinator reports, what
`qlacs replay` rebuilds and what `qlacs status` shows are the robot's own word (a mixin of
`RobotCore`: it shares the core's state).

The rule is `qlacs_kernel.comms.drop_relay`'s: going from room A to room B, drop one in A
when A is in contact with base through the fixed radios, B is not, and B hears A. The fixed
radios a robot goes by are the relays it knows of: its own and those it heard announced
(`RelayDropped`); a robot out of contact when another dropped one may drop one more than
needed, as a real one would. The radio model needs the mine, which the robot builds from the
first plan (`RobotCore.mine`); before a plan, and under ``--comms full`` or relays=0, nothing
here acts and nothing is sent.
"""

from __future__ import annotations

from qlacs_kernel import protocol as p
from qlacs_kernel.comms import Radios, drop_relay, parse_comms


class Relays:
    """Relay drops of `RobotCore` (a mixin)."""

    def __init__(self) -> None:
        comms = parse_comms(self.s.comms)
        self.relays_left = 0 if comms.full else comms.relays
        self.relay_rooms: list[str] = []  # relays we know of (ours and heard), in order
        self._relay_range = comms.max_cost
        self._radios: Radios | None = None
        self._reach: tuple[tuple[str, ...], dict[str, bool]] = ((), {})  # relays -> room -> ok

    def radios(self) -> Radios:
        if self._radios is None:
            self._radios = Radios(self.mine, self._relay_range)
        return self._radios

    def reach(self, room: str) -> bool:
        """Whether a radio in `room` is in contact with base through the fixed radios we know
        of (base and the relays): once per room while the relays we know stay the same."""
        known = tuple(self.relay_rooms)
        if self._reach[0] != known:
            self._reach = (known, {})
        cache = self._reach[1]
        if room not in cache:
            cache[room] = self.radios().reaches_base(room, known)
        return cache[room]

    def leaving(self, here: str, there: str, now: float) -> None:
        """We go from `here` to `there`: drop a relay in `here` if the rule says so, and
        announce it."""
        if self.relays_left <= 0 or self.mine is None:
            return
        if not drop_relay(self.radios(), self.relay_rooms, here, there, self.relays_left):
            return
        self.relays_left -= 1
        self.relay_rooms.append(here)
        self.info(f"dropped a relay in {here} ({self.relays_left} left): {there} is out of "
                  "range of base")
        self.out.send(self.keys.robot_event(self.s.robot), p.RelayDropped(
            robot=self.s.robot, room=here, left=self.relays_left,
            at=self.out.wall0 + now, t=self.t()), now)

    def heard_relay(self, msg: p.RelayDropped) -> None:
        if msg.room not in self.relay_rooms:
            self.relay_rooms.append(msg.room)
