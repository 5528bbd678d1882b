"""From a mine and the robots' entrances to a mission plan: the planning problem over the
shortest-path closure, the planner, and the door-by-door walks the robots follow."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qlacs_kernel import protocol as p
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fleet import PLANNERS, check_entrances
from qlacs_kernel.keys import natural_key
from qlacs_kernel.mine import Mine
from qlacs_kernel.planning import (
    PlanningProblem,
    PlanResult,
    lower_bound,
    plan_minmax,
    plan_paper,
    validate_plan,
)
from qlacs_kernel.replan import expand


@dataclass(frozen=True)
class MissionPlan:
    """A plan in room names: per robot the rooms it is planned to visit and the full walk."""

    planner: str
    seed: int
    robots: tuple[str, ...]
    entrances: dict[str, str]
    tours: dict[str, list[str]]  # start, planned rooms in order, outside
    walks: dict[str, list[tuple[str, float]]]  # every room passed, with its arrival cost
    costs: dict[str, float]
    makespan: float
    lower_bound: float
    planning_time_s: float


def make_plan(mine: Mine, entrances: dict[str, str], planner: str = "minmax", seed: int = 1,
              time_budget_s: float | None = None) -> MissionPlan:
    """Plan the mission for the robots in `entrances` (robot id -> start room)."""
    if planner not in PLANNERS:
        raise ConfigError(f"--planner {planner!r}: use one of {', '.join(PLANNERS)}")
    if not entrances:
        raise ConfigError("no robots to plan for")
    check_entrances(mine, entrances)
    closure = mine.closure()
    robots, problem = mission_problem(mine, entrances)
    rng = np.random.default_rng(seed)
    solve = plan_minmax if planner == "minmax" else plan_paper
    result: PlanResult = solve(problem, rng=rng, time_budget_s=time_budget_s)
    problems = validate_plan(problem, result, full_coverage=planner == "paper")
    if problems:  # a planner bug must never send robots out with a plan that misses rooms
        raise RuntimeError(f"{planner} planner produced an invalid plan: {'; '.join(problems)}")
    tours = {r: [closure.nodes[i] for i in tour] for r, tour in zip(robots, result.tours)}
    walks = {r: expand(mine, tours[r]) for r in robots}
    return MissionPlan(
        planner=planner, seed=seed, robots=robots, entrances=dict(entrances), tours=tours,
        walks=walks, costs={r: walks[r][-1][1] for r in robots}, makespan=result.makespan,
        lower_bound=result.lower_bound, planning_time_s=result.planning_time_s)


def mission_problem(mine: Mine, entrances: dict[str, str]
                    ) -> tuple[tuple[str, ...], PlanningProblem]:
    """The robots in natural id order, and the problem they pose: from their entrances through
    every room to the outside, over the mine's shortest-path table."""
    closure = mine.closure()
    robots = tuple(sorted(entrances, key=natural_key))
    return robots, PlanningProblem(
        dist=closure.dist,
        goal=closure.index[mine.outside],
        starts=tuple(closure.index[entrances[r]] for r in robots),
        required=tuple(closure.index[room] for room in mine.rooms),
    )


def plan_from_message(msg: p.Plan) -> MissionPlan:
    """The epoch-1 plan as a restarted coordinator rebuilds it from its store."""
    walks = {r: [(str(room), float(cost)) for room, cost in w] for r, w in msg.routes.items()}
    robots = tuple(sorted(walks, key=natural_key))
    return MissionPlan(
        planner=msg.planner, seed=msg.seed, robots=robots,
        entrances={r: walks[r][0][0] for r in robots},
        tours={r: [room for room, _ in walks[r]] for r in robots}, walks=walks,
        costs={r: walks[r][-1][1] for r in robots}, makespan=msg.makespan,
        lower_bound=msg.lower_bound, planning_time_s=msg.planning_time_s)


def certified_bounds(mine: Mine, entrances: dict[str, str]) -> dict[str, float]:
    """Three lower bounds on the makespan of any plan for the robots at `entrances`: the
    closure's (`lower_bound`, the one plans carry and the planner stops on), the pigeonhole's
    and the mine graph's (issue 16); the best of them is the certified one."""
    from qlacs_kernel.planning.bounds import pigeonhole_bound
    from qlacs_kernel.planning.graph_bound import graph_bound

    robots, problem = mission_problem(mine, entrances)
    return {"closure": lower_bound(problem), "pigeonhole": pigeonhole_bound(problem),
            "graph": graph_bound([mine.outside, *mine.rooms], mine.edges,
                                 [entrances[r] for r in robots], mine.outside, mine.rooms)}


def plan_json(mine: Mine, plan: MissionPlan) -> dict:
    """The plan as `qlacs plan --json` prints it: `certified_bound`, the best of
    `certified_bounds`, beside the plan's own `lower_bound`."""
    return {
        "schema": "qlacs.plan/1",
        "mine": mine.name,
        "planner": plan.planner,
        "seed": plan.seed,
        "robots": list(plan.robots),
        "entrances": plan.entrances,
        "routes": {r: [room for room, _ in plan.walks[r]] for r in plan.robots},
        "visits": plan.tours,
        "costs": plan.costs,
        "makespan": plan.makespan,
        "lower_bound": plan.lower_bound,
        "certified_bound": max(certified_bounds(mine, plan.entrances).values()),
        "planning_time_s": plan.planning_time_s,
        "unreachable": list(mine.unreachable),
    }
