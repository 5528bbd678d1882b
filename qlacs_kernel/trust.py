"""Which inspections can be trusted, whose sensors are suspect, which rooms wait for a second
robot. Pure bookkeeping over the results as they are heard; the coordinator and every robot keep
one, so the same rules decide everywhere (docs/decisions.md, "Sensors are carried by robots").

- A result is *not trusted* for a sensor kind when the robot's sensor of that kind failed its
  checks in that inspection (a failed bump test, or samples no healthy instrument gives: stuck,
  spike, NaN, out of range), or when the robot was already suspect for that kind. Silence and a
  reading too close to a limit to call are merely ambiguous: the instrument worked, or the link
  did not; the room is inconclusive but no other robot is sent.
- A robot is *suspect* for a kind from the first inspection in which its sensor of that kind
  failed its checks, or whose reading disagreed with another robot's re-inspection of the same
  room beyond what two healthy instruments can differ (`hazards.disagree`). Its later readings
  of that kind (a larger step of its route) are not trusted.
- A room whose results are all not trusted *awaits re-inspection* until a result from another
  robot comes: that one decides (it is never re-inspected a third time). A robot says it
  re-inspects (`Result.recheck`), so the coordinator knows whichever result reaches it first.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from qlacs_kernel.hazards import READINGS, disagree
from qlacs_kernel.keys import SENSOR_KINDS, natural_key

#: What a kind's sensor is called in the reports.
SENSOR_NAMES = {"rc": "roof sensor", "tg": "gas sensor"}


@dataclass(frozen=True, slots=True)
class Result:
    """One robot's inspection of a room, as far as trust goes."""

    robot: str
    step: int  # the visit of its route (steps only grow along a robot's walk)
    readings: Mapping[str, float | None]
    untrusted: tuple[str, ...] = ()  # the kinds the robot itself did not trust
    recheck: bool = False  # the robot re-inspected the room (it awaited a re-inspection)


@dataclass(frozen=True, slots=True)
class Suspicion:
    """Since when (the step of its route) and why a robot's sensor of one kind is suspect."""

    step: int
    room: str
    why: str


class Trust:
    def __init__(self) -> None:
        self.results: dict[str, list[Result]] = {}
        self.suspect: dict[str, dict[str, Suspicion]] = {}
        self._pending: set[str] = set()  # known from others (re-plan commits) only
        self._rechecked: set[str] = set()
        #: `pending` and `rechecked` as last computed; every change above drops them. A robot
        #: asks after every event it handles, and the answer changes only with a result.
        self._memo: tuple[tuple[str, ...], frozenset[str]] | None = None
        self._memo_rechecked: frozenset[str] | None = None

    # -- learning ----------------------------------------------------------------------------

    def add(self, room: str, r: Result) -> bool:
        """Take one result in (a repeat of a robot's result for a room is ignored)."""
        recs = self.results.setdefault(room, [])
        same = next((i for i, x in enumerate(recs) if x.robot == r.robot), None)
        if same is not None and (recs[same].readings or not r.readings):
            return False
        self._memo = self._memo_rechecked = None
        if same is not None:
            recs[same] = r  # the result itself, after what the robot's state said of it
        else:
            recs.append(r)
        for kind in r.untrusted:
            self._suspect(r.robot, kind, Suspicion(
                r.step, room, f"its {SENSOR_NAMES[kind]} failed its checks in {room}"))
        first = recs[0]
        for later in recs[1:]:
            if later.robot != first.robot:
                self._compare(room, first, later)
        return True

    def merge(self, suspect: Mapping[str, Mapping[str, int]], pending: Iterable[str],
              rechecked: Iterable[str], by: str) -> None:
        """What another robot knew when it committed to a re-plan (`export`)."""
        for robot, kinds in suspect.items():
            for kind, step in kinds.items():
                if kind in SENSOR_KINDS:
                    self._suspect(robot, kind, Suspicion(int(step), "", f"reported by {by}"))
        n = len(self._pending) + len(self._rechecked)
        self._pending.update(pending)
        self._rechecked.update(rechecked)
        if len(self._pending) + len(self._rechecked) != n:
            self._memo = self._memo_rechecked = None  # (`_suspect` drops it for a new suspicion)

    def heard_state(self, robot: str, untrusted: Mapping[str, Mapping[str, int]],
                    rechecked: Mapping[str, int]) -> None:
        """What a robot's state says of its own results (`state_of`): it may come before the
        results themselves (another subscription), which then replace these."""
        for room, kinds in untrusted.items():
            self.add(room, Result(robot, min(kinds.values(), default=0), {}, tuple(kinds)))
        for room, step in rechecked.items():
            self.add(room, Result(robot, step, {}, recheck=True))

    def state_of(self, robot: str) -> dict[str, dict]:
        """`robot`'s results, for its state: room -> kind not trusted -> step; room -> step of
        each re-inspection."""
        mine = [(room, x) for room, recs in self.results.items() for x in recs
                if x.robot == robot]
        return {"untrusted": {room: {k: r.step for k in r.untrusted}
                              for room, r in mine if r.untrusted},
                "rechecked": {room: r.step for room, r in mine if r.recheck}}

    def export(self) -> tuple[dict[str, dict[str, int]], list[str], list[str]]:
        """(suspects: robot -> kind -> step, rooms awaiting re-inspection, rooms re-inspected),
        for a re-plan commit."""
        suspect = {r: {k: s.step for k, s in kinds.items()} for r, kinds in self.suspect.items()}
        return suspect, self.pending(), sorted(self.rechecked(), key=natural_key)

    def _suspect(self, robot: str, kind: str, s: Suspicion) -> None:
        kinds = self.suspect.setdefault(robot, {})
        if kind not in kinds or s.step < kinds[kind].step:
            kinds[kind] = s
            self._memo = self._memo_rechecked = None

    def _compare(self, room: str, first: Result, later: Result) -> None:
        """A re-inspection that disagrees with the first beyond tolerance makes the first
        robot suspect for that kind."""
        for name, a in first.readings.items():
            b = later.readings.get(name)
            if a is None or b is None or name not in READINGS:
                continue
            if disagree(name, a, b):
                spec = READINGS[name]
                self._suspect(first.robot, spec.sensor, Suspicion(
                    first.step, room, f"its {SENSOR_NAMES[spec.sensor]} read {spec.label} "
                    f"{a:.4g} {spec.unit} in {room}, {later.robot}'s re-inspection "
                    f"{b:.4g} {spec.unit}"))

    # -- questions -----------------------------------------------------------------------------

    def untrusted(self, r: Result) -> list[str]:
        """The kinds of `r`'s readings that cannot be trusted."""
        since = self.suspect.get(r.robot, {})
        return [k for k in SENSOR_KINDS
                if k in r.untrusted or (k in since and since[k].step < r.step)]

    def is_suspect(self, robot: str) -> bool:
        return bool(self.suspect.get(robot))

    def reinspected(self, room: str) -> bool:
        """A re-inspection of the room is in: a robot said so, or the first result was not
        trusted and another robot's came after it."""
        recs = self.results.get(room, [])
        return any(x.recheck for x in recs) or (bool(recs) and bool(self.untrusted(recs[0]))
                                                and any(x.robot != recs[0].robot for x in recs))

    def rechecked(self) -> set[str]:
        if self._memo_rechecked is None:
            self._memo_rechecked = frozenset(self._rechecked | {
                room for room in self.results if self.reinspected(room)})
        return set(self._memo_rechecked)

    def pending(self) -> list[str]:
        """Rooms awaiting re-inspection by another robot: every result in is not trusted."""
        return list(self._answers()[0])

    def awaits(self, room: str) -> bool:
        """Whether `room` is `pending`."""
        return room in self._answers()[1]

    def pending_set(self) -> frozenset[str]:
        """`pending` as a set."""
        return self._answers()[1]

    def _answers(self) -> tuple[tuple[str, ...], frozenset[str]]:
        """(pending in order, pending), computed once per change."""
        if self._memo is None:
            if not self.suspect and not self._pending:
                pending: list[str] = []  # a result not trusted always makes its robot suspect
            else:
                own = {room for room, recs in self.results.items()
                       if all(self.untrusted(x) for x in recs)}
                pending = sorted((own | self._pending) - self.rechecked(), key=natural_key)
            self._memo = (tuple(pending), frozenset(pending))
        return self._memo

    def counting(self, room: str) -> list[Result]:
        """The results that decide the room: the re-inspection's once there is one, else all
        of them."""
        recs = self.results.get(room, [])
        rechecks = [x for x in recs if x.recheck]
        if rechecks:
            return rechecks
        if self.reinspected(room):
            return [x for x in recs if x.robot != recs[0].robot]
        return list(recs)
