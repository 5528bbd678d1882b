"""The default planner (beyond the paper): multi-depot min-max open routing by ACS + local search.

Problem: split the required nodes among m robots, each walking from its own start to the common
goal over the metric closure, so that the longest walk is as short as possible.

Algorithm, and why:

1. First plan: a greedy build ("extend the shortest route": at each step the route with the
   smallest completion cost, cost so far + the way out, takes its nearest unplanned node), or
   the caller's warm start (`initial`) with the nodes it lacks inserted greedily; then local
   search (`localsearch`): 2-opt and Or-opt inside routes, relocate (runs of 1-3), swap and
   2-opt* out of the longest route, every candidate move of a kind scored at once in numpy
   (no Python loop per candidate move). Above `GRANULAR` required nodes the inter-route moves
   are pruned to candidate lists (each node's `CANDIDATES` nearest required nodes).
2. ACS (at most `acs_iterations`, none after a warm start): ants build all m routes in
   parallel, one step for every ant at a time, each extending its currently shortest route
   with the ACS rule on a node-to-node pheromone matrix (the next-node choice is one numpy
   expression over ants x candidates); local search on the iteration-best ant (memoised);
   the ACS global update on the best-so-far edges.
3. Ruin and recreate (`lns`), the phase that does most of the improving: remove a seed visit
   (half of the time from the longest route) and its nearest planned neighbours, so the cut
   crosses the borders between routes; insert them again one by one where they raise the
   makespan least, then cost least (randomised a little); local search on the touched routes.
   A worse plan is still taken as the current one within a threshold that shrinks to 0 over
   the phase (record-to-record acceptance); the best is kept apart.
4. Plans are compared by their costs sorted from the largest down, lexicographically: the
   makespan first, then the next-longest route, and so on.
5. Stop as soon as the makespan meets the lower bound (then it is optimal); otherwise phase 3
   ends after `lns_iterations` or `lns_stall` iterations without improvement, or, under a
   time budget, when the budget is spent. A final polishing local search also shortens the
   routes that are not the longest (less walking for the robots that finish early).

Anytime: the best plan so far is complete and valid from the first plan on; a time budget,
`should_stop` or a KeyboardInterrupt ends the search and returns it. The budget and the stop
test are polled between local-search moves, so they are honoured within milliseconds.

On the min-max mTSP benchmarks in ../shared/benchmarks/mtsp (closed tours: start = goal =
depot) a 10 s budget lands within about 0-2.5 % of the best known values.

Determinism: every random draw comes from the injected generator in a fixed order, and every
tie is broken by index, so the same problem, seed and parameters give the same plan. Only a
time budget or a stop request that actually cuts the run can make two runs differ.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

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
from .lns import insert_visits, neighbour_lists, ruin
from .localsearch import local_search, path_cost
from .problem import (
    AcsParams,
    PlanningProblem,
    PlanResult,
    Reduced,
    reduce_problem,
)

# Length of the candidate lists (nearest required nodes) that prune the inter-route moves.
CANDIDATES = 8
# Above this many required nodes the inter-route moves are scored on the candidate lists only.
GRANULAR = 400
# The ACS phase runs at most ceil(ACS_WORK / required nodes) iterations (and acs_iterations).
ACS_WORK = 2000


class _Memo:
    """Local search results memoised by the solution's routes (tuples of local node indices)."""

    def __init__(self, D: np.ndarray, eps: float, knn: np.ndarray | None,
                 stop: Callable[[], bool]) -> None:
        self.D = D
        self.eps = eps
        self.knn = knn
        self.stop = stop
        self.cache: dict[tuple[tuple[int, ...], ...], list[np.ndarray]] = {}

    def improve(self, paths: list[np.ndarray]) -> list[np.ndarray]:
        key = tuple(tuple(p.tolist()) for p in paths)
        hit = self.cache.get(key)
        if hit is None:
            hit = local_search(self.D, [p.copy() for p in paths], self.eps, stop=self.stop,
                               knn=self.knn)
            if not self.stop():  # a cut-short search is not the converged result
                self.cache[key] = hit
        return [p.copy() for p in hit]


class _Best:
    """The best plan so far (anytime: always a complete, valid plan once the first exists)."""

    def __init__(self, D: np.ndarray, eps: float) -> None:
        self.D = D
        self.eps = eps
        self.paths: list[np.ndarray] | None = None
        self.key = np.array([np.inf])

    def offer(self, paths: list[np.ndarray]) -> bool:
        key = sorted_key([path_cost(self.D, p) for p in paths])
        if self.paths is None or lex_less(key, self.key, self.eps):
            self.paths, self.key = [p.copy() for p in paths], key
            return True
        return False


def _warm_start(red: Reduced, initial: Sequence[Sequence[int]]) -> tuple[list[np.ndarray],
                                                                            np.ndarray]:
    """The caller's routes in local indices, and the pool nodes none of them holds.

    initial[k] lists robot k's visits in order (original indices; its start first and the goal
    last may be included or not). Nodes outside the pool and repeats are dropped, first
    occurrence kept.
    """
    m = len(red.starts)
    if len(initial) != m:
        raise ValueError(f"initial: {len(initial)} routes for {m} robots")
    local = {int(v): i for i, v in enumerate(red.nodes)}
    taken = np.zeros(red.n, dtype=bool)
    paths = []
    for k, route in enumerate(initial):
        seq = []
        for v in route:
            i = local.get(int(v))
            if i is not None and red.pool[i] and not taken[i]:
                taken[i] = True
                seq.append(i)
        paths.append(np.array([red.starts[k], *seq, red.goal], dtype=np.intp))
    return paths, np.flatnonzero(red.pool & ~taken)


def _insertion_order(D: np.ndarray, visits: np.ndarray, goal: int,
                     rng: np.random.Generator) -> np.ndarray:
    """Random order, farthest from the goal first, or nearest first (one draw picks)."""
    kind = int(rng.integers(3))
    if kind == 0:
        return visits[rng.permutation(visits.size)]
    far = np.argsort(-D[visits, goal], kind="stable")
    return visits[far] if kind == 1 else visits[far[::-1]]


def plan_minmax(
    problem: PlanningProblem,
    *,
    rng: np.random.Generator,
    params: AcsParams = AcsParams(),
    time_budget_s: float | None = None,
    initial: Sequence[Sequence[int]] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> PlanResult:
    """Min-max plan: every required node planned once, the slowest robot as early as possible.

    A robot with nothing to do gets (start, goal). Starts count as visited by whoever stands
    on them. See the module docstring for the algorithm.

    time_budget_s caps the whole call; the result is the best plan found by then. should_stop
    is polled between moves and iterations: once it returns True the best plan so far is
    returned (a coordinator can end planning early this way). A KeyboardInterrupt during the
    search does the same. Both make the plan depend on timing; without them (and without a
    budget) the plan depends only on the problem, the seed and the parameters.

    initial: a warm start, one route per robot (visits in original indices, see
    `_warm_start`): used as the first plan after the nodes it lacks are inserted greedily;
    the ACS phase is then skipped and the ruin-and-recreate phase improves it.
    """
    t0 = time.perf_counter()
    deadline = None if time_budget_s is None else t0 + time_budget_s

    def stop() -> bool:
        if deadline is not None and time.perf_counter() >= deadline:
            return True
        return should_stop is not None and bool(should_stop())

    lb = lower_bound(problem)
    red = reduce_problem(problem)
    D, goal, starts, pool = red.D, red.goal, red.starts, red.pool
    scale = max(1.0, float(D.max()))
    eps = 1e-9 * scale
    iterations = 0
    best = _Best(D, eps)
    if not pool.any():
        best.offer([np.array([s, goal], dtype=np.intp) for s in starts])
    else:
        n_pool = int(pool.sum())
        eta_beta = np.power(heuristic(D), params.beta)
        knn = neighbour_lists(D, pool, max(CANDIDATES, params.ruin_max))
        ls_knn = knn[:, :CANDIDATES] if n_pool > GRANULAR else None
        try:
            if initial is not None:
                first, missing = _warm_start(red, initial)
                costs = np.array([path_cost(D, p) for p in first])
                order = missing[np.argsort(-D[missing, goal], kind="stable")]
                first, _ = insert_visits(D, first, costs, order, float(costs.max()))
            else:
                greedy = Pheromone(eta_beta, 1.0, params.alpha)
                nodes, robots, _ = construct(D, greedy, starts, pool, goal, 1, 1.0, None)
                first = ant_paths(nodes, robots, 0, starts, goal)
            best.offer(first)
            best.offer(local_search(D, first, eps, stop=stop, knn=ls_knn))
            if initial is None and not stop():
                iterations += _acs_phase(red, params, rng, best, eps, lb, stop, ls_knn,
                                         eta_beta)
            if not stop() and n_pool >= 2:
                iterations += _lns_phase(red, params, rng, best, eps, lb, stop, knn, ls_knn,
                                         t0, deadline)
            if not stop():
                assert best.paths is not None
                best.offer(local_search(D, best.paths, eps, polish=True, stop=stop,
                                        knn=ls_knn, bound=lb))
        except KeyboardInterrupt:
            if best.paths is None:
                raise
    assert best.paths is not None
    return PlanResult.of("minmax", problem, tuple(red.to_tour(p) for p in best.paths), lb, t0,
                         iterations)


def _acs_phase(red: Reduced, params: AcsParams, rng: np.random.Generator, best: _Best,
               eps: float, lb: float, stop: Callable[[], bool],
               ls_knn: np.ndarray | None, eta_beta: np.ndarray) -> int:
    """ACS iterations: ants built in parallel, local search on the iteration-best, the global
    update on the best-so-far; returns the iterations run."""
    D, goal, starts, pool = red.D, red.goal, red.starts, red.pool
    memo = _Memo(D, eps, ls_knn, stop)
    l_nn = float(best.key[0])
    tau0 = params.tau0 if params.tau0 is not None else 1.0 / (red.n * max(l_nn, 1e-12))
    pher = Pheromone(eta_beta, tau0, params.alpha)
    stall = 0
    it = 0
    # each iteration costs a local search from scratch: fewer of them on large problems
    limit = min(params.iterations, params.acs_iterations,
                -(-ACS_WORK // max(1, int(pool.sum()))))
    while best.key[0] > lb + eps and it < limit and not stop():
        it += 1
        nodes, robots, costs = construct(
            D, pher, starts, pool, goal, params.ants, params.q0, rng, xi=params.xi
        )
        cand = memo.improve(ant_paths(nodes, robots, best_ant(costs), starts, goal))
        stall = 0 if best.offer(cand) else stall + 1
        assert best.paths is not None
        i, j = path_edges(best.paths)
        pher.deposit(i, j, params.rho, params.rho * params.q / max(best.key[0], 1e-12))
        if stall >= params.stall:
            break
    return it


def _lns_phase(red: Reduced, params: AcsParams, rng: np.random.Generator, best: _Best,
               eps: float, lb: float, stop: Callable[[], bool], knn: np.ndarray,
               ls_knn: np.ndarray | None, t0: float, deadline: float | None) -> int:
    """Ruin and recreate from the best plan so far, local search on the touched routes; a
    worse plan is accepted as the current one while within a threshold that shrinks to 0
    over the phase (by iterations, or by time under a budget). Returns the iterations run."""
    D, goal = red.D, red.goal
    assert best.paths is not None
    cur = [p.copy() for p in best.paths]
    cur_costs = np.array([path_cost(D, p) for p in cur])
    n_pool = int(red.pool.sum())
    q_hi = max(2, min(params.ruin_max, n_pool // 3 + 1))
    q_lo = min(params.ruin_min, q_hi)
    # Without a budget the phase is bounded by iterations (so the plan is reproducible);
    # under a budget it runs until the budget is spent or it stalls ten times as long.
    planned = (params.lns_iterations if params.lns_iterations is not None
               else int(np.clip(150_000 // n_pool, 100, 1000)))
    cap = planned if deadline is None else 2**62
    stall_cap = params.lns_stall if deadline is None else 10 * params.lns_stall
    horizon = max(1, planned)
    stall = 0
    it = 0
    while best.key[0] > lb + eps and it < cap and not stop():
        it += 1
        q = int(rng.integers(q_lo, q_hi + 1))
        part, removed, touched = ruin(cur, cur_costs, knn, q, rng, eps)
        part_costs = np.array([path_cost(D, p) for p in part])
        order = _insertion_order(D, removed, goal, rng)
        cand, _ = insert_visits(D, part, part_costs, order, float(best.key[0]), rng,
                                params.noise)
        touched |= {k for k in range(len(cand)) if len(cand[k]) != len(part[k])}
        cand = local_search(D, cand, eps, dirty=touched, stop=stop, knn=ls_knn)
        c_costs = np.array([path_cost(D, p) for p in cand])
        stall = 0 if best.offer(cand) else stall + 1
        if deadline is not None:
            frac = (time.perf_counter() - t0) / max(deadline - t0, 1e-9)
        else:
            frac = it / horizon
        thr = params.accept * max(0.0, 1.0 - frac) * float(best.key[0])
        if float(c_costs.max()) <= float(cur_costs.max()) + thr:
            cur, cur_costs = cand, c_costs
        if stall >= stall_cap:
            break
    return it
