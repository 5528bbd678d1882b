"""The min-max planner as an anytime, warm-startable search: time budget, stop request,
interrupt, warm start (`initial`), and the re-plan built on them."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from test_planning import grid_graph

from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.planning import AcsParams, PlanningProblem, plan_minmax, validate_plan
from qlacs_kernel.planning.lns import insert_visits, neighbour_lists, ruin
from qlacs_kernel.planning.localsearch import path_cost
from qlacs_kernel.replan import replan


def grid_problem(rows: int, cols: int, robots: int, seed: int = 0) -> PlanningProblem:
    W = grid_graph(rows, cols, np.random.default_rng(seed))
    n = rows * cols
    starts = tuple(1 + (k % 3) for k in range(robots))
    return PlanningProblem(W, 0, starts, tuple(range(1, n)))


def euclid_problem(n: int, m: int, seed: int = 0) -> PlanningProblem:
    xy = np.random.default_rng(seed).random((n, 2)) * 100
    D = np.sqrt(((xy[:, None] - xy[None]) ** 2).sum(-1))
    return PlanningProblem(D, 0, (0,) * m, tuple(range(1, n)))


def test_a_time_budget_caps_the_whole_call() -> None:
    p = grid_problem(20, 25, 8)  # 500 nodes: the first plan alone takes longer than the budget
    for budget in (0.02, 0.3):
        t = time.perf_counter()
        r = plan_minmax(p, rng=np.random.default_rng(0), time_budget_s=budget)
        elapsed = time.perf_counter() - t
        assert validate_plan(p, r) == []
        assert elapsed < budget + 0.5  # the bound and the greedy build are not interruptible


def test_should_stop_returns_the_best_plan_so_far() -> None:
    p = euclid_problem(80, 4)
    calls = []

    def stop() -> bool:
        calls.append(1)
        return len(calls) > 30

    r = plan_minmax(p, rng=np.random.default_rng(0), should_stop=stop)
    assert validate_plan(p, r) == []
    full = plan_minmax(p, rng=np.random.default_rng(0))
    assert full.makespan <= r.makespan + 1e-9
    now = plan_minmax(p, rng=np.random.default_rng(0), should_stop=lambda: True)
    assert validate_plan(p, now) == [] and now.iterations == 0


def test_a_keyboard_interrupt_returns_the_best_plan_so_far() -> None:
    p = euclid_problem(80, 4)
    calls = []

    def stop() -> bool:
        calls.append(1)
        if len(calls) == 50:
            raise KeyboardInterrupt
        return False

    r = plan_minmax(p, rng=np.random.default_rng(0), should_stop=stop)
    assert validate_plan(p, r) == []
    assert len(calls) == 50


def test_warm_start_is_improved_and_completed() -> None:
    p = euclid_problem(60, 4, seed=3)
    first = plan_minmax(p, rng=np.random.default_rng(1), params=AcsParams(lns_iterations=5))
    # the plan itself as a warm start: never worse, and deterministic
    params = AcsParams(lns_iterations=50)
    a = plan_minmax(p, rng=np.random.default_rng(2), params=params, initial=first.tours)
    b = plan_minmax(p, rng=np.random.default_rng(2), params=params, initial=first.tours)
    assert validate_plan(p, a) == []
    assert a.makespan <= first.makespan + 1e-9
    assert replace(a, planning_time_s=0.0) == replace(b, planning_time_s=0.0)
    # routes with nodes missing (a dead robot's), repeated, or not required: repaired
    holes = [list(t[1:-1]) for t in first.tours]
    lost = holes[3]
    holes[3] = []
    holes[0] = holes[0] + holes[0][:2] + [0]
    r = plan_minmax(p, rng=np.random.default_rng(2), params=params, initial=holes)
    assert validate_plan(p, r) == []
    assert set(lost) <= {v for t in r.tours for v in t}
    with pytest.raises(ValueError, match="routes for"):
        plan_minmax(p, rng=np.random.default_rng(2), initial=holes[:2])


def test_ruin_and_recreate_keep_every_visit_once() -> None:
    p = euclid_problem(40, 3, seed=5)
    r = plan_minmax(p, rng=np.random.default_rng(0), params=AcsParams(lns_iterations=0))
    D = p.dist
    paths = [np.array(t) for t in r.tours]
    costs = np.array([path_cost(D, q) for q in paths])
    pool = np.zeros(40, dtype=bool)
    pool[1:] = True
    knn = neighbour_lists(D, pool, 10)
    assert knn.shape == (40, 10) and not np.any(knn == 0)
    assert all(v not in knn[v] for v in range(40))
    rng = np.random.default_rng(0)
    for _ in range(20):
        part, removed, touched = ruin(paths, costs, knn, 7, rng, 1e-9)
        assert len(removed) == 7 and touched
        part_costs = np.array([path_cost(D, q) for q in part])
        new, new_costs = insert_visits(D, part, part_costs, removed, float(costs.max()), rng,
                                       0.2)
        visits = sorted(int(v) for q in new for v in q[1:-1])
        assert visits == list(range(1, 40))
        np.testing.assert_allclose(new_costs, [path_cost(D, q) for q in new])
        paths, costs = new, new_costs


def test_candidate_lists_on_a_large_problem_give_a_balanced_valid_plan() -> None:
    p = euclid_problem(450, 8, seed=2)  # above GRANULAR: inter-route moves on candidate lists
    r = plan_minmax(p, rng=np.random.default_rng(0), params=AcsParams(lns_iterations=30))
    assert validate_plan(p, r) == []
    assert max(r.costs) - min(r.costs) < 0.25 * r.makespan


def test_replan_warm_start_from_the_current_routes() -> None:
    mine = load_mine("2ee")
    starts = {"R1": ("F", 1.0), "R2": ("C", 2.0)}
    left = ["G", "E", "A", "B"]
    current = {"R1": ["G", "E"], "R2": ["B"]}  # A was the dead robot's
    a = replan(mine, starts, left, 3, current=current)
    b = replan(mine, dict(reversed(list(starts.items()))), list(reversed(left)), 3,
               current=current)
    assert a.walks == b.walks
    assert set(left) <= {room for w in a.walks.values() for room, _ in w}
    assert a.makespan >= a.lower_bound - 1e-9
