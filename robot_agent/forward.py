"""Store and forward, robot to robot (issue 15): under ``--comms visibility`` (the carry
policy) a robot carries the results of others toward base (a mixin of `RobotCore`, before
`Duties`, whose `_relay` it wraps).

Under ``--comms full``, and visibility with ``policy=recall``, nothing here acts (every
process hears every other: a live robot's own re-sends reach the store, and only dead
robots' results are relayed, as before). Under the carry policy:

- What we hear we keep. Every result another robot sends, its re-sends included, is held
  (`RobotCore.held`, as it always was) until the store acknowledges it; so is every result
  a relay carries to us (`take_relay`): the relay's inner messages are the original robot's,
  signed by it for its own key, and are checked as such (`Auth.check`) and against its plan
  (`claims.on_walk`), never re-signed. A forwarder cannot speak for anyone: it can only pass
  on, or not, what they said.
- What we hold we hand on at each contact. The results of robots not in contact with us now
  (`up`) go out as `ResultRelay` every `RESEND_S` while base hears us (the coordinator's
  token is up), and once whenever another robot's token comes up (a meeting out there: it
  may reach base before we do). The store's acknowledgement ends the carrying (`Hearing`
  drops what an `Ack` lists).
- What a relay tells us we learn, as if we had heard its robot: its rooms count inspected
  (inspected sets merge on contact and only grow).
"""

from __future__ import annotations

from qlacs_kernel import claims
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError
from robot_agent.state import FINAL


class Forward:
    """Store and forward of `RobotCore` (a mixin before `Duties`: it shares the core's
    state)."""

    def __init__(self) -> None:
        self._meeting = False  # a robot's token came up since the last relay

    def met(self, rid: str) -> None:
        """`rid`'s token came up: out there, a meeting; hand on what we carry at once."""
        if self.carry:
            self._meeting = True
            self._last_relay = -1e18

    def take_relay(self, msg: p.ResultRelay, now: float) -> None:
        """Keep (and learn) the results a relay brings, each checked as its own robot's."""
        if not self.carry or msg.of == self.s.robot:
            return  # our own results we keep ourselves
        home = self.keys.robot_event(msg.of)
        for one in msg.results:
            try:
                env = p.decode(one, expect=p.RoomInspected, sender=msg.of)
                self.auth.check(home, env)
                inner = env.msg
                if not claims.on_walk(self.walks.get(msg.of, []), inner.room, inner.step):
                    continue  # for a plan we do not hold yet: its carrier keeps it
                rooms = self.held.setdefault(msg.of, {})
                if inner.room in rooms or inner.room in self.brain.stored:
                    continue  # carried already, or at base
                rooms[inner.room] = bytes(one)
                self._learn(inner, now)
            except ProtocolError as err:
                self.reject(err, home)

    def _relay(self, now: float) -> None:
        if not self.carry:
            super()._relay(now)
            return
        self._last_relay = now
        meeting, self._meeting = self._meeting, False
        if not (self.coordinator_up or meeting):
            return  # nobody to hand on to: the next meeting, or base, will do
        b = self.brain
        for rid, rooms in sorted(self.held.items()):
            if rooms and (rid in b.dead or self.phase == FINAL or rid not in self.up):
                self.out.send(self.keys.robot_event(self.s.robot), p.ResultRelay(
                    robot=self.s.robot, of=rid, results=list(rooms.values())), now)

    def relay_wake(self) -> float | None:
        """When the next relay is due, if any (under visibility: while base hears us)."""
        if not self.carry:
            return None
        if self.coordinator_up and any(
                rooms and rid not in self.up for rid, rooms in self.held.items()):
            return self._last_relay + self.resend_s
        return None
