"""The solvers plan-quality compares: our min-max planner, OR-Tools' routing solver and the
peers of bench_peers (LKH-3, PyVRP), each run on a `PlanningProblem`, once per seed if it
takes one, and its routes checked before its makespan counts."""

from __future__ import annotations

import statistics
import time
from collections import Counter
from collections.abc import Callable
from importlib import metadata
from typing import TYPE_CHECKING, Any

from rich.console import Console

if TYPE_CHECKING:  # the planner is imported when a suite runs (see bench_problems)
    from qlacs_kernel.planning import PlanningProblem

#: OR-Tools works on integers: distances are multiplied by this and rounded.
ORTOOLS_SCALE = 1000
#: Weight of the longest route against the sum of all routes in OR-Tools' objective (the
#: value of OR-Tools' own min-max VRP example): large enough that the longest route decides.
ORTOOLS_SPAN_WEIGHT = 100


def ortools_version() -> str | None:
    """The installed OR-Tools version, or None: the suites then leave its column empty."""
    try:
        return metadata.version("ortools")
    except metadata.PackageNotFoundError:
        return None


def run_ours(problem: PlanningProblem, seed: int, budget: float | None) -> dict[str, Any]:
    """Our min-max planner, its plan checked by `validate_plan`.

    A crash is recorded as an error like an invalid plan: the planner is under rework and a
    long run must still report every other row.
    """
    import numpy as np

    from qlacs_kernel.planning import plan_minmax, validate_plan

    t0 = time.perf_counter()
    try:
        result = plan_minmax(problem, rng=np.random.default_rng(seed), time_budget_s=budget)
    except Exception as err:  # reported as a failed row, see the docstring
        return {"makespan": None, "seconds": time.perf_counter() - t0,
                "errors": [f"planner crashed: {type(err).__name__}: {err}"]}
    errors = validate_plan(problem, result)
    return {"makespan": None if errors else result.makespan, "seconds": result.planning_time_s,
            "iterations": result.iterations, "errors": errors}


def check_routes(problem: PlanningProblem, tours: list[tuple[int, ...]]) -> list[str]:
    """What is wrong with another solver's routes: start, end, every required node once."""
    errors = []
    if len(tours) != problem.n_robots:
        errors.append(f"{len(tours)} routes for {problem.n_robots} robots")
    for k, (tour, start) in enumerate(zip(tours, problem.starts)):
        if tour[0] != start or tour[-1] != problem.goal:
            errors.append(f"route {k} runs {tour[0]}..{tour[-1]}, not {start}..{problem.goal}")
    visits = Counter(v for tour in tours for v in tour[1:-1])
    standing = set(problem.starts)
    missing = [r for r in problem.required if visits[r] == 0 and r not in standing]
    twice = [r for r in problem.required if visits[r] + (r in standing) > 1]
    extra = sorted(v for v in visits if v not in problem.required)
    for what, nodes in (("not visited", missing), ("visited more than once", twice),
                        ("visited but not required", extra)):
        if nodes:
            errors.append(f"nodes {what}: {nodes[:10]}{' ...' if len(nodes) > 10 else ''}")
    return errors


def solve_ortools(problem: PlanningProblem, budget: float) -> dict[str, Any]:
    """OR-Tools' routing solver on the same problem: routes from the starts to the goal.

    The classic min-max set-up: arc cost = distance, plus a global span cost on a distance
    dimension (the longest route, weighted `ORTOOLS_SPAN_WEIGHT`), first solution by
    PATH_CHEAPEST_ARC, then guided local search until the time limit. Distances are scaled to
    integers; the routes are then re-costed in float on the problem's own matrix, so both
    solvers are measured by the same ruler. Model building counts towards its seconds.
    """
    import numpy as np
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    from qlacs_kernel.planning import tour_cost

    t0 = time.perf_counter()
    nodes = list(problem.terminals)
    local = {v: i for i, v in enumerate(nodes)}
    scaled = np.rint(problem.dist[np.ix_(nodes, nodes)] * ORTOOLS_SCALE).astype(np.int64)
    manager = pywrapcp.RoutingIndexManager(
        len(nodes), problem.n_robots, [local[s] for s in problem.starts],
        [local[problem.goal]] * problem.n_robots)
    routing = pywrapcp.RoutingModel(manager)
    transit = routing.RegisterTransitMatrix(scaled.tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(transit)
    routing.AddDimension(transit, 0, int(scaled.max()) * len(nodes) + 1, True, "distance")
    routing.GetDimensionOrDie("distance").SetGlobalSpanCostCoefficient(ORTOOLS_SPAN_WEIGHT)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH)
    params.time_limit.FromMilliseconds(max(1, round(budget * 1000)))
    solution = routing.SolveWithParameters(params)
    seconds = time.perf_counter() - t0
    if solution is None:
        return {"makespan": None, "seconds": seconds,
                "errors": [f"no solution (status {routing.status()})"]}
    tours = []
    for vehicle in range(problem.n_robots):
        index, tour = routing.Start(vehicle), []
        while True:
            tour.append(nodes[manager.IndexToNode(index)])
            if routing.IsEnd(index):
                break
            index = solution.Value(routing.NextVar(index))
        tours.append(tuple(tour))
    errors = check_routes(problem, tours)
    makespan = max(tour_cost(problem.dist, t) for t in tours)
    return {"makespan": None if errors else makespan, "seconds": seconds, "errors": errors,
            "tours": tours}


#: Each peer: (key in the rows, label in the tables, its package, whether it takes a seed).
PEERS = (("lkh", "LKH-3", "elkai", True), ("pyvrp", "PyVRP", "pyvrp", True),
         ("ortools", "OR-Tools", "ortools", False))


def version_of(package: str) -> str | None:
    """An installed package's version, or None (its column then says so)."""
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def median_of(results: list[dict[str, Any]], seeds: list[int]) -> dict[str, Any]:
    """One solver's runs on one problem, one per seed, as one result: the median makespan
    (the lower middle one for an even count, so it is a real plan's), every seed's makespan,
    and every seed's errors (any error fails the row)."""
    errors = [f"seed {s}: {e}" if len(seeds) > 1 else e
              for s, r in zip(seeds, results) for e in r["errors"]]
    makespans = [r["makespan"] for r in results]
    return {"makespan": None if errors else statistics.median_low(makespans),
            "seconds": statistics.median(r["seconds"] for r in results),
            "seeds": seeds, "makespans": makespans, "errors": errors}


def run_seeds(solve: Callable[[int], dict[str, Any]], seeds: list[int]) -> dict[str, Any]:
    """`solve(seed)` for every seed, as `median_of` sums them up."""
    return median_of([solve(seed) for seed in seeds], seeds)


class Peer:
    """One solver beside ours in this suite: whether it runs (installed, wanted), and its
    runs on a problem, one per seed if it takes a seed, else one (OR-Tools: deterministic)."""

    def __init__(self, key: str, label: str, package: str, seeded: bool, wanted: bool,
                 solve: Callable[[PlanningProblem, float, int], dict[str, Any]],
                 version: str | None, console: Console) -> None:
        self.key, self.label, self.seeded, self.solve = key, label, seeded, solve
        self.version = version
        self.status = f"skipped (--no-{key})" if not wanted else (
            "ok" if version else "not installed")
        if wanted and not version:
            console.print(f"{label} ({package}) is not installed (pip install "
                          f"'qlacs-fleet[bench]'): its column says so")

    def run(self, problem: PlanningProblem, budget: float,
            seeds: list[int]) -> dict[str, Any] | None:
        from deploy.bench_peers import Unsupported

        if self.status != "ok":
            return None
        used = seeds if self.seeded else seeds[:1]
        try:
            result = run_seeds(lambda seed: self.solve(problem, budget, seed), used)
        except Unsupported as why:
            return {"makespan": None, "seconds": 0.0, "errors": [], "unsupported": str(why)}
        return result


def peers(wanted: dict[str, bool], console: Console) -> list[Peer]:
    """The peers of a plan-quality run, in table order, each told whether it is wanted."""
    from deploy.bench_peers import solve_lkh, solve_pyvrp

    solvers = {"lkh": solve_lkh, "pyvrp": solve_pyvrp,
               "ortools": lambda problem, budget, seed: _without_tours(
                   solve_ortools(problem, budget))}
    return [Peer(key, label, package, seeded, wanted[key], solvers[key],
                 ortools_version() if key == "ortools" else version_of(package), console)
            for key, label, package, seeded in PEERS]


def _without_tours(result: dict[str, Any]) -> dict[str, Any]:
    result.pop("tours", None)
    return result
