"""Tests for qlacs_kernel.planning: the paper's ACS planner, the min-max planner, the bound, the
plan checker.

The paper's mine 2EE is built from the shared ground truth (node order F G E D A B C H) and
every number asserted for it comes from that file. Random instances are small connected graphs
with positive integer costs, closed by Floyd-Warshall, so the brute-force optimum is cheap.
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qlacs_kernel.planning import (
    AcsParams,
    PlanningProblem,
    PlanResult,
    lower_bound,
    mst_weight,
    plan_minmax,
    plan_paper,
    select_next,
    tour_cost,
    transition_probabilities,
    validate_plan,
)
from qlacs_kernel.planning.acs import Pheromone, construct, heuristic

# The shared ground truth sits beside the repository (../shared); CI may not have it, so the
# same facts are embedded below and checked against the file whenever it is there.
GROUND_TRUTH = Path(__file__).resolve().parents[2] / "shared" / "data" / "2ee_ground_truth.json"
EE_EMBEDDED = {
    "shortest_path_order": ["F", "G", "E", "D", "A", "B", "C", "H"],
    "shortest_path": [
        [0, 1, 1, 1, 3, 3, 2, 1],
        [1, 0, 2, 2, 4, 2, 1, 2],
        [1, 2, 0, 2, 4, 2, 3, 2],
        [1, 2, 2, 0, 2, 4, 3, 2],
        [3, 4, 4, 2, 0, 2, 3, 4],
        [3, 2, 2, 4, 2, 0, 1, 2],
        [2, 1, 3, 3, 3, 1, 0, 1],
        [1, 2, 2, 2, 4, 2, 1, 0],
    ],
    "optimal_makespan": {
        "1 robot from F": 11,
        "1 robot from C": 11,
        "2 robots from F, C": 7,
        "3 robots from F, C, C": 7,
        "4 robots from F, C, F, C": 7,
    },
}


# ---------------------------------------------------------------------------------- helpers


def floyd_warshall(W: np.ndarray) -> np.ndarray:
    D = W.copy()
    for k in range(D.shape[0]):
        D = np.minimum(D, D[:, k, None] + D[None, k, :])
    return D


def random_graph(n: int, rng: np.random.Generator, extra: int, wmax: int = 9) -> np.ndarray:
    """Closure of a random connected graph: a random tree plus `extra` random edges."""
    W = np.full((n, n), np.inf)
    np.fill_diagonal(W, 0.0)
    for v in range(1, n):
        u = int(rng.integers(0, v))
        W[u, v] = W[v, u] = float(rng.integers(1, wmax + 1))
    for _ in range(extra):
        u, v = rng.choice(n, size=2, replace=False)
        W[u, v] = W[v, u] = min(W[u, v], float(rng.integers(1, wmax + 1)))
    return floyd_warshall(W)


def grid_graph(rows: int, cols: int, rng: np.random.Generator) -> np.ndarray:
    n = rows * cols
    W = np.full((n, n), np.inf)
    np.fill_diagonal(W, 0.0)
    for r in range(rows):
        for c in range(cols):
            u = r * cols + c
            for v in ([u + 1] if c + 1 < cols else []) + ([u + cols] if r + 1 < rows else []):
                W[u, v] = W[v, u] = float(rng.integers(1, 10))
    return floyd_warshall(W)


def random_problem(seed: int, n_max: int = 9, m_max: int = 3) -> PlanningProblem:
    """A small instance: some nodes required, starts possibly shared, the goal excluded."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, n_max + 1))
    D = random_graph(n, rng, extra=int(rng.integers(0, n)))
    goal = int(rng.integers(0, n))
    others = [v for v in range(n) if v != goal]
    m = int(rng.integers(1, m_max + 1))
    starts = tuple(int(rng.choice(others)) for _ in range(m))
    k = int(rng.integers(0, len(others) + 1))
    required = tuple(int(v) for v in rng.choice(others, size=k, replace=False))
    return PlanningProblem(D, goal, starts, required)


def brute_force_makespan(p: PlanningProblem) -> float:
    """Exact min-max optimum: every assignment of the pool to the robots, and for each robot
    the best open path over its share (Held-Karp over subsets of the pool)."""
    D, g, starts = p.dist, p.goal, p.starts
    pool = [r for r in p.required if r not in starts]
    k = len(pool)
    full = 1 << k
    best_path: dict[int, list[float]] = {}
    for s in set(starts):
        # dp[mask][j]: cheapest path from s visiting exactly mask, ending at pool[j]
        dp = np.full((full, max(k, 1)), np.inf)
        for j in range(k):
            dp[1 << j, j] = D[s, pool[j]]
        for mask in range(1, full):
            for j in range(k):
                if not mask >> j & 1 or not np.isfinite(dp[mask, j]):
                    continue
                for t in range(k):
                    if not mask >> t & 1:
                        nxt = mask | 1 << t
                        dp[nxt, t] = min(dp[nxt, t], dp[mask, j] + D[pool[j], pool[t]])
        out = [float(D[s, g])] + [
            min(dp[mask, j] + D[pool[j], g] for j in range(k) if mask >> j & 1)
            for mask in range(1, full)
        ]
        best_path[s] = out
    best = np.inf
    for assign in itertools.product(range(len(starts)), repeat=k):
        masks = [0] * len(starts)
        for j, a in enumerate(assign):
            masks[a] |= 1 << j
        best = min(best, max(best_path[starts[a]][masks[a]] for a in range(len(starts))))
    return float(best)


def load_2ee() -> dict:
    return json.loads(GROUND_TRUTH.read_text()) if GROUND_TRUTH.exists() else EE_EMBEDDED


@pytest.fixture(scope="module")
def ee() -> dict:
    gt = load_2ee()
    order = gt["shortest_path_order"]
    return {
        "D": np.array(gt["shortest_path"], dtype=float),
        "ix": {name: i for i, name in enumerate(order)},
        "order": order,
        "optimal": gt["optimal_makespan"],
    }


def ee_problem(ee: dict, starts: str) -> PlanningProblem:
    ix = ee["ix"]
    return PlanningProblem(
        ee["D"], ix["H"], tuple(ix[c] for c in starts), tuple(ix[c] for c in "ABCDEFG")
    )


def names(ee: dict, tour: tuple[int, ...]) -> str:
    return "".join(ee["order"][i] for i in tour)


# ---------------------------------------------------------------------------------- 2EE


def test_embedded_2ee_copy_matches_the_shared_file() -> None:
    if not GROUND_TRUTH.exists():
        pytest.skip("../shared not present; the embedded copy is used")
    gt = json.loads(GROUND_TRUTH.read_text())
    for key, value in EE_EMBEDDED.items():
        assert gt[key] == value, key


@pytest.mark.parametrize("starts", ["FC", "FCC", "FCFC"])
def test_2ee_minmax_is_optimal_for_every_seed(ee: dict, starts: str) -> None:
    p = ee_problem(ee, starts)
    assert lower_bound(p) == 7.0
    for seed in range(10):
        r = plan_minmax(p, rng=np.random.default_rng(seed))
        assert validate_plan(p, r) == []
        assert r.makespan == 7.0
        assert r.lower_bound == 7.0
        assert r.planner == "minmax"


def test_2ee_minmax_matches_ground_truth_table(ee: dict) -> None:
    opt = ee["optimal"]
    for label, starts in [("2 robots from F, C", "FC"), ("3 robots from F, C, C", "FCC"),
                          ("4 robots from F, C, F, C", "FCFC"), ("1 robot from F", "F"),
                          ("1 robot from C", "C")]:
        r = plan_minmax(ee_problem(ee, starts), rng=np.random.default_rng(0))
        assert r.makespan == opt[label], label


def test_2ee_single_robot_minmax_is_11(ee: dict) -> None:
    p = ee_problem(ee, "F")
    r = plan_minmax(p, rng=np.random.default_rng(3))
    assert r.makespan == 11.0
    assert validate_plan(p, r, full_coverage=True) == []
    assert lower_bound(p) == 8.0  # MST of 2EE (8) beats room A's 3 in + 4 out


def test_2ee_polish_shortens_the_robots_that_finish_early(ee: dict) -> None:
    # with 3 robots the makespan 7 is fixed by room A; the other two need walk only 3 each
    r = plan_minmax(ee_problem(ee, "FCC"), rng=np.random.default_rng(0))
    assert sorted(r.costs) == [3.0, 3.0, 7.0]


@pytest.mark.parametrize(("starts", "seeds"), [("FC", 20), ("FCC", 10)])
def test_2ee_paper_planner_finds_11_for_every_robot(ee: dict, starts: str, seeds: int) -> None:
    p = ee_problem(ee, starts)
    for seed in range(seeds):
        r = plan_paper(p, rng=np.random.default_rng(seed))
        assert r.planner == "paper"
        assert validate_plan(p, r, full_coverage=True) == []
        assert r.costs == (11.0,) * len(starts), (seed, [names(ee, t) for t in r.tours])
        assert r.makespan == 11.0


def test_2ee_paper_route_is_table_4s_path_walked_from_both_ends(ee: dict) -> None:
    # The best F..C path through every room costs 10 twice over (F-G-E-D-A-B-C and its mirror
    # F-D-A-B-E-G-C); the tie goes to the path first in the mine's room order, for every seed.
    p = ee_problem(ee, "FC")
    for seed in range(20):
        r = plan_paper(p, rng=np.random.default_rng(seed))
        assert [names(ee, t) for t in r.tours] == ["FGEDABCH", "CBADEGFH"], seed
    # Robots sharing an entrance share its route; R1's orientation does not flip the path.
    r = plan_paper(ee_problem(ee, "CFC"), rng=np.random.default_rng(0))
    assert [names(ee, t) for t in r.tours] == ["CBADEGFH", "FGEDABCH",
                                               "CBADEGFH"]


def test_2ee_paper_planner_with_q0_zero_is_the_papers_eq5_and_still_finds_11(ee: dict) -> None:
    p = ee_problem(ee, "FC")
    params = AcsParams(q0=0.0)
    for seed in range(10):
        r = plan_paper(p, rng=np.random.default_rng(seed), params=params)
        assert validate_plan(p, r, full_coverage=True) == []
        assert r.costs == (11.0, 11.0)


def test_paper_plan_is_not_a_minmax_plan(ee: dict) -> None:
    p = ee_problem(ee, "FC")
    r = plan_paper(p, rng=np.random.default_rng(0))
    problems = validate_plan(p, r)  # both robots cover everything: rooms planned twice
    assert any("planned in 2 tours" in e for e in problems)


# ---------------------------------------------------------------------------------- eq 5


def test_transition_probabilities_are_eq5() -> None:
    tau = np.array([[0.0, 1.0, 2.0, 3.0], [1.0, 0.0, 1.0, 1.0]])
    eta_beta = np.array([[0.0, 4.0, 1.0, 0.25], [4.0, 0.0, 1.0, 1.0]])  # (1/D)^2
    feasible = np.array([[False, True, True, True], [False, False, True, True]])
    probs = transition_probabilities(tau, eta_beta, feasible, alpha=1.0)
    num0 = np.array([0.0, 4.0, 2.0, 0.75])
    np.testing.assert_allclose(probs[0], num0 / num0.sum())
    np.testing.assert_allclose(probs[1], [0.0, 0.0, 0.5, 0.5])
    sq = transition_probabilities(tau, eta_beta, feasible, alpha=2.0)
    num = np.array([0.0, 4.0, 4.0, 2.25])
    np.testing.assert_allclose(sq[0], num / num.sum())


def test_select_next_q0_one_is_argmax_and_q0_zero_spins_the_wheel() -> None:
    probs = np.tile([0.1, 0.6, 0.0, 0.3], (20000, 1))
    greedy = select_next(probs, 1.0, np.random.default_rng(0))
    assert np.all(greedy == 1)
    wheel = select_next(probs, 0.0, np.random.default_rng(1))
    freq = np.bincount(wheel, minlength=4) / len(wheel)
    assert freq[2] == 0.0  # a zero-probability node is never chosen
    np.testing.assert_allclose(freq, [0.1, 0.6, 0.0, 0.3], atol=0.015)


def test_construction_with_q0_zero_follows_eq5_frequencies() -> None:
    """The planners' own constructor, first step, many ants at once: the empirical choice
    frequencies match eq 5 computed from the same tau and eta."""
    rng = np.random.default_rng(7)
    D = random_graph(6, rng, extra=6)
    goal, start = 5, 0
    pool = np.array([False, True, True, True, True, False])
    eta_beta = heuristic(D) ** 2.0
    pher = Pheromone(eta_beta, 0.5, alpha=1.0)
    pher.deposit(np.array([0, 0]), np.array([3, 4]), rho=0.1, delta=2.0)  # uneven tau
    ants = 20000
    nodes, _, _ = construct(D, pher, np.array([start]), pool, goal, ants, 0.0, rng)
    first = np.bincount(nodes[:, 0], minlength=6) / ants
    expect = transition_probabilities(
        pher.tau[[start]], eta_beta[[start]], pool[None, :], alpha=1.0
    )[0]
    assert expect[0] == expect[5] == 0.0 and np.all(expect[1:5] > 0.02)
    np.testing.assert_allclose(first, expect, atol=0.015)


def test_local_update_counts_every_ant_on_the_edge() -> None:
    eta_beta = np.ones((3, 3))
    pher = Pheromone(eta_beta, 1.0, alpha=1.0)
    pher.tau[:] = 2.0
    i, j = np.array([0, 1, 0]), np.array([1, 0, 2])  # edge 0-1 crossed twice, both ways
    pher.local(i, j, powers=0.9 ** np.arange(4))
    assert pher.tau[0, 1] == pytest.approx(1.0 + 1.0 * 0.81)
    assert pher.tau[1, 0] == pher.tau[0, 1]
    assert pher.tau[0, 2] == pytest.approx(1.0 + 0.9)
    assert pher.weight[0, 1] == pytest.approx(pher.tau[0, 1])


# ---------------------------------------------------------------------------------- determinism


def test_same_seed_same_plan_and_the_rng_is_really_used() -> None:
    rng = np.random.default_rng(5)
    D = random_graph(30, rng, extra=25)
    p = PlanningProblem(D, 0, (1, 2, 3), tuple(range(1, 30)))
    params = AcsParams(iterations=60, stall=30)
    for planner in (plan_minmax, plan_paper):
        a = planner(p, rng=np.random.default_rng(42), params=params)
        b = planner(p, rng=np.random.default_rng(42), params=params)
        assert replace(a, planning_time_s=0.0) == replace(b, planning_time_s=0.0)
        assert a.iterations > 0
        used = np.random.default_rng(42)
        planner(p, rng=used, params=params)
        assert used.random() != np.random.default_rng(42).random()


# ---------------------------------------------------------------------------------- validation


def test_validate_plan_catches_broken_plans(ee: dict) -> None:
    p = ee_problem(ee, "FC")
    good = plan_minmax(p, rng=np.random.default_rng(0))
    assert validate_plan(p, good) == []
    ix = ee["ix"]

    def with_tours(tours: tuple[tuple[int, ...], ...]) -> PlanResult:
        costs = tuple(tour_cost(p.dist, t) for t in tours)
        return replace(good, tours=tours, costs=costs, makespan=max(costs))

    t0, t1 = good.tours
    # a room missing
    dropped = tuple(v for v in t1 if v != ix["A"])
    assert any("not covered" in e for e in validate_plan(p, with_tours((t0, dropped))))
    # a tour that does not end at the goal
    assert any("not at the goal" in e for e in validate_plan(p, with_tours((t0, t1[:-1]))))
    # a tour that does not start at its robot's start
    wrong = (ix["G"], *t0[1:])
    assert any("robot's start" in e for e in validate_plan(p, with_tours((wrong, t1))))
    # a node twice in one tour
    twice = (t0[0], t0[1], t0[1], *t0[2:])
    assert any("twice" in e for e in validate_plan(p, with_tours((twice, t1))))
    # a room planned for both robots
    both = (t0[0], ix["A"], *t0[1:])
    assert any("planned in 2 tours" in e for e in validate_plan(p, with_tours((both, t1))))
    # too few tours
    assert any("tours for 2 robots" in e for e in validate_plan(p, with_tours((t0,))))
    # numbers that do not add up
    assert any("sums to" in e for e in validate_plan(p, replace(good, costs=(1.0, 7.0))))
    assert any("max(costs)" in e for e in validate_plan(p, replace(good, makespan=6.0)))
    assert any("lower_bound" in e for e in validate_plan(p, replace(good, lower_bound=3.0)))
    # full coverage asked of a min-max plan
    assert any("not full-coverage" in e for e in validate_plan(p, good, full_coverage=True))


def test_costs_are_the_sums_along_the_tours(ee: dict) -> None:
    for seed in range(5):
        p = random_problem(100 + seed)
        for planner in (plan_minmax, plan_paper):
            r = planner(p, rng=np.random.default_rng(seed))
            for tour, cost in zip(r.tours, r.costs):
                assert cost == pytest.approx(sum(p.dist[a, b] for a, b in zip(tour, tour[1:])))
            assert r.makespan == max(r.costs)


def test_problem_rejects_bad_input() -> None:
    D = random_graph(4, np.random.default_rng(0), extra=2)
    with pytest.raises(ValueError, match="goal"):
        PlanningProblem(D, 3, (0,), (1, 3))
    with pytest.raises(ValueError, match="out of range"):
        PlanningProblem(D, 3, (7,), (1,))
    with pytest.raises(ValueError, match="at least one robot"):
        PlanningProblem(D, 3, (), (1,))
    bad = D.copy()
    bad[0, 1] = np.inf
    with pytest.raises(ValueError, match="not finite"):
        PlanningProblem(bad, 3, (0,), (1,))
    asym = D.copy()
    asym[0, 1] += 1.0
    with pytest.raises(ValueError, match="symmetric"):
        PlanningProblem(asym, 3, (0,), (1,))
    p = PlanningProblem(D, np.int64(3), (np.int64(0),), (1, 1, 2))
    assert p.required == (1, 2) and isinstance(p.goal, int)
    assert not p.dist.flags.writeable


# ---------------------------------------------------------------------------------- edge cases


def test_degenerate_problems() -> None:
    D = random_graph(5, np.random.default_rng(1), extra=2)
    # nothing to visit but the starts: every robot just walks out (the paper's robots each
    # still cover every room, including the one another robot stands on)
    p = PlanningProblem(D, 4, (0, 1, 1), (0, 1))
    r = plan_minmax(p, rng=np.random.default_rng(0))
    assert r.tours == ((0, 4), (1, 4), (1, 4)) and r.iterations == 0
    assert validate_plan(p, r) == []
    r = plan_paper(p, rng=np.random.default_rng(0))
    assert r.tours == ((0, 1, 4), (1, 0, 4), (1, 0, 4))
    assert validate_plan(p, r, full_coverage=True) == []
    # more robots than rooms
    p = PlanningProblem(D, 4, (0, 0, 0, 0, 0), (1, 2))
    r = plan_minmax(p, rng=np.random.default_rng(0))
    assert validate_plan(p, r) == []
    assert sum(len(t) - 2 for t in r.tours) == 2
    # the start is the goal (closed tours, as in the min-max mTSP benchmarks)
    p = PlanningProblem(D, 0, (0, 0), (1, 2, 3, 4))
    r = plan_minmax(p, rng=np.random.default_rng(0))
    assert validate_plan(p, r) == []
    assert all(t[0] == t[-1] == 0 for t in r.tours)
    # zero-cost doors
    Z = D.copy()
    Z[1, 2] = Z[2, 1] = 0.0
    Z = floyd_warshall(Z)
    p = PlanningProblem(Z, 4, (0, 3), (1, 2))
    for planner in (plan_minmax, plan_paper):
        r = planner(p, rng=np.random.default_rng(0))
        assert validate_plan(p, r, full_coverage=planner is plan_paper) == []


def test_time_budget_caps_the_search() -> None:
    rng = np.random.default_rng(3)
    D = grid_graph(10, 12, rng)
    p = PlanningProblem(D, 0, (1, 12, 13), tuple(range(1, 120)))
    t = time.perf_counter()
    r = plan_minmax(p, rng=np.random.default_rng(0), time_budget_s=0.05)
    elapsed = time.perf_counter() - t
    assert validate_plan(p, r) == []
    assert r.iterations < 200
    assert elapsed < 5.0
    r = plan_paper(p, rng=np.random.default_rng(0), time_budget_s=0.05)
    assert validate_plan(p, r, full_coverage=True) == []
    assert r.iterations >= 3  # every robot still gets at least one iteration


# ---------------------------------------------------------------------------------- bounds


def test_lower_bound_components(ee: dict) -> None:
    D = ee["D"]
    ix = ee["ix"]
    assert mst_weight(D) == 8.0
    # (b): a robot far from the goal with nothing to do
    p = PlanningProblem(D, ix["H"], (ix["A"],), ())
    assert lower_bound(p) == 4.0
    # (c) restricted to the terminals: a far corridor nobody must visit changes nothing
    W = np.full((3, 3), np.inf)
    np.fill_diagonal(W, 0.0)
    W[0, 1] = W[1, 0] = 1.0
    W[1, 2] = W[2, 1] = 100.0
    p = PlanningProblem(floyd_warshall(W), 1, (0,), ())
    assert lower_bound(p) == 1.0


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_lower_bound_never_exceeds_the_optimum(seed: int) -> None:
    p = random_problem(seed, n_max=7, m_max=3)
    opt = brute_force_makespan(p)
    lb = lower_bound(p)
    assert lb <= opt + 1e-9
    r = plan_minmax(p, rng=np.random.default_rng(seed))
    assert validate_plan(p, r) == []
    assert lb - 1e-9 <= opt <= r.makespan + 1e-9


def test_minmax_is_exact_on_tiny_instances() -> None:
    """Seeded, so not flaky: on these 150 instances ACS + local search finds the optimum."""
    for seed in range(150):
        p = random_problem(seed, n_max=8, m_max=3)
        r = plan_minmax(p, rng=np.random.default_rng(seed))
        assert r.makespan == pytest.approx(brute_force_makespan(p)), seed


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10**6))
def test_plans_are_valid_and_above_the_bound_on_random_instances(seed: int) -> None:
    p = random_problem(seed, n_max=14, m_max=4)
    r = plan_minmax(p, rng=np.random.default_rng(seed))
    assert validate_plan(p, r) == []
    assert r.makespan >= r.lower_bound - 1e-9
    q = plan_paper(p, rng=np.random.default_rng(seed), params=AcsParams(iterations=30))
    assert validate_plan(p, q, full_coverage=True) == []
    assert q.makespan >= q.lower_bound - 1e-9


# ---------------------------------------------------------------------------------- scale


def test_300_node_grid_with_4_robots() -> None:
    rng = np.random.default_rng(1)
    D = grid_graph(15, 20, rng)
    n = D.shape[0]
    goal, starts = 0, (1, 20, 21, 2)
    p = PlanningProblem(D, goal, starts, tuple(range(1, n)))
    t = time.perf_counter()
    r = plan_minmax(p, rng=np.random.default_rng(0))
    elapsed = time.perf_counter() - t
    assert validate_plan(p, r) == []
    assert r.makespan >= r.lower_bound
    # a naive split: deal the rooms round-robin, visit them in index order
    pool = [v for v in range(1, n) if v not in starts]
    naive = max(tour_cost(D, (starts[k], *pool[k::4], goal)) for k in range(4))
    assert r.makespan < 0.25 * naive
    # and the four robots share the work
    assert max(r.costs) - min(r.costs) < 0.1 * r.makespan
    assert elapsed < 30.0  # typically 3-6 s on 2 cores


def test_the_polish_skips_only_donors_it_would_score_to_nothing(monkeypatch) -> None:
    """`localsearch._Quiet` skips donors whose routes and receivers did not change since they
    had no move: the search makes the very same moves as scoring every donor every time."""
    from coordinator.routes import mission_problem
    from qlacs_kernel.mine_gen import generate_mine
    from qlacs_kernel.planning import localsearch as ls
    from qlacs_kernel.planning.lns import neighbour_lists
    from qlacs_kernel.planning.problem import reduce_problem

    mine = generate_mine("grid", 300, 2, 3)
    _, problem = mission_problem(mine, {f"R{i}": mine.exits[i % 2] for i in range(24)})
    red = reduce_problem(problem)
    rng = np.random.default_rng(5)
    visits = rng.permutation(np.flatnonzero(red.pool))
    paths = [np.array([s, *visits[k::24], red.goal], dtype=np.intp)
             for k, s in enumerate(red.starts)]
    knn = neighbour_lists(red.D, red.pool, 10)[:, :8]
    scored = made = 0
    real, make = ls._moves, ls._Routes.make

    def counted(*args):
        nonlocal scored
        scored += 1
        return real(*args)

    def moved(self, *args):
        nonlocal made
        made += 1
        return make(self, *args)

    monkeypatch.setattr(ls, "_moves", counted)
    monkeypatch.setattr(ls._Routes, "make", moved)
    fast = ls.local_search(red.D, paths, 1e-9, polish=True, knn=knn)
    fast_scored, fast_made, scored = scored, made, 0
    monkeypatch.setattr(ls._Quiet, "known", lambda self, a, sig: False)
    slow = ls.local_search(red.D, paths, 1e-9, polish=True, knn=knn)
    assert [p.tolist() for p in fast] == [p.tolist() for p in slow]
    assert fast_scored < 0.9 * scored  # and it did skip some (here 650 of 778)
    # The polish drains one donor before it scores the next: about two scorings a move (here
    # 650 for 316); rescanning every longer donor after each move took four.
    assert fast_scored <= 2.5 * fast_made
