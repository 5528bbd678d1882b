"""The paper's planner (section 3.3): ACS routes that cover every room, walked in full.

"The ACS class ... must provide two optimized paths for the robots coming from the two
entrances"; "the best path from both directions is selected and used as input in QL". Read
literally: with robots at two distinct entrances s and t, one colony finds the best path from s
to t through every room, and the robots walk it from both ends (those at s forward, those at t
backward), each then leaving to the outside; the broadcast makes each skip what another
already inspected. On 2EE that path is F-G-E-D-A-B-C (Table 4's order), which gives Table 5's
split F,G,E,D / C,B,A and a makespan of 11. With one entrance, or more than two, every
entrance gets its own full-coverage tour to the outside.

Construction uses eq 2 (eta = 1/D), eq 5 (random proportional rule) and the roulette wheel of
eqs 6-8, with ACS's pseudo-random proportional rule on top (q0; q0 = 0 is eq 5 alone) and ACS's
local update after every step. After each iteration eq 4 is applied as ACS's global update on
the best-so-far path's edges, with eq 3's delta-tau = Q / L_best: tau = (1 - rho) tau +
Q / L_best. Only those edges are updated (ACS); evaporating every edge, Ant System style, would
drive the untried edges below tau0.

Ties. The paper's mine has several best paths of equal cost (2EE: F-G-E-D-A-B-C and its mirror
F-D-A-B-E-G-C, both 10). Among paths of equal cost the colony keeps the one that comes first in
the mine's room order (node index order), so the plan does not depend on which of them an ant
happened to find first.
"""

from __future__ import annotations

import time

import numpy as np

from .acs import Pheromone, construct, heuristic
from .bounds import lower_bound
from .problem import AcsParams, PlanningProblem, PlanResult, reduce_problem


def _colony(
    D: np.ndarray,
    eta_beta: np.ndarray,
    start: int,
    pool: np.ndarray,
    goal: int,
    params: AcsParams,
    rng: np.random.Generator,
    deadline: float | None,
) -> tuple[np.ndarray, float, int]:
    """Single-robot ACS; returns (best path, its cost, iterations run).

    At least one iteration always runs, so a tight time budget still yields an ACS tour.
    """
    n = D.shape[0]
    starts = np.array([start], dtype=np.intp)
    if not pool.any():
        return np.array([start, goal], dtype=np.intp), float(D[start, goal]), 0
    greedy = Pheromone(eta_beta, 1.0, params.alpha)
    _, _, nn_cost = construct(D, greedy, starts, pool, goal, 1, 1.0, None)
    l_nn = float(nn_cost[0, 0])
    tau0 = params.tau0 if params.tau0 is not None else 1.0 / (n * max(l_nn, 1e-12))
    pher = Pheromone(eta_beta, tau0, params.alpha)
    best_path: np.ndarray | None = None
    best_cost = np.inf
    eps = 1e-9 * max(1.0, l_nn)
    stall = 0
    it = 0
    for it in range(1, params.iterations + 1):  # noqa: B007 (it is the count returned)
        nodes, _, costs = construct(
            D, pher, starts, pool, goal, params.ants, params.q0, rng, xi=params.xi
        )
        a = _first_best(nodes, costs[:, 0], eps)
        cost = float(costs[a, 0])
        path = np.concatenate(([start], nodes[a], [goal])).astype(np.intp)
        if cost < best_cost - eps:
            best_cost, best_path, stall = cost, path, 0
        else:
            stall += 1
            if cost <= best_cost + eps and tuple(path) < tuple(best_path):  # type: ignore[arg-type]
                best_path = path  # an equal-cost path earlier in room order
        assert best_path is not None
        delta = params.q / max(best_cost, 1e-12)  # eq 3
        pher.deposit(best_path[:-1], best_path[1:], params.rho, delta)  # eq 4
        if stall >= params.stall:
            break
        if deadline is not None and time.perf_counter() >= deadline:
            break
    assert best_path is not None
    return best_path, best_cost, it


def _first_best(nodes: np.ndarray, costs: np.ndarray, eps: float) -> int:
    """The ant with the least cost; among equal costs the one whose path comes first."""
    best = float(costs.min())
    tied = np.flatnonzero(costs <= best + eps)
    return int(min(tied, key=lambda a: tuple(nodes[a].tolist())))


def plan_paper(
    problem: PlanningProblem,
    *,
    rng: np.random.Generator,
    params: AcsParams = AcsParams(),
    time_budget_s: float | None = None,
) -> PlanResult:
    """The paper's plan: a full-coverage route for every robot, walked in full.

    Two distinct entrances: one best covering path between them, walked from both ends.
    Otherwise one full-coverage tour to the goal per distinct entrance (robots sharing an
    entrance share its route). Colonies run one after the other on the same `rng`, so the plan
    is reproducible from a seed; a time budget is split evenly between them (each still runs
    at least one iteration). Iterations are summed over the colonies.
    """
    t0 = time.perf_counter()
    red = reduce_problem(problem, exclude=())
    eta_beta = np.power(heuristic(red.D), params.beta)
    entrances = sorted({int(s) for s in red.starts})
    routes: dict[int, list[int]] = {}
    total_it = 0
    if len(entrances) == 2:
        s, t = entrances  # the end earlier in room order is the path's start: no mirror flip
        pool = red.pool.copy()
        pool[[s, t]] = False
        deadline = None if time_budget_s is None else t0 + time_budget_s
        path, _, total_it = _colony(red.D, eta_beta, s, pool, t, params, rng, deadline)
        forward = path.tolist()
        routes[s] = forward + [red.goal]
        routes[t] = forward[::-1] + [red.goal]
    else:
        for k, s in enumerate(entrances):
            pool = red.pool.copy()
            pool[s] = False
            deadline = (None if time_budget_s is None
                        else t0 + time_budget_s * (k + 1) / len(entrances))
            path, _, it = _colony(red.D, eta_beta, s, pool, red.goal, params, rng, deadline)
            routes[s] = path.tolist()
            total_it += it
    tours = tuple(red.to_tour(routes[int(s)]) for s in red.starts)
    return PlanResult.of("paper", problem, tours, lower_bound(problem), t0, total_it)
