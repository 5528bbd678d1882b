"""Re-planning after robots die: the rooms nobody has inspected, split among the survivors from
where they stand, by the min-max planner. Pure and deterministic: the same inputs give the same
plan on every survivor (and on the coordinator), which is what lets the survivors re-plan among
themselves when the coordinator is down.

Each survivor k stands (or will stand, at its next room) at `start_k` having travelled `cost_k`.
The planner knows only problems whose robots start at cost 0, so each survivor becomes a
virtual start node v_k with d(v_k, x) = cost_k + d(start_k, x): the distances stay a metric
(symmetric, zero diagonal, triangle inequality), so the min-max objective max_k(cost_k + route_k)
and the lower bound are exact. A survivor may stand outside (in reserve at the surface): its
start is then the outside node and it re-enters through the nearest exit.

No time budget is ever used here: a budget would make the plan depend on the machine's speed,
and survivors computing it separately must agree. The work is bounded by iterations instead
(`replan_params`): no ant colony, a ruin-and-recreate phase whose length falls with the number
of rooms left, so a re-plan takes well under a second on mines of a few hundred rooms.

Warm start: given `current` (each survivor's rooms still ahead on the current plan, in order),
the planner starts from those routes with the rooms nobody holds any more (the dead robots')
inserted greedily, and improves from there instead of from scratch.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from qlacs_kernel.keys import natural_key
from qlacs_kernel.mine import Mine
from qlacs_kernel.planning import AcsParams, PlanningProblem, plan_minmax, validate_plan

Walk = list[tuple[str, float]]


@dataclass(frozen=True)
class Replan:
    """New walks from each survivor's start; `walks[r][0]` is (start, cost)."""

    walks: dict[str, Walk]
    tours: dict[str, list[str]]  # the rooms each survivor is planned to inspect, in order
    makespan: float
    lower_bound: float
    planning_time_s: float


def expand(mine: Mine, tour: Sequence[str], start_cost: float = 0.0) -> Walk:
    """The door-by-door walk through `tour` along shortest paths, with arrival costs."""
    closure = mine.closure()
    walk: Walk = [(tour[0], float(start_cost))]
    for a, b in zip(tour, tour[1:]):
        path = closure.path(a, b)
        for u, v in zip(path, path[1:]):
            walk.append((v, walk[-1][1] + closure.cost(u, v)))
    return walk


def replan_params(rooms: int) -> AcsParams:
    """The planner's parameters for a re-plan of `rooms` rooms: bounded work, no colony."""
    iterations = int(min(200, max(20, 15_000 // max(rooms, 1))))
    return AcsParams(acs_iterations=0, lns_iterations=iterations, lns_stall=40)


def replan(mine: Mine, starts: Mapping[str, tuple[str, float]], remaining: Sequence[str],
           seed: int, current: Mapping[str, Sequence[str]] | None = None) -> Replan:
    """Plan `remaining` rooms among the survivors in `starts` (robot -> (room or outside, cost)).

    Robots are taken in natural id order and rooms in the mine's order, so the result does not
    depend on the order the caller learnt them in (the order of `current`'s lists matters:
    they are routes). current: survivor -> the rooms it is still planned to visit, in order
    (rooms not in `remaining` are ignored, a survivor left out has none): the warm start.
    """
    t0 = time.perf_counter()
    if not starts:
        raise ValueError("no survivors to re-plan for")
    closure = mine.closure()
    robots = sorted(starts, key=natural_key)
    todo = set(remaining)
    rooms = [r for r in mine.rooms if r in todo]
    unknown = todo - set(mine.rooms)
    if unknown:
        raise ValueError(f"rooms not in mine {mine.name}: {', '.join(sorted(unknown))}")
    n = len(closure.nodes)
    k = len(robots)
    base = closure.dist
    dist = np.zeros((n + k, n + k), dtype=np.float64)
    dist[:n, :n] = base
    for a, ra in enumerate(robots):
        room_a, cost_a = starts[ra]
        ia = closure.index[room_a]
        dist[n + a, :n] = cost_a + base[ia]
        dist[:n, n + a] = dist[n + a, :n]
        for b, rb in enumerate(robots):
            if a != b:
                room_b, cost_b = starts[rb]
                dist[n + a, n + b] = cost_a + cost_b + base[ia, closure.index[room_b]]
    problem = PlanningProblem(dist=dist, goal=closure.index[mine.outside],
                              starts=tuple(range(n, n + k)),
                              required=tuple(closure.index[r] for r in rooms))
    del dist  # the problem keeps its own copy: two (n+k)^2 tables through the planning were
    # 8 MB more of every re-planning robot's peak memory on a 1,000-room mine (issue 16)
    initial = None
    if current is not None:
        initial = [[closure.index[x] for x in current.get(r, ()) if x in todo] for r in robots]
    result = plan_minmax(problem, rng=np.random.default_rng(seed),
                         params=replan_params(len(rooms)), initial=initial)
    problems = validate_plan(problem, result, full_coverage=False)
    if problems:  # a planner bug must never send survivors out with a plan that misses rooms
        raise RuntimeError(f"re-plan is invalid: {'; '.join(problems)}")
    walks: dict[str, Walk] = {}
    tours: dict[str, list[str]] = {}
    for r, tour in zip(robots, result.tours):
        room, cost = starts[r]
        names = [room] + [closure.nodes[i] for i in tour[1:]]
        tours[r] = [x for x in names[1:] if x != mine.outside]
        walks[r] = expand(mine, names, cost)  # a reserve with nothing to do: [(outside, c)]
    return Replan(walks=walks, tours=tours, makespan=max(w[-1][1] for w in walks.values()),
                  lower_bound=result.lower_bound,
                  planning_time_s=time.perf_counter() - t0)

