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
- Two results for a room from different robots, neither a re-inspection nor of a robot whose
  sensor is not trusted, whose readings of a kind both trusted disagree beyond tolerance make
  the room *disputed* (`Dispute`): two instruments cannot both be right, and nothing tells which
  is wrong, so neither robot is suspect yet and both results are kept. (Readings, not verdicts:
  two verdicts that differ on readings within tolerance are a reading near a limit, which a
  third instrument of the same accuracy does not settle; the worse of them stands.) The room
  awaits re-inspection by a robot that is neither disputant; the first result of such a robot
  decides it, and each disputant whose reading disagrees with that one becomes suspect. Who may
  re-inspect it is `third_robots`, the one rule the re-plan and the robots share.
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
class Dispute:
    """Two robots' results for one room that cannot both be right, and who settled it."""

    robots: tuple[str, str]  # the disputants, in the order their results came
    why: str  # what they read, e.g. "R1 read methane CH4 0.12 %, R2 2 %"
    decider: str | None = None  # the third robot whose result decides the room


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
        self.disputes: dict[str, Dispute] = {}  # room -> what its own results dispute
        self._heard_disputes: dict[str, tuple[str, ...]] = {}  # from commits and acks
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
        self._settle(room, recs)
        return True

    def _settle(self, room: str, recs: list[Result]) -> None:
        """What the room's results say of each other, in the order they came. A re-inspection
        (a robot said so, or the first result was not trusted) makes each other robot whose
        reading disagrees with it suspect (it may come first: the network reorders). Two
        results that disagree otherwise are a dispute, which the next result of a third robot
        decides. Suspicions only grow, so settling again after each result is safe."""
        first = recs[0]
        self.disputes.pop(room, None)
        decider: Result | None = first if first.recheck else None
        dispute: Dispute | None = None
        for later in recs[1:]:
            if later.robot == first.robot:
                continue
            if decider is not None:
                if not later.recheck:
                    self._compare(room, later, decider)
                continue
            if dispute is not None:
                if later.robot in dispute.robots:
                    continue
                for x in recs:
                    if x.robot in dispute.robots:
                        self._compare(room, x, later)
                dispute = Dispute(dispute.robots, dispute.why, later.robot)
                break
            if later.recheck or self.untrusted(first):
                self._compare(room, first, later)
                decider = later
                continue
            apart = self._apart(first, later)
            if apart:
                dispute = Dispute((first.robot, later.robot), "; ".join(apart))
        if dispute is not None:
            self.disputes[room] = dispute

    def _apart(self, a: Result, b: Result) -> list[str]:
        """The readings of kinds both robots trusted on which `a` and `b` cannot both be
        right, as the report says them."""
        doubt = set(self.untrusted(a)) | set(self.untrusted(b))
        out = []
        for name, x in a.readings.items():
            y = b.readings.get(name)
            if x is None or y is None or name not in READINGS or READINGS[name].sensor in doubt:
                continue
            if disagree(name, x, y):
                spec = READINGS[name]
                out.append(f"{a.robot} read {spec.label} {x:.4g} {spec.unit}, {b.robot} "
                           f"{y:.4g} {spec.unit}")
        return out

    def merge(self, suspect: Mapping[str, Mapping[str, int]], pending: Iterable[str],
              rechecked: Iterable[str], disputed: Mapping[str, Iterable[str]] | None = None,
              *, by: str) -> bool:
        """What another robot knew when it committed to a re-plan (`export`), or what the
        coordinator holds disputed; returns whether any of it was news."""
        before = self._news()
        for robot, kinds in suspect.items():
            for kind, step in kinds.items():
                if kind in SENSOR_KINDS:
                    self._suspect(robot, kind, Suspicion(int(step), "", f"reported by {by}"))
        self._pending.update(pending)
        self._rechecked.update(rechecked)
        for room, robots in (disputed or {}).items():
            heard = tuple(sorted({*self._heard_disputes.get(room, ()), *robots}, key=natural_key))
            if heard != self._heard_disputes.get(room):
                self._heard_disputes[room] = heard
        if self._news() != before:
            self._memo = self._memo_rechecked = None  # (`_suspect` drops it for a new suspicion)
            return True
        return False

    def _news(self) -> tuple[int, ...]:
        """What `merge` may add to, counted (every addition grows one count)."""
        return (len(self._pending), len(self._rechecked), sum(map(len, self.suspect.values())),
                sum(map(len, self._heard_disputes.values())))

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

    def export(self) -> tuple[dict[str, dict[str, int]], list[str], list[str],
                              dict[str, list[str]]]:
        """(suspects: robot -> kind -> step, rooms awaiting re-inspection, rooms re-inspected,
        rooms disputed and not decided -> their disputants), for a re-plan commit."""
        suspect = {r: {k: s.step for k, s in kinds.items()} for r, kinds in self.suspect.items()}
        disputed = {room: list(robots) for room, robots in self.disputed().items()}
        return suspect, self.pending(), sorted(self.rechecked(), key=natural_key), disputed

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

    def would_dispute(self, room: str, r: Result) -> bool:
        """Whether `r`, not taken in yet, would make `room` disputed with its first result."""
        recs = self.results.get(room, [])
        if r.recheck or not recs or any(x.robot == r.robot for x in recs) or recs[0].recheck:
            return False
        return not self.untrusted(recs[0]) and bool(self._apart(recs[0], r))

    def disputants(self, room: str) -> tuple[str, ...]:
        """The robots whose results dispute `room` (as we hold them, or as commits said),
        until a third robot's result decides it; () if none."""
        d = self.disputes.get(room)
        if d is not None and d.decider is not None:
            return ()
        own = d.robots if d is not None else ()
        heard = self._heard_disputes.get(room, ())
        if not heard:
            return own
        return tuple(sorted({*own, *heard}, key=natural_key))

    def disputed(self) -> dict[str, tuple[str, ...]]:
        """Rooms awaiting re-inspection because they are disputed -> their disputants."""
        pending = self.pending_set()
        if not pending or not (self.disputes or self._heard_disputes):
            return {}
        out = {room: self.disputants(room) for room in pending}
        return {room: robots for room, robots in out.items() if robots}

    def reinspected(self, room: str) -> bool:
        """A re-inspection of the room is in: a robot said so, or the first result was not
        trusted and another robot's came after it, or a third robot's decided a dispute."""
        recs = self.results.get(room, [])
        d = self.disputes.get(room)
        return any(x.recheck for x in recs) or (d is not None and d.decider is not None) or (
            bool(recs) and bool(self.untrusted(recs[0]))
            and any(x.robot != recs[0].robot for x in recs))

    def rechecked(self) -> set[str]:
        if self._memo_rechecked is None:
            self._memo_rechecked = frozenset(self._rechecked | {
                room for room in self.results if self.reinspected(room)})
        return set(self._memo_rechecked)

    def pending(self) -> list[str]:
        """Rooms awaiting re-inspection by another robot: every result in is not trusted, or
        the room is disputed."""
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
            if not self.suspect and not self._pending and not self.disputes:
                pending: list[str] = []  # a result not trusted always makes its robot suspect
            else:
                own = {room for room, recs in self.results.items()
                       if all(self.untrusted(x) for x in recs)}
                own |= {room for room, d in self.disputes.items() if d.decider is None}
                pending = sorted((own | self._pending) - self.rechecked(), key=natural_key)
            self._memo = (tuple(pending), frozenset(pending))
        return self._memo

    def counting(self, room: str) -> list[Result]:
        """The results that decide the room: the re-inspection's once there is one (a
        dispute's: the third robot's), else all of them (a dispute's: both)."""
        recs = self.results.get(room, [])
        d = self.disputes.get(room)
        if d is not None and d.decider is not None:
            return [x for x in recs if x.robot == d.decider]
        rechecks = [x for x in recs if x.recheck]
        if rechecks:
            return rechecks
        if self.reinspected(room):
            return [x for x in recs if x.robot != recs[0].robot]
        return list(recs)


def third_robots(healthy: Iterable[str], disputed: Mapping[str, Iterable[str]]
                 ) -> tuple[set[str], set[str]]:
    """Who re-inspects disputed rooms: (the robots that may plan a round, the disputed rooms it
    may give them). The re-planner splits rooms among robots without saying which robot takes
    which, so a disputant cannot be kept off one room only: while a healthy robot that disputes
    no room lives, the disputants plan nothing (they walk out, as suspect robots do) and the
    others take every disputed room. Otherwise every healthy robot plans and no disputed room
    is planned: it stays disputed, with the worse verdict (never safe). Deterministic in its
    arguments (a round's commits)."""
    healthy = set(healthy)
    disputants = {r for robots in disputed.values() for r in robots}
    third = healthy - disputants
    if third:
        return third, set(disputed)
    return healthy, set()
