"""Plans as a robot takes them in: routes checked, the mine rebuilt from the plan's doors (for
re-planning without the coordinator), a route shown in a log line. Pure."""

from __future__ import annotations

import math

from qlacs_kernel import protocol as p
from qlacs_kernel.errors import MineError, ProtocolError
from qlacs_kernel.mine import Mine, build_mine

Walk = list[tuple[str, float]]


def walk(robot: str, raw: list, outside: str) -> Walk:
    """A route from a plan, checked: [[room, cost], ...] from cost 0, costs never decreasing,
    ending outside. Anything else is refused as a whole (the plan is not followed)."""
    ok = bool(raw) and all(
        isinstance(x, list) and len(x) == 2 and isinstance(x[0], str)
        and isinstance(x[1], (int, float)) and not isinstance(x[1], bool)
        and math.isfinite(x[1]) for x in raw)
    if ok:
        costs = [float(x[1]) for x in raw]
        ok = (costs[0] == 0 and all(a <= b for a, b in zip(costs, costs[1:]))
              and raw[-1][0] == outside)
    if not ok:
        raise ProtocolError("shape", f"plan route of {robot} is not a walk [[room, cost], ...] "
                            "from cost 0 to the outside")
    return [(x[0], float(x[1])) for x in raw]


def plan_mine(plan: p.Plan) -> tuple[Mine | None, str | None]:
    """The mine as the plan describes it (doors, exits, rooms in the coordinator's order, so
    that shortest paths and tie-breaks are the coordinator's); or None and why not.

    Remembered by the plan's mine fields (a `Mine` is immutable): every plan of a mission
    describes the same mine, and in the simulator every robot of a process reads it."""
    key = (plan.mine, plan.outside, tuple(plan.rooms), tuple(map(tuple, plan.edges)),
           tuple(plan.exits))
    try:
        known = _MINES.get(key)
    except TypeError:  # a door that is not plain values: built (and refused) afresh
        return _build(plan)
    if known is None:
        known = _build(plan)
        if len(_MINES) >= _MINES_KEPT:
            _MINES.clear()
        _MINES[key] = known
    return known


def _build(plan: p.Plan) -> tuple[Mine | None, str | None]:
    try:
        return build_mine(name=plan.mine, source="builtin:plan", edges=plan.edges,
                          exits=plan.exits, outside=plan.outside, rooms=plan.rooms), None
    except MineError as err:
        return None, str(err)


_MINES: dict[tuple, tuple[Mine | None, str | None]] = {}
_MINES_KEPT = 64


def show_route(w: Walk) -> str:
    rooms = [r for r, _ in w]
    return "-".join(rooms) if len(rooms) <= 16 else "-".join(rooms[:8]) + "-...-" + "-".join(
        rooms[-4:])
