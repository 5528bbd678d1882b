"""Planning, computed once per problem in a process that simulates many missions.

The planners are pure and deterministic without a time budget (`qlacs_kernel.planning`): the
same mine, starts, rooms and seed give the same plan. A campaign plans the same first plan in
every run, and many runs re-plan the same rounds, so the simulator hands the coordinator's and
the robots' cores memoised copies of the very same functions. With a time budget nothing is
memoised (the result then depends on the machine). The sensors' noise is the same: the n-th
query of a room's sensor draws the same noise in every mission with the mission's seed."""

from __future__ import annotations

from typing import Any

from coordinator.routes import make_plan
from qlacs_kernel.mine import Mine
from qlacs_kernel.replan import replan
from sensor_sim import truth

_PLANS: dict[tuple, Any] = {}
_REPLANS: dict[tuple, Any] = {}
_NOISE: dict[tuple, list[list[float]]] = {}
_LIMIT = 10_000


def _mine_key(mine: Mine) -> tuple:
    return (mine.name, tuple(mine.rooms), tuple(tuple(e) for e in mine.edges),
            tuple(mine.exits))


def plan(mine: Mine, entrances: dict[str, str], planner: str = "minmax", seed: int = 1,
         time_budget_s: float | None = None):
    if time_budget_s is not None:
        return make_plan(mine, entrances, planner, seed, time_budget_s=time_budget_s)
    key = (_mine_key(mine), tuple(sorted(entrances.items())), planner, seed)
    if key not in _PLANS:
        if len(_PLANS) >= _LIMIT:
            _PLANS.clear()
        _PLANS[key] = make_plan(mine, entrances, planner, seed)
    return _PLANS[key]


def replan_memo(mine: Mine, starts: dict, remaining: list, seed: int, current=None):
    key = (_mine_key(mine), tuple(sorted(starts.items())), tuple(remaining), seed,
           tuple(sorted((r, tuple(w)) for r, w in (current or {}).items())))
    if key not in _REPLANS:
        if len(_REPLANS) >= _LIMIT:
            _REPLANS.clear()
        _REPLANS[key] = replan(mine, starts, remaining, seed, current=current)
    return _REPLANS[key]


def noise(seed: int, room: str, kind: str, n: int) -> list[list[float]]:
    key = (seed, room, kind, n)
    rows = _NOISE.get(key)
    if rows is None:
        if len(_NOISE) >= 10 * _LIMIT:
            _NOISE.clear()
        rows = _NOISE[key] = truth.noise(seed, room, kind, n)
    return rows
