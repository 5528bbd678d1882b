"""When a robot out of contact is suspected (issue 15): only once it is overdue. Pure (no I/O,
no clock: the time is passed in).

Under ``--comms full`` a vanished liveliness token is a death, as it always was. Under
``--comms visibility`` it is the normal case (a robot round a corner), so the token says
nothing: a robot out of contact is suspected only when its plan says it should be back. Its
plan is public, so every robot and the coordinator compute the same time from it:

    due = plan.made_at + FACTOR x (cost of its walk from where the plan starts it) x time scale
          + MARGIN

that is, when its planned walk would have brought it back to the outside (the base station,
always in contact), with slack for what the plan does not count: sensor readings, waits for
another robot's earlier visit of a room, a re-plan round. A robot is overdue when it is out of
contact now, `due` has passed, and it has not been heard from for a MARGIN either (one heard
late in its walk is alive). Only then are its unreported rooms re-planned, by the rounds that
re-plan a dead robot's rooms.
"""

from __future__ import annotations

from collections.abc import Sequence

from qlacs_kernel import defaults


def walk_time(walk: Sequence[Sequence], epoch: int, time_scale: float) -> float:
    """The travel time of a walk of (room, cumulative cost): the whole of it in the first
    plan; from its first visit (the robot's commit point) in a re-plan."""
    if not walk:
        return 0.0
    start = 0.0 if epoch <= 1 else float(walk[0][1])
    return max(float(walk[-1][1]) - start, 0.0) * time_scale


def due_at(made_at: float, walk: Sequence[Sequence], epoch: int, time_scale: float, *,
           factor: float = defaults.OVERDUE_FACTOR,
           margin_s: float = defaults.OVERDUE_MARGIN_S) -> float:
    """When a robot that follows `walk` (its route in the plan of `epoch`, made at `made_at`)
    should be back in contact at the latest."""
    return made_at + factor * walk_time(walk, epoch, time_scale) + margin_s


def overdue(due: float, last_heard: float, in_contact: bool, now: float, *,
            margin_s: float = defaults.OVERDUE_MARGIN_S) -> bool:
    """Whether a robot is overdue now: out of contact, past its due time, and not heard from
    for `margin_s` (`last_heard`: when it was last heard, e.g. its token vanished)."""
    return not in_contact and now >= due and now >= last_heard + margin_s


def next_check(due: float, last_heard: float, *,
               margin_s: float = defaults.OVERDUE_MARGIN_S) -> float:
    """When `overdue` may first turn true for a robot out of contact (a wake-up time)."""
    return max(due, last_heard + margin_s)
