"""A robot's durable store (issue 15): what it must not lose in a restart, as actions (a mixin
of `RobotCore`, before `Duties`, whose `housekeeping` and `publish_state` it wraps). Sans-IO:
the core emits `Persist` actions (``put`` and ``drop`` of named records) and the shell applies
them to `robot_agent.store.RobotStore` (a SQLite file; in memory in the simulator, which
keeps it across a restart as it keeps the coordinator's store) before anything else of the
same batch leaves. On restart the shell reads the records and the core is given them
(`RobotCore(stored=...)`), and `restore` takes them back before the core starts.

Records: ``plan`` (the plan we follow, as it came), ``progress`` (where we are on it: path,
step, cost, rooms inspected and ignored, our Q-values), ``own/STEP/ROOM`` (each of our
results the store has not acknowledged, to be sent again) and ``held/ROBOT/ROOM`` (the
results we carry for others, as they were signed: `forward`). Records are written when they
change, looked at after every decision (`publish_state`) and every step (`housekeeping`), so
a result is kept before anything that says it was inspected leaves. What a restarted robot
does with them: it follows its plan on from where it was, re-sends its unacknowledged results
and hands on what it carries. (A robot counted dead meanwhile is recalled as ever, and hands over.)
"""

from __future__ import annotations

import msgpack

from qlacs_kernel import codec
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ProtocolError

PLAN, PROGRESS, OWN, HELD = "plan", "progress", "own/", "held/"


class Durable:
    """The durable store of `RobotCore` (a mixin: it shares the core's state)."""

    def __init__(self, stored: dict[str, bytes] | None) -> None:
        self.restored = dict(stored or {})  # what the store held when we started
        self._kept: set[str] = set()  # the own/ and held/ records written
        self._kept_mark: tuple | None = None  # what the progress record was written for
        self._seen_own: tuple = ()  # what `keep` last looked at: our results, by identity,
        self._seen_held: dict[str, dict[str, bytes]] = {}  # and a copy of what we carried
        self._kept_plan: bytes | None = None
        self._codec = codec.Encoder(self.s.robot)  # records only: unsigned, its own sequence

    # -- writing ----------------------------------------------------------------------------

    def housekeeping(self, now: float) -> None:
        super().housekeeping(now)
        self.keep()

    def publish_state(self, now: float) -> None:
        super().publish_state(now)
        self.keep()

    def keep(self) -> None:
        """Persist what changed since the last call (cheaply: this runs at every step)."""
        if self.plan_payload is not None and self.plan_payload is not self._kept_plan:
            self._kept_plan = self.plan_payload
            self._put(PLAN, self.plan_payload)
        r = self.run
        # The Q-values change only with a decision, and a decision moves one of these on.
        mark = (len(r.path), r.step, r.cost, len(r.inspected), len(r.ignored), self.entrance)
        if self._kept_mark != mark:
            self._kept_mark = mark
            self._put(PROGRESS, msgpack.packb((r.path, r.step, r.cost, r.inspected, r.ignored,
                                               self.entrance, self.brain.table.q)))
        # Our results by identity; what we carry as it was when last looked at (the same
        # payloads compare by identity). Compared first at C speed: most steps change
        # neither. (Others' re-sends are new envelopes of the same result: a new payload for
        # a room we carried already is looked at below, and writes nothing.)
        ids = tuple(map(id, r.unacked.values()))
        if ids == self._seen_own and self.held == self._seen_held:
            return
        self._seen_own = ids
        self._seen_held = {rid: dict(rooms) for rid, rooms in self.held.items()}
        own = {f"{OWN}{msg.step}/{room}": msg for room, msg in r.unacked.items()}
        want = set(own)
        want.update(f"{HELD}{rid}/{room}" for rid, rooms in self.held.items() for room in rooms)
        if want == self._kept:
            return
        for name in sorted(self._kept - want):
            self.out.actions.append(fx.Persist("drop", (name,)))
        for name in sorted(want - self._kept):
            if name.startswith(OWN):
                self._put(name, self._codec.encode(own[name], 0.0))
            else:
                rid, _, room = name[len(HELD):].partition("/")
                self._put(name, self.held[rid][room])
        self._kept = want

    def _put(self, name: str, value: bytes) -> None:
        self.out.actions.append(fx.Persist("put", (name, bytes(value))))

    # -- reading, on restart ----------------------------------------------------------------

    def restore(self, now: float) -> None:
        """Take back what the store held (before `start` goes on): the plan, where we were on
        it, our unacknowledged results and what we carried."""
        got = self.restored
        if PLAN not in got or PROGRESS not in got:
            return
        try:  # everything read before anything is taken: a store is taken whole, or not at all
            path, step, cost, inspected, ignored, entrance, q = msgpack.unpackb(
                got[PROGRESS], strict_map_key=False)
            plan = self.auth.open(self.keys.plan, got[PLAN], expect=p.Plan, fresh=False).msg
            own = [p.decode(value, expect=p.RoomInspected, sender=self.s.robot).msg
                   for name, value in sorted(got.items()) if name.startswith(OWN)]
            q = {str(room): {str(a): float(v) for a, v in acts.items()} for room, acts in
                 q.items()}
        except (ProtocolError, ValueError, TypeError, AttributeError) as err:
            self.error(f"this robot's store is unreadable ({err}): starting afresh")
            return
        r, b = self.run, self.brain
        r.path, r.step, r.cost = list(path), int(step), float(cost)
        r.inspected, r.ignored = list(inspected), list(ignored)
        self.entrance = entrance
        self.adopt(plan, got[PLAN], now)
        b.table.q = q
        b.heard_progress(self.s.robot, r.step)
        for msg in own:
            r.unacked[msg.room] = msg
            b.heard_inspection(msg)
        for room in r.inspected:
            b.heard_result(room)
            b.heard_q(self.s.robot, room, max(b.table.q.get(room, {}).values(), default=0.0),
                      inspected=True)
            if room not in r.unacked:
                b.heard_stored([room], self.s.robot)
        carried = 0
        for name, value in got.items():
            if name.startswith(HELD):
                rid, _, room = name[len(HELD):].partition("/")
                self.held.setdefault(rid, {})[room] = value
                carried += 1
        self.warn(f"restarted: taken back from this robot's store the plan (epoch "
                  f"{plan.epoch}), step {r.step}, {len(r.inspected)} room(s) inspected "
                  f"({len(r.unacked)} not acknowledged yet), {carried} result(s) carried for "
                  "others")

