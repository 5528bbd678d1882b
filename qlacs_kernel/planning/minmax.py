"""The default planner (beyond the paper): multi-depot min-max open routing by ACS + local search.

Problem: split the required nodes among m robots, each walking from its own start to the common
goal over the metric closure, so that the longest walk is as short as possible.

Algorithm, and why:

1. Construction ("extend the shortest route"): every ant builds all m routes at once. At each
   step it takes the route with the smallest completion cost (cost so far + the way out to the
   goal) and extends it with the ACS rule on a node-to-node pheromone matrix. Growing the
   currently cheapest route keeps the routes balanced while they are built, which is what the
   min-max objective rewards, with no assignment step to tune. All ants step in parallel, so
   the next-node choice is one numpy expression over ants x candidates.
2. Local search on the iteration-best ant (and on a greedy nearest-neighbour seed, which is
   the first best-so-far): 2-opt and Or-opt inside routes, and relocate (runs of 1-3), swap
   and 2-opt* out of the longest route (`localsearch`). Construction alone balances but
   zig-zags; the local search removes that. Results are memoised per solution, because a
   converged colony keeps producing the same one.
3. ACS global update on the best-so-far solution's edges: tau = (1 - rho) tau + rho Q / makespan.
4. Solutions are compared by their costs sorted from the largest down, lexicographically: the
   makespan first, then the next-longest route, and so on.
5. Stop at `iterations`, after `stall` iterations without improvement, as soon as the makespan
   meets the lower bound (then it is optimal), or when the time budget is spent (checked
   between iterations). Then one polishing local search also shortens the routes that are not
   the longest (less walking for the robots that finish early; the makespan cannot grow).

On the min-max mTSP benchmarks in ../shared/benchmarks/mtsp (closed tours: start = goal =
depot) the default parameters land within about 0-2 % of the best known values.

Determinism: every random draw comes from the injected generator in a fixed order, and every
tie is broken by index, so the same problem and seed give the same plan. Only a time budget
that actually cuts the run can make two runs differ.
"""

from __future__ import annotations

import time

import numpy as np

from .acs import (
    Pheromone,
    ant_paths,
    best_ant,
    construct,
    heuristic,
    lex_less,
    path_edges,
    sorted_key,
)
from .bounds import lower_bound
from .localsearch import local_search, path_cost
from .problem import AcsParams, PlanningProblem, PlanResult, reduce_problem, tour_cost


class _Memo:
    """Local search results memoised by the solution's routes (tuples of local node indices)."""

    def __init__(self, D: np.ndarray, eps: float) -> None:
        self.D = D
        self.eps = eps
        self.cache: dict[tuple[tuple[int, ...], ...], list[np.ndarray]] = {}

    def improve(self, paths: list[np.ndarray]) -> list[np.ndarray]:
        key = tuple(tuple(p.tolist()) for p in paths)
        hit = self.cache.get(key)
        if hit is None:
            hit = local_search(self.D, [p.copy() for p in paths], self.eps)
            self.cache[key] = hit
        return [p.copy() for p in hit]


def plan_minmax(
    problem: PlanningProblem,
    *,
    rng: np.random.Generator,
    params: AcsParams = AcsParams(),
    time_budget_s: float | None = None,
) -> PlanResult:
    """Min-max plan: every required node planned once, the slowest robot as early as possible.

    A robot with nothing to do gets (start, goal). Starts count as visited by whoever stands
    on them. See the module docstring for the algorithm. A time budget is checked between
    iterations; the greedy seed and its local search always run (the plan must be valid),
    and the final polish is skipped once the budget is spent.
    """
    t0 = time.perf_counter()
    deadline = None if time_budget_s is None else t0 + time_budget_s
    lb = lower_bound(problem)
    red = reduce_problem(problem)
    D, goal, starts, pool = red.D, red.goal, red.starts, red.pool
    n = red.n
    scale = max(1.0, float(D.max()))
    eps = 1e-9 * scale
    iterations = 0
    if not pool.any():
        best = [np.array([s, goal], dtype=np.intp) for s in starts]
    else:
        eta_beta = np.power(heuristic(D), params.beta)
        memo = _Memo(D, eps)
        greedy = Pheromone(eta_beta, 1.0, params.alpha)
        nodes, robots, nn_costs = construct(D, greedy, starts, pool, goal, 1, 1.0, None)
        l_nn = float(nn_costs[0].max())
        tau0 = params.tau0 if params.tau0 is not None else 1.0 / (n * max(l_nn, 1e-12))
        pher = Pheromone(eta_beta, tau0, params.alpha)
        best = memo.improve(ant_paths(nodes, robots, 0, starts, goal))
        best_key = sorted_key([path_cost(D, p) for p in best])
        stall = 0
        while best_key[0] > lb + eps and iterations < params.iterations:
            if deadline is not None and time.perf_counter() >= deadline:
                break
            iterations += 1
            nodes, robots, costs = construct(
                D, pher, starts, pool, goal, params.ants, params.q0, rng, xi=params.xi
            )
            cand = memo.improve(ant_paths(nodes, robots, best_ant(costs), starts, goal))
            key = sorted_key([path_cost(D, p) for p in cand])
            if lex_less(key, best_key, eps):
                best, best_key, stall = cand, key, 0
            else:
                stall += 1
            i, j = path_edges(best)
            pher.deposit(i, j, params.rho, params.rho * params.q / max(best_key[0], 1e-12))
            if stall >= params.stall:
                break
        if deadline is None or time.perf_counter() < deadline:
            best = local_search(D, best, eps, polish=True)
    tours = tuple(red.to_tour(p) for p in best)
    costs = tuple(tour_cost(problem.dist, t) for t in tours)
    return PlanResult(
        planner="minmax",
        tours=tours,
        costs=costs,
        makespan=max(costs),
        lower_bound=lb,
        planning_time_s=time.perf_counter() - t0,
        iterations=iterations,
    )
