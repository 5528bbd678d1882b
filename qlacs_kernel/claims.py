"""Every claim a robot makes about the fleet, checked against what the receiver knows itself
(issue 17). One robot's identity may be stolen: an attacker then speaks with that robot's
voice on the keys that robot may use, while the real robot goes on honestly. What one voice
says is believed only where the receiver can check it:

- a result (or an ignore, a claim, a Q-value, a state's rooms) counts only for a room a plan
  gives that robot, at the step the message names (`on_walk`): a robot cannot speak for
  rooms of another's route;
- a relay of another robot's results only for a robot the receiver itself has seen die (its
  own liveliness view), never of the relayer itself: a relay cannot speak for the living;
  once a robot is seen dead, its results come only relayed by those who heard them (what
  comes on its own key then is its stolen identity's);
- a death (in a re-plan commit, or in a plan a robot serves) only when the receiver's own
  liveliness view confirms it; a commit naming the receiver itself dead is refused (it is
  alive: it is the one reading it);
- a newer plan epoch only with a plan of that epoch behind it.

Pure: each check takes what the receiver knows as arguments. A refusal is a `ProtocolError`
of one of the kinds below, raised where the message is taken in, so both cores count it in
their one rejection tally (`Tally`) with the other bad messages, and the process goes on.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NoReturn

from qlacs_kernel.errors import ProtocolError
from qlacs_kernel.hazards import SAFE, WARNING, Verdict, implied, rank

#: The reasons a claim is refused, as counted in `rejected_messages`.
NOT_PLANNED = "not-planned"  # a room that robot's plan does not give it at that step
RELAY_OF_LIVE = "relay-of-live"  # a relay for a robot the receiver has not seen die
FALSE_DEATH = "false-death"  # a death the receiver's liveliness view does not confirm
UNBACKED_EPOCH = "unbacked-epoch"  # a plan epoch claimed with no such plan behind it
FROM_DEAD = "from-dead"  # a robot's own result after the receiver saw it die
UNREPORTED = "unreported"  # a shutdown listing rooms whose results no robot left can send
UNDERSTATED = "understated"  # a result whose verdict is better than its own readings give
KINDS = (NOT_PLANNED, RELAY_OF_LIVE, FALSE_DEATH, UNBACKED_EPOCH, FROM_DEAD, UNREPORTED,
         UNDERSTATED)

Walk = Sequence[Sequence]  # [(room, cost), ...] or [[room, cost], ...]


def refuse(kind: str, detail: str) -> NoReturn:
    """Refuse a claim: counted by the core's tally under `kind`, logged once per kind."""
    raise ProtocolError(kind, detail)


def on_walk(walks: Iterable[Walk], room: str, step: int) -> bool:
    """Whether one of a robot's walks (its route in each plan epoch known) has `room` at
    visit `step`. Re-plans keep a route's history, so a step means the same visit in every
    epoch up to the one that changed it."""
    return any(0 <= step < len(w) and w[step][0] == room for w in walks)


def rooms_on(walks: Iterable[Walk]) -> set[str]:
    """Every room on one of a robot's walks."""
    return {x[0] for w in walks for x in w}


def walk_done(walk: Walk, progress: int, outside: str) -> bool:
    """Whether a robot that has decided `progress` visits of `walk` (its states' step, or one
    past its last result or ignore) has decided all of it: the visits at the outside that end a
    walk need no decision, and no event says them (a state does, but a flood on the robot's
    state key may hold its states up)."""
    end = len(walk)
    while end and walk[end - 1][0] == outside:
        end -= 1
    return progress >= end


#: The statuses a robot's states give once it has sent its end.
END_STATUSES = frozenset({"shutdown", "recalled"})


def works_after_end(end_at: float | None, state: tuple[float, str] | None) -> bool:
    """Whether a robot's newest state (its stamp, its status) was put after the newest end we
    hold of it (`end_at`, its stamp) and says it is still at work: an honest robot's states say
    shutdown from its end on, so that end was its thief's."""
    return end_at is not None and state is not None and state[0] > end_at and (
        state[1] not in END_STATUSES)


def end_short(end_cost: float, walk: Walk) -> bool:
    """Whether a robot's end (its account's cost) stops short of `walk`, its route in a newer
    plan: that plan gives it more work, so the end was not its own (`contest_ends`, in the
    coordinator and in the robots)."""
    return bool(walk) and end_cost < float(walk[-1][1]) - 1e-6


def check_visit(robot: str, room: str, step: int, walks: Iterable[Walk], what: str) -> None:
    """A robot's word about `room` at `step` (`what`: its result, ignore, claim)."""
    if not on_walk(walks, room, step):
        refuse(NOT_PLANNED, f"{what} of {room} by {robot} at step {step}: no plan gives "
               f"{robot} that room there")


def understated(verdict: str, readings: Mapping[str, object]) -> Verdict | None:
    """What a result's readings give, if its verdict (`safe` or `warning`) is better than
    that: a result saying "safe" beside its own CH4 of 2 % is stored as unsafe. Inconclusive
    stands (a reading within its margin of a level is inconclusive, not past it)."""
    found = implied(readings)
    if verdict in (SAFE, WARNING) and rank(found.verdict) > rank(verdict):
        return found
    return None


def check_deaths(robot: str, named: Iterable[str], seen_dead: set[str], me: str | None,
                 what: str) -> None:
    """Deaths another robot reports (`what`: its re-plan commit, a plan it serves) are
    believed only if the receiver saw each of them die; naming the receiver (`me`) is a
    lie it can tell for itself."""
    if me is not None and me in named:
        refuse(FALSE_DEATH, f"{what} from {robot} names {me}, the receiver, dead")
    unseen = [r for r in named if r not in seen_dead]
    if unseen:
        refuse(FALSE_DEATH, f"{what} from {robot} names {','.join(unseen)} dead, whose "
               "liveliness the receiver did not see end")


def check_relay(robot: str, of: str, seen_dead: set[str]) -> None:
    """A relay by `robot` of `of`'s results: only for a robot the receiver saw die."""
    if of == robot:
        refuse(RELAY_OF_LIVE, f"relay by {robot} of its own results")
    if of not in seen_dead:
        refuse(RELAY_OF_LIVE, f"relay by {robot} of {of}'s results, but {of} was not seen "
               "to die")


@dataclass
class Held:
    """Messages that report deaths the receiver has not seen yet, held for `hold_s` (its own
    view may notice a death a little later than the sender's): taken in once every death is
    seen (`ready`), refused once the hold is over (`expired`). One per sender and kind (a
    newer one replaces the older), so a flood holds no more than that."""

    hold_s: float
    items: dict[tuple[str, str], tuple[float, frozenset[str], Any]] = field(
        default_factory=dict)

    def hold(self, sender: str, kind: str, deaths: Iterable[str], item: Any,
             now: float) -> None:
        # A re-send of the same deaths keeps its first time: robots re-send commits every
        # half second, and a hold that began again with each never ended (found by the
        # simulator: a round held open for an hour).
        dead, was = frozenset(deaths), self.items.get((sender, kind))
        self.items[(sender, kind)] = (was[0] if was and was[1] == dead else now, dead, item)

    def ready(self, seen_dead: set[str]) -> list[Any]:
        """The held items all of whose deaths are now seen, taken out."""
        keys = [k for k, (_, d, _) in self.items.items() if d <= seen_dead]
        return [self.items.pop(k)[2] for k in keys]

    def expired(self, now: float) -> list[tuple[str, frozenset[str], Any]]:
        """(sender, unseen deaths, item) of those held past the hold, taken out."""
        keys = [k for k, (t, _, _) in self.items.items() if now - t > self.hold_s]
        return [(k[0], self.items[k][1], self.items.pop(k)[2]) for k in keys]
