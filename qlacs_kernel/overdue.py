"""When a robot out of contact is suspected (issue 15): only once it is overdue. Pure (no I/O,
no clock: the time is passed in).

Under ``--comms full`` a vanished liveliness token is a death, as it always was. Under
``--comms visibility`` it is the normal case (a robot round a corner), so the token says
nothing: a robot out of contact is suspected only when its plan says it should be back. Its
plan is public, so every robot and the coordinator compute the same time from it:

    due = plan.made_at + FACTOR x (cost of its walk from where the plan starts it) x time scale
          + READ_ALLOWANCE x (rooms on that walk) + MARGIN

that is, when its planned walk would have brought it back to the outside (the base station,
always in contact), with slack for what the plan does not count: sensor readings (each room's
as long as they take when every attempt times out: a robot with a failing sensor is slow, not
dead; found by the campaigns, where such robots were counted overdue), waits for another
robot's earlier visit of a room, a re-plan round. A robot is overdue when it is out of
contact now, `due` has passed, and it has not been heard from for a MARGIN either (one heard
late in its walk is alive). Only then are its unreported rooms re-planned, by the rounds that
re-plan a dead robot's rooms.

Earlier by the robot's own word (`next_contact`, `promised`, `away_due`): a walk may come
back into contact before its end, near base or near a relay. Each state a robot publishes
says how far it would travel, and how many rooms it would read, before it is back in contact
with base through the fixed radios it knows, were it to lose contact anywhere in the next
2 x PROMISE_WINDOW_S of travel. Its observers count it due that much after the state's stamp
(the same factor, allowance and margin) if its token vanished within PROMISE_WINDOW_S of that
stamp (silent longer, it may have gone beyond what it spoke for: the plan's due time alone
holds). Only the robot knows where it is and which plan it follows; from its stamp, every
observer reaches the same instant, as from the plan.

Alive but stuck is overdue too (`stuck`), under every comms model: liveliness is not
progress (RACER's issue #53: a swarm went home early because a stuck drone kept its token, and
its grids). A robot whose token is up but that has decided no further visit of its walk (the
same room, the same failed step) is overdue once `due` has passed and it has made no progress
for a MARGIN; one whose walk is done (in reserve, or before its shutdown), once it has not been
heard from for a MARGIN. Each observer notes when it saw each robot's progress change and
when it heard from it (`Progress`); the
robots and the coordinator see the same messages, so they reach the same time give or take a
message's latency, and a claim of the death is believed by whoever reached it itself.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from qlacs_kernel import defaults


def walk_time(walk: Sequence[Sequence], epoch: int, time_scale: float) -> float:
    """The travel time of a walk of (room, cumulative cost): the whole of it in the first
    plan; from its first visit (the robot's commit point) in a re-plan."""
    if not walk:
        return 0.0
    start = 0.0 if epoch <= 1 else float(walk[0][1])
    return max(float(walk[-1][1]) - start, 0.0) * time_scale


def walk_rooms(walk: Sequence[Sequence], epoch: int) -> int:
    """The rooms a walk may read (each once): the whole of it in the first plan; after its
    first visit (the commit point, where the robot stands) in a re-plan."""
    return len({str(x[0]) for x in walk[(0 if epoch <= 1 else 1):]})


def due_at(made_at: float, walk: Sequence[Sequence], epoch: int, time_scale: float, *,
           factor: float = defaults.OVERDUE_FACTOR,
           margin_s: float = defaults.OVERDUE_MARGIN_S,
           read_s: float = defaults.READ_ALLOWANCE_S) -> float:
    """When a robot that follows `walk` (its route in the plan of `epoch`, made at `made_at`)
    should be back in contact at the latest."""
    return (made_at + factor * walk_time(walk, epoch, time_scale)
            + read_s * walk_rooms(walk, epoch) + margin_s)


def next_contact(walk: Sequence[Sequence], step: int, reach: Callable[[str], bool],
                 window_cost: float) -> tuple[float, int] | None:
    """What a robot that has decided `step` visits of `walk` says of its next contact: the
    travel (cost) and the rooms it may read before it is back in contact at the latest, were
    it to lose contact anywhere within `window_cost` of travel from where it stands.
    `reach(room)`: a radio there is in contact with base through the fixed radios. None: no
    walk. (If every room of the window is in reach, contact is lost only by a death: the
    window's end is the answer.)"""
    n = len(walk)
    if n == 0:
        return None
    here = min(max(step - 1, 0), n - 1)
    start = float(walk[here][1])
    last = here  # the last room within the window, and the one it may be on its way to
    while last + 1 < n and float(walk[last + 1][1]) - start <= window_cost:
        last += 1
    last = min(last + 1, n - 1)
    # The way back from the window's last room out of reach is the latest of all (the first
    # room in reach after a room only moves later with it).
    away = next((i for i in range(last, here - 1, -1) if not reach(str(walk[i][0]))), None)
    back = last if away is None else max(last, next(
        (k for k in range(away + 1, n) if reach(str(walk[k][0]))), n - 1))
    rooms = len({str(x[0]) for x in walk[min(step, back):back + 1]})
    return max(float(walk[back][1]) - start, 0.0), rooms


def promised(said_at: float, cost: float, rooms: int, time_scale: float, *,
             factor: float = defaults.OVERDUE_FACTOR,
             margin_s: float = defaults.OVERDUE_MARGIN_S,
             read_s: float = defaults.READ_ALLOWANCE_S) -> float:
    """When a robot whose state stamped `said_at` said `next_contact` (cost, rooms) should be
    back in contact at the latest: as `due_at`, from then."""
    return said_at + factor * cost * time_scale + read_s * rooms + margin_s


#: A robot's word on its next contact as an observer keeps it: its state's stamp, travel,
#: rooms, and the epoch of the plan it followed then.
Promise = tuple[float, float, int, int]


def promise_of(words: Sequence[float] | None, said_at: float, epoch: int) -> Promise | None:
    """A state's `next_contact` as an observer keeps it; None if it has none, or not two
    finite numbers of 0 or more (then the plan's due time alone holds)."""
    if words is None or len(words) != 2 or not all(0 <= float(x) < math.inf for x in words):
        return None
    return said_at, float(words[0]), int(words[1]), epoch


def away_due(due: float | None, promise: Promise | None, away_since: float, epoch: int,
             time_scale: float, *, window_s: float = defaults.PROMISE_WINDOW_S
             ) -> float | None:
    """The due time of a robot out of contact since `away_since`: its plan's (`due`, from
    the plan of `epoch`), or earlier by its last word (`promise`) if that came within
    `window_s` before its token vanished (further back it may have gone beyond what it spoke
    for) and under a plan no older (it may have taken up the newer one since). Under a newer
    plan than ours its word alone holds: our plan's due time is for a route it left. (Found
    by the simulator: T max=10 run 98, base had not taken the survivor's re-plan and counted
    it overdue by the first plan's due time, long past.)"""
    if promise is None or away_since - promise[0] > window_s or promise[3] < epoch:
        return due
    said = promised(promise[0], promise[1], promise[2], time_scale)
    if promise[3] > epoch:
        return said
    return due if due is None else min(due, said)


def overdue(due: float, last_heard: float, in_contact: bool, now: float, *,
            margin_s: float = defaults.OVERDUE_MARGIN_S) -> bool:
    """Whether a robot is overdue now: out of contact, past its due time, and not heard from
    for `margin_s` (`last_heard`: when it was last heard, e.g. its token vanished)."""
    return not in_contact and now >= due and now >= last_heard + margin_s


def next_check(due: float, last_heard: float, *,
               margin_s: float = defaults.OVERDUE_MARGIN_S) -> float:
    """When `overdue` may first turn true for a robot out of contact (a wake-up time)."""
    return max(due, last_heard + margin_s)


def stuck_margin(lease_ms: int) -> float:
    """How long a robot alive past its due time may show no sign of work before it is stuck:
    OVERDUE_MARGIN_S, longer on a loaded host (`defaults.load_scale`)."""
    return defaults.OVERDUE_MARGIN_S * defaults.load_scale(lease_ms)


def stuck(due: float, since: float, now: float, *,
          margin_s: float = defaults.OVERDUE_MARGIN_S) -> bool:
    """Whether a robot whose token is up is overdue now: past its due time, and no sign of
    work since `since` (`Progress.since`) for `margin_s`. (Its wake-up time is
    `next_check(due, since)`.)"""
    return now >= due and now >= since + margin_s


@dataclass
class Progress:
    """What one observer saw of each robot's work: when its progress (visits of its walk
    decided) last changed, and when it was last heard from at all."""

    seen: dict[str, tuple[int, float]] = field(default_factory=dict)  # robot -> (step, since)
    heard: dict[str, float] = field(default_factory=dict)  # robot -> last message from it

    def heard_from(self, robot: str, now: float) -> None:
        self.heard[robot] = now

    def saw(self, robot: str, step: int, now: float) -> None:
        """`robot` is at `step` now (as far as we know): progress, if that is news."""
        last = self.seen.get(robot)
        if last is None or last[0] != step:
            self.seen[robot] = (step, now)

    def forget(self, robot: str) -> None:
        """`robot` is back in contact after a time we could not hear it: what we saw of its
        work is stale (it may have worked unheard), so it is seen afresh from the next look.
        (Found by the simulator: T max=10 run 985, a robot waiting at the outside was
        counted stuck "since t=1.2 s" by one coming back from deep in the mine.)"""
        self.seen.pop(robot, None)
        self.heard.pop(robot, None)

    def since(self, robot: str, walk_done: bool) -> float | None:
        """When `robot` last showed a sign of work (None: never seen): its progress changed
        or, once its walk is done (in reserve, or on its way out to shut down: no decision is
        left to make), it was heard from (its states come every state period)."""
        last = self.seen.get(robot)
        if last is None:
            return None
        return max(last[1], self.heard.get(robot, last[1])) if walk_done else last[1]


@dataclass
class StuckWatch:
    """Which robots to look at for the stuck rule now, rather than every robot at every step
    (O(robots) per event, O(robots^2) a mission: a third of a 64-robot simulation's time).
    A robot is looked at when something that decides its fate may have changed (`touch`: a
    message from it, its token, its progress, a new plan), and when its wake-up time, the
    first instant `stuck` may turn true for it as last looked at, has passed (`due`). The
    caller looks at each robot as it always did; this only says which ones could answer yes.
    Pure: the times are passed in."""

    order: dict[str, int] = field(default_factory=dict)  # robot -> its place in the plan
    dirty: set[str] = field(default_factory=set)
    wake: dict[str, float] = field(default_factory=dict)
    heap: list[tuple[float, int, str]] = field(default_factory=list)

    def reset(self, robots: Iterable[str]) -> None:
        """A new plan (new due times): every robot of it afresh."""
        self.order = {rid: i for i, rid in enumerate(robots)}
        self.dirty, self.wake, self.heap = set(self.order), {}, []

    def touch(self, rid: str) -> None:
        self.dirty.add(rid)

    def touch_all(self) -> None:
        self.dirty = set(self.order)

    def take_dirty(self) -> list[str]:
        """The robots touched since the last look, in the plan's order."""
        out = sorted((r for r in self.dirty if r in self.order), key=self.order.__getitem__)
        self.dirty = set()
        return out

    def schedule(self, rid: str, at: float | None) -> None:
        """Look at `rid` again once `at` has passed (None: only when touched)."""
        if at is None:
            self.wake.pop(rid, None)
            return
        self.wake[rid] = at
        heapq.heappush(self.heap, (at, self.order[rid], rid))

    def next_wake(self) -> float | None:
        """The earliest wake-up time scheduled, if any."""
        heap = self.heap
        while heap and self.wake.get(heap[0][2]) != heap[0][0]:
            heapq.heappop(heap)  # looked at again since, or left until touched
        return heap[0][0] if heap else None

    def due(self, now: float) -> list[str]:
        """The robots whose wake-up time has passed, in the plan's order (each once: looked
        at, it is scheduled again or left until touched)."""
        out = []
        while self.heap and self.heap[0][0] <= now:
            at, _, rid = heapq.heappop(self.heap)
            if self.wake.get(rid) == at:
                del self.wake[rid]
                out.append(rid)
        return sorted(out, key=self.order.__getitem__)
