"""A lower bound on the min-max makespan, and the check every plan can be put through.

The bound is reported beside every plan so a reader can see how far from optimal it can be;
on the paper's 2EE mine it is tight (7 for 2, 3 and 4 robots).
"""

from __future__ import annotations

import math

import numpy as np

from .problem import PlanningProblem, PlanResult, tour_cost


def mst_weight(W: np.ndarray) -> float:
    """Weight of a minimum spanning tree of a complete graph given by a dense matrix (Prim)."""
    n = W.shape[0]
    if n <= 1:
        return 0.0
    in_tree = np.zeros(n, dtype=bool)
    in_tree[0] = True
    best = W[0].astype(np.float64).copy()
    total = 0.0
    for _ in range(n - 1):
        cand = np.where(in_tree, np.inf, best)
        j = int(np.argmin(cand))
        total += float(cand[j])
        in_tree[j] = True
        best = np.minimum(best, W[j])
    return total


def lower_bound(problem: PlanningProblem) -> float:
    """The largest of three bounds on any plan's makespan.

    (a) max over required r of min over robots k of dist[s_k, r] + dist[r, goal]: whoever visits
        r walks at least from its start to r and then out, and no robot does it cheaper.
    (b) max over k of dist[s_k, goal]: every robot must get out, even an idle one.
    (c) MST / m, where MST is the minimum spanning tree of the closure restricted to the
        terminals T (starts, required nodes, goal). Read each robot's tour as the sequence of
        terminals it visits: consecutive closure distances sum to at most its cost (triangle
        inequality), and the union of the m sequences is a connected graph on T (each one
        contains the goal, and together they contain every start and required node), so the
        sum of the m costs is at least MST(T) and the largest is at least MST(T) / m.

    Note on (c): the brief's form, the MST over *all* nodes of the closure, is only valid when
    every node of the closure is a terminal: a node nobody has to visit (a far dead-end
    corridor) still adds its edge to a spanning tree of all nodes, so that tree can weigh more
    than the tours of an optimal plan. Restricting the MST to T is valid in every case and is
    exactly the brief's form when all nodes are terminals.
    """
    D = problem.dist
    g = problem.goal
    s = np.array(problem.starts, dtype=np.intp)
    b = float(D[s, g].max())
    a = 0.0
    if problem.required:
        r = np.array(problem.required, dtype=np.intp)
        a = float((D[np.ix_(s, r)] + D[r, g][None, :]).min(axis=0).max())
    t = np.array(problem.terminals, dtype=np.intp)
    c = mst_weight(D[np.ix_(t, t)]) / len(s)
    return float(max(a, b, c))


def pigeonhole_bound(problem: PlanningProblem) -> float:
    """Another bound, from m + 1 rooms far apart: some robot visits two of them (m robots,
    m + 1 rooms), so it walks at least from a start to one, to the other, and out. For a set S
    that is at least min over pairs {i, j} of S of the cheapest such walk, min_k d[s_k, i] +
    d[i, j] + d[j, goal] either way round; S is built greedily (from each room in turn, the
    room whose cheapest pair with those taken is dearest), and the best S kept. Any S gives a
    valid bound. Not part of `lower_bound` (the planner stops on that one, and plans carry
    it); the plan-quality bench certifies with the best of both and `graph_bound`."""
    m = len(problem.starts)
    req = np.array(problem.required, dtype=np.intp)
    if len(req) < m + 1:
        return 0.0
    D, g = problem.dist, problem.goal
    first = D[np.ix_(np.array(problem.starts, dtype=np.intp), req)].min(axis=0)
    walk = first[:, None] + D[np.ix_(req, req)] + D[req, g][None, :]
    pair = np.minimum(walk, walk.T)
    np.fill_diagonal(pair, np.inf)
    best = 0.0
    for seed in range(len(req)):
        taken, cheapest = [seed], pair[seed].copy()
        for _ in range(m):
            cand = cheapest.copy()
            cand[taken] = -np.inf
            nxt = int(np.argmax(cand))
            taken.append(nxt)
            cheapest = np.minimum(cheapest, pair[nxt])
        best = max(best, float(pair[np.ix_(taken, taken)].min()))
    return best


def validate_plan(
    problem: PlanningProblem, result: PlanResult, *, full_coverage: bool = False
) -> list[str]:
    """Everything wrong with a plan, one message each; [] if it is valid.

    Always: one tour per robot, node indices in range, tours[k] starts at starts[k] and ends at
    the goal, no node twice in a tour (a start that is the goal may open and close it), every
    required node covered (a start counts for the robot standing on it), costs equal to the sums
    along the tours, makespan = max(costs), the reported bound equal to `lower_bound` and not
    above the makespan.
    full_coverage=False (min-max plans): no required node in two tours unless it is the start
    of every tour holding it (a shared start). full_coverage=True (paper plans): instead, every
    tour alone covers every required node.
    """
    errs: list[str] = []
    n = problem.dist.shape[0]
    m = problem.n_robots
    tours = result.tours
    if len(tours) != m:
        errs.append(f"{len(tours)} tours for {m} robots")
    good: list[tuple[int, tuple[int, ...]]] = []
    for k, tour in enumerate(tours):
        if len(tour) < 2:
            errs.append(f"tour {k} has fewer than 2 nodes: {tour}")
            continue
        if not all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in tour):
            errs.append(f"tour {k} holds a non-integer node: {tour}")
            continue
        if any(not 0 <= v < n for v in tour):
            errs.append(f"tour {k} holds a node out of range 0..{n - 1}: {tour}")
            continue
        tour = tuple(int(v) for v in tour)
        if k < m and tour[0] != problem.starts[k]:
            want = problem.starts[k]
            errs.append(f"tour {k} starts at {tour[0]}, not at its robot's start {want}")
        if tour[-1] != problem.goal:
            errs.append(f"tour {k} ends at {tour[-1]}, not at the goal {problem.goal}")
        body = tour[:-1] if tour[0] == tour[-1] == problem.goal else tour
        if len(set(body)) != len(body) or problem.goal in tour[1:-1]:
            errs.append(f"tour {k} visits a node twice: {tour}")
        good.append((k, tour))
    covered = {v for _, t in good for v in t}
    missing = [r for r in problem.required if r not in covered]
    if missing:
        errs.append(f"required nodes not covered: {missing}")
    if full_coverage:
        for k, t in good:
            lack = [r for r in problem.required if r not in t]
            if lack:
                errs.append(f"tour {k} is not full-coverage, it misses {lack}")
    else:
        for r in problem.required:
            holders = [t for _, t in good if r in t]
            if len(holders) > 1 and any(t[0] != r for t in holders):
                errs.append(f"required node {r} is planned in {len(holders)} tours")
    errs.extend(_check_numbers(problem, result, good))
    return errs


def _check_numbers(
    problem: PlanningProblem, result: PlanResult, good: list[tuple[int, tuple[int, ...]]]
) -> list[str]:
    errs: list[str] = []
    costs = result.costs
    if len(costs) != len(result.tours):
        errs.append(f"{len(costs)} costs for {len(result.tours)} tours")
        return errs
    scale = max(1.0, abs(float(result.makespan)) if math.isfinite(result.makespan) else 1.0)
    tol = 1e-9 * scale
    for k, t in good:
        true = tour_cost(problem.dist, t)
        if not abs(float(costs[k]) - true) <= tol:
            errs.append(f"cost {k} is {costs[k]}, the tour sums to {true}")
    if costs and not abs(float(result.makespan) - max(float(c) for c in costs)) <= tol:
        errs.append(f"makespan {result.makespan} is not max(costs) {max(costs)}")
    lb = lower_bound(problem)
    if not abs(float(result.lower_bound) - lb) <= tol:
        errs.append(f"lower_bound {result.lower_bound} differs from lower_bound() {lb}")
    if not float(result.makespan) >= lb - tol:
        errs.append(f"makespan {result.makespan} is below the lower bound {lb}: a bug")
    if result.planner not in ("minmax", "paper"):
        errs.append(f"unknown planner {result.planner!r}")
    if result.iterations < 0 or not result.planning_time_s >= 0:
        errs.append("negative iterations or planning time")
    return errs
