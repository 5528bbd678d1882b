"""The two strong min-max peers plan-quality runs beside OR-Tools: LKH-3 (through `elkai`)
and PyVRP (min-max by bisection on its route `max_distance`).

Both are optional bench-only packages (the `bench` extra); each adapter takes a
`PlanningProblem` and returns routes in the problem's own node ids, which `check_routes`
checks and `tour_cost` re-costs in float on the problem's matrix, as for OR-Tools.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy and the planner are imported when a suite runs (see bench_problems)
    import numpy as np

    from qlacs_kernel.planning import PlanningProblem

#: LKH-3 works on 32-bit integers (and multiplies them by its PRECISION, 100, inside):
#: distances are scaled so that the longest becomes this, then rounded.
LKH_MAX_WEIGHT = 1_000_000
#: LKH-3 stops at this many runs or at the time limit, whichever comes first: the time decides.
LKH_RUNS = 1_000_000
#: PyVRP works on integers: distances are multiplied by this and rounded (as for OR-Tools).
PYVRP_SCALE = 1000
#: Solves the PyVRP bisection makes within its budget: the first without a distance limit,
#: each next one at the middle of the bracket; the budget left is shared among those left.
PYVRP_PROBES = 10
#: The bisection stops early once its bracket is this narrow, relative to its top.
PYVRP_TOLERANCE = 1e-4

Tours = list[tuple[int, ...]]
#: A seeded solver run on one problem under a budget: (problem, budget, seed) -> result.
SolveFn = Callable[["PlanningProblem", float, int], dict[str, Any]]


class Unsupported(Exception):
    """The problem has a shape the peer's adapter cannot pose (its column reads n/a)."""


def one_start(problem: PlanningProblem) -> tuple[int, list[int]]:
    """The start every robot shares and the nodes left to visit (the start is visited by
    standing there); an adapter that poses a single-depot problem needs exactly one start."""
    starts = set(problem.starts)
    if len(starts) != 1:
        raise Unsupported(f"{len(starts)} different starts (a single-depot adapter)")
    (start,) = starts
    return start, [r for r in problem.required if r != start]


def depot_matrix(problem: PlanningProblem, start: int, clients: list[int]) -> np.ndarray:
    """The routes start -> clients -> goal as closed tours from one depot (node 0): leaving
    the depot costs what leaving the start does, returning to it what reaching the goal does.
    Symmetric when start and goal are the same point (the mtsp instances), else asymmetric."""
    d = problem.dist
    nodes = [start, *clients]
    w = d[[[a] for a in nodes], nodes].copy()
    w[1:, 0] = d[clients, problem.goal]
    w[0, 0] = 0.0
    return w


def split_giant_tour(tour: list[int], size: int) -> list[list[int]]:
    """LKH-3's mTSP tour (1-based; node 1 the depot, nodes above `size` its copies, one per
    further salesman) as one list of 0-based client positions per salesman, in order."""
    first = tour.index(1)
    routes: list[list[int]] = []
    for node in tour[first:] + tour[:first]:
        if node == 1 or node > size:
            routes.append([])
        else:
            routes[-1].append(node - 1)
    return routes


def solve_lkh(problem: PlanningProblem, budget: float, seed: int) -> dict[str, Any]:
    """LKH-3's own min-max mTSP (`MTSP_OBJECTIVE = MINMAX`, the `SPECIAL` moves, its MTSP
    initial tour) through elkai's private `_elkai.solve_problem(params, problem)`, which takes
    LKH-3's parameter and problem text and returns the best tour, depot copies included.

    Its `TOTAL_TIME_LIMIT` is CPU seconds from reading the problem on (LKH-3's `GetTime` is
    `getrusage`); the seconds reported are wall time around the whole call.
    """
    import numpy as np

    from qlacs_kernel.planning import tour_cost

    t0 = time.perf_counter()
    start, clients = one_start(problem)
    m = problem.n_robots
    w = depot_matrix(problem, start, clients)
    weights = np.rint(w * (LKH_MAX_WEIGHT / max(float(w.max()), 1e-12))).astype(np.int64)
    kind = "TSP" if np.array_equal(weights, weights.T) else "ATSP"
    params = (f"PROBLEM_FILE = :stdin:\nSPECIAL\nSALESMEN = {m}\nMTSP_OBJECTIVE = MINMAX\n"
              f"MTSP_MIN_SIZE = {1 if len(clients) >= m else 0}\n"
              f"{'INITIAL_TOUR_ALGORITHM = MTSP' if kind == 'TSP' else ''}\n"
              f"RUNS = {LKH_RUNS}\nSEED = {seed}\n"
              f"TOTAL_TIME_LIMIT = {budget:.3f}\nTRACE_LEVEL = 0\n")
    text = (f"TYPE : {kind}\nDIMENSION : {len(w)}\nEDGE_WEIGHT_TYPE : EXPLICIT\n"
            "EDGE_WEIGHT_FORMAT : FULL_MATRIX\nEDGE_WEIGHT_SECTION\n"
            + "\n".join(" ".join(map(str, row)) for row in weights.tolist()) + "\nEOF\n")
    try:
        giant = _in_child(_lkh_solve, params, text)
    except Exception as err:  # reported as a failed row: a crash of LKH-3 is its result
        return {"makespan": None, "seconds": time.perf_counter() - t0,
                "errors": [f"LKH-3 failed: {type(err).__name__}: {err}"]}
    routes = split_giant_tour(giant, len(w)) if giant else []
    routes += [[] for _ in range(m - len(routes))]
    nodes = [start, *clients]
    tours = [(start, *(nodes[i] for i in route), problem.goal) for route in routes]
    return _checked(problem, tours, time.perf_counter() - t0, tour_cost)


def _lkh_solve(params: str, text: str) -> list[int]:
    from elkai import _elkai

    return _elkai.solve_problem(params, text)


def _in_child(fn: Callable[..., Any], *args: Any) -> Any:
    """`fn(*args)` in a fresh process: LKH-3 keeps global state between calls and a second
    mTSP call in one process can crash it (seen here: a segmentation fault on lin318, m = 5);
    a crash then fails this row, not the suite."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


def plane(dist: np.ndarray) -> np.ndarray:
    """Points in the plane whose distances approximate `dist` (classical scaling): PyVRP
    wants coordinates for its locations and uses them in its route-overlap heuristics."""
    import numpy as np

    n = len(dist)
    centred = np.eye(n) - 1.0 / n
    gram = -0.5 * centred @ (dist ** 2) @ centred
    values, vectors = np.linalg.eigh((gram + gram.T) / 2)
    top = np.argsort(values)[::-1][:2]
    return vectors[:, top] * np.sqrt(np.clip(values[top], 0.0, None))


def bisect_minmax(solve: Callable[[float | None, float], tuple[float, Any] | None],
                  lower: float, budget: float, probes: int = PYVRP_PROBES,
                  clock: Callable[[], float] = time.perf_counter) -> tuple[Any, list[dict]]:
    """Min-max from a min-sum solver: bisect on the longest route it is allowed.

    `solve(limit, seconds)` returns (longest route, solution) of a solution all of whose
    routes are within `limit` (None: no limit), or None if it found none in `seconds`. The
    first probe has no limit; each next one asks for the middle of [lower, best so far]; a
    failure raises the bottom of the bracket (found none in time, not proven none), so a
    later success below that bottom drops it back to `lower`, the proven bound. Every probe
    gets an equal share of the budget left. Returns the best solution and the probes' trace.
    """
    t0 = clock()
    lo, hi, best, trace = lower, None, None, []
    for k in range(probes):
        left = budget - (clock() - t0)
        if left <= 0 or (hi is not None and hi - lo <= PYVRP_TOLERANCE * hi):
            break
        limit = None if hi is None else (lo + hi) / 2
        found = solve(limit, left / (probes - k))
        ok = found is not None and (limit is None or found[0] <= limit)
        trace.append({"limit": limit, "longest": None if found is None else found[0],
                      "ok": ok})
        if ok and (hi is None or found[0] < hi):
            hi, best = found[0], found[1]
            lo = lower if hi <= lo else lo
        elif not ok and limit is not None:
            lo = limit
        elif not ok:
            break
    return best, trace


def solve_pyvrp(problem: PlanningProblem, budget: float, seed: int) -> dict[str, Any]:
    """PyVRP (its default hybrid genetic search, min total distance) made min-max by
    `bisect_minmax` on every vehicle's `max_distance`, all probes within `budget`.

    The goal and each distinct start are depots (robots leave their start, end at the goal);
    every required node not a start is a client. Each probe starts afresh (starting it
    from the best solution so far was tried: it kept PyVRP on that solution, found no
    feasible one below it). Model building counts towards its seconds.
    """
    import numpy as np
    from pyvrp import Model, solve
    from pyvrp.exceptions import PenaltyBoundWarning
    from pyvrp.stop import MaxRuntime

    from qlacs_kernel.planning import tour_cost

    t0 = time.perf_counter()
    starts = list(dict.fromkeys(problem.starts))
    clients = [r for r in problem.required if r not in set(starts)]
    depots = list(dict.fromkeys([*starts, problem.goal]))
    nodes = depots + clients
    xy = plane(problem.dist[np.ix_(nodes, nodes)])
    model = Model()
    locations = [model.add_location(float(x), float(y)) for x, y in xy]
    depot = {v: model.add_depot(locations[i]) for i, v in enumerate(depots)}
    for i in range(len(depots), len(nodes)):
        model.add_client(locations[i])
    for s in starts:
        model.add_vehicle_type(num_available=problem.starts.count(s), start_depot=depot[s],
                               end_depot=depot[problem.goal], name=str(s))
    scaled = np.rint(problem.dist[np.ix_(nodes, nodes)] * PYVRP_SCALE).astype(np.int64)
    data = model.data().replace(distance_matrices=[scaled],
                                duration_matrices=[np.zeros_like(scaled)])
    base_types = data.vehicle_types()

    def attempt(limit: float | None, seconds: float) -> tuple[float, Any] | None:
        cap = np.iinfo(np.int64).max if limit is None else int(limit)
        probe = data.replace(vehicle_types=[t.replace(max_distance=cap) for t in base_types])
        with warnings.catch_warnings():  # a probe below the optimum cannot be feasible:
            warnings.simplefilter("ignore", PenaltyBoundWarning)  # PyVRP warns, as expected
            best = solve(probe, stop=MaxRuntime(seconds), seed=seed, display=False).best
        if not best.is_feasible():
            return None
        return float(max((r.distance() for r in best.routes()), default=0)), best

    from qlacs_kernel.planning import lower_bound

    solution, trace = bisect_minmax(attempt, lower_bound(problem) * PYVRP_SCALE,
                                    budget - (time.perf_counter() - t0))
    seconds = time.perf_counter() - t0
    if solution is None:
        return {"makespan": None, "seconds": seconds, "probes": trace,
                "errors": ["PyVRP found no feasible solution"]}
    tours: Tours = []
    for route in solution.routes():
        start = starts[route.vehicle_type()]
        tours.append((start, *(nodes[len(depots) + a.idx] for a in route if a.is_client()),
                      problem.goal))
    result = _checked(problem, _in_start_order(problem, tours), seconds, tour_cost)
    result["probes"] = trace
    return result


def _in_start_order(problem: PlanningProblem, tours: Tours) -> Tours:
    """One tour per robot in the order of `problem.starts` (a robot PyVRP left unused stands
    at its start, then goes out); tours from no robot's start are kept at the end, for
    `check_routes` to name."""
    left = list(tours)
    ordered: Tours = []
    for s in problem.starts:
        mine = next((t for t in left if t[0] == s), None)
        if mine is None:
            ordered.append((s, problem.goal))
        else:
            left.remove(mine)
            ordered.append(mine)
    return ordered + left


def _checked(problem: PlanningProblem, tours: Tours, seconds: float,
             tour_cost: Callable[..., float]) -> dict[str, Any]:
    """A peer's routes checked by `check_routes` and re-costed on the problem's matrix."""
    from deploy.bench_solvers import check_routes

    errors = check_routes(problem, tours)
    makespan = max(tour_cost(problem.dist, t) for t in tours) if tours else None
    return {"makespan": None if errors else makespan, "seconds": seconds, "errors": errors,
            "tours": tours}
