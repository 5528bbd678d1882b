"""The peers of `qlacs bench plan-quality` (deploy/bench_peers.py): the logic of both adapters
on small problems without the packages (the bisection, LKH-3's tour split, the depot matrix,
the medians), and each adapter end to end where its package is installed (CI has neither:
those tests skip)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from deploy import bench, bench_peers, bench_solvers
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.planning import lower_bound, tour_cost

MTSP = Path(__file__).resolve().parents[2] / "shared" / "benchmarks" / "mtsp"
# Eight cities around a depot at the origin, as in test_bench.
XY = np.array([[0, 0], [3, 0], [4, 3], [0, 5], [-3, 4], [-4, -1], [-1, -4], [2, -3]], float)


class FakeClock:
    """A clock each probe advances by what it was given: the budget is spent exactly."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def fake_solver(clock: FakeClock, best: float, unlimited: float = 100.0):
    """A min-sum solver whose routes are at best `best` long: below that it finds nothing;
    at a limit above it returns a solution a little under the limit."""
    calls: list[tuple[float | None, float]] = []

    def solve(limit: float | None, seconds: float):
        calls.append((limit, seconds))
        clock.now += seconds
        if limit is None:
            return unlimited, "unlimited"
        return (max(best, limit * 0.99), f"at {limit}") if limit >= best else None
    return solve, calls


def test_bisection_closes_in_on_the_smallest_limit_the_solver_meets() -> None:
    clock = FakeClock()
    solve, calls = fake_solver(clock, best=37.3)
    solution, trace = bench_peers.bisect_minmax(solve, lower=10.0, budget=10.0, probes=12,
                                               clock=clock)
    assert calls[0] == (None, pytest.approx(10.0 / 12))  # first without a limit
    assert len(calls) == 12 and clock.now == pytest.approx(10.0)  # the whole budget, no more
    best = min((t for t in trace if t["ok"]), key=lambda t: t["longest"])
    assert 37.3 <= best["longest"] < 37.3 * 1.01 and solution == f"at {best['limit']}"
    assert all(t["limit"] is None or t["ok"] == (t["limit"] >= 37.3) for t in trace)


def test_bisection_returns_its_best_and_stops_on_a_closed_bracket() -> None:
    clock = FakeClock()
    solve, calls = fake_solver(clock, best=10.0, unlimited=10.0)
    solution, trace = bench_peers.bisect_minmax(solve, lower=10.0, budget=5.0, probes=8,
                                               clock=clock)
    assert solution == "unlimited" and len(calls) == 1  # the bound met: nothing left to try


def test_a_success_below_a_failed_limit_reopens_the_bracket_to_the_bound() -> None:
    # A heuristic that fails at 60, then (another probe, more luck) returns 50: the bottom of
    # the bracket goes back to the proven bound, not stuck above the best found.
    answers = iter([(100.0, "a"), None, (50.0, "b"), (30.0, "c"), None, None])
    limits: list[float | None] = []

    def solve(limit, seconds):
        limits.append(limit)
        return next(answers)
    solution, _ = bench_peers.bisect_minmax(solve, lower=20.0, budget=1e9, probes=6)
    # 60 fails (bottom 60), 80 finds 50 (top 50, below the bottom: bottom back to 20), so
    # next 35, which finds 30, then 25 and 27.5 find none.
    assert limits == [None, 60.0, 80.0, 35.0, 25.0, 27.5]
    assert solution == "c"


def test_lkh_tour_split_reads_the_depot_and_its_copies_as_route_ends() -> None:
    # Four LKH nodes (1 = the depot) and two copies (5, 6) for three salesmen.
    assert bench_peers.split_giant_tour([1, 3, 2, 5, 4, 6], 4) == [[2, 1], [3], []]
    assert bench_peers.split_giant_tour([4, 6, 1, 3, 2, 5], 4) == [[2, 1], [3], []]


def test_depot_matrix_leaves_from_the_start_and_returns_to_the_goal() -> None:
    problem = bench.closed_tour_problem(XY, 2)
    start, clients = bench_peers.one_start(problem)
    w = bench_peers.depot_matrix(problem, start, clients)
    assert start == 0 and clients == list(range(1, 8)) and np.array_equal(w, w.T)
    mine = bench.mine_problem(load_mine("2ee"), 1)
    start, clients = bench_peers.one_start(mine)
    w = bench_peers.depot_matrix(mine, start, clients)
    assert w[0, 1] == mine.dist[start, clients[0]] and w[1, 0] == mine.dist[clients[0],
                                                                           mine.goal]
    assert start not in clients  # a robot stands on it: visited


def test_one_start_refuses_several_starts() -> None:
    from qlacs_kernel.planning import PlanningProblem

    problem = PlanningProblem(dist=bench.closed_tour_problem(XY, 2).dist, goal=8,
                              starts=(0, 1), required=(2, 3))
    with pytest.raises(bench_peers.Unsupported, match="2 different starts"):
        bench_peers.one_start(problem)


def test_median_of_seeds_is_a_real_plans_and_any_error_fails_the_row() -> None:
    runs = [{"makespan": m, "seconds": 1.0, "errors": []} for m in (5.0, 3.0, 4.0, 9.0)]
    assert bench_solvers.median_of(runs, [1, 2, 3, 4])["makespan"] == 4.0  # lower middle
    runs[2] = {"makespan": None, "seconds": 1.0, "errors": ["route 0 runs 1..2"]}
    bad = bench_solvers.median_of(runs, [1, 2, 3, 4])
    assert bad["makespan"] is None and bad["errors"] == ["seed 3: route 0 runs 1..2"]


def test_peer_routes_are_checked_and_recosted_by_our_code() -> None:
    problem = bench.closed_tour_problem(XY, 2)
    good = [(0, 1, 2, 3, 8), (0, 4, 5, 6, 7, 8)]
    result = bench_peers._checked(problem, good, 0.1, tour_cost)
    assert result["errors"] == []
    assert result["makespan"] == max(tour_cost(problem.dist, t) for t in good)
    bad = bench_peers._checked(problem, [(0, 1, 2, 3, 8), (0, 4, 5, 6, 8)], 0.1, tour_cost)
    assert bad["makespan"] is None and bad["errors"] == ["nodes not visited: [7]"]


@pytest.fixture
def no_peers(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """No peer installed, the mtsp data present: where the run's JSON goes."""
    if not MTSP.is_dir():
        pytest.skip(f"{MTSP} not present")
    monkeypatch.setattr(bench_solvers, "version_of", lambda package: None)
    return tmp_path / "pq.json"


def _plan_quality(out: Path, *extra: str):
    """`qlacs bench plan-quality` on mtsp51 with 10 robots, 0.2 s, no OR-Tools, in-process."""
    return CliRunner().invoke(bench.app, [
        "plan-quality", "--budget", "0.2", "--instances", "mtsp51", "--robots", "10", "--subt",
        "none", "--no-ortools", "--out", str(out), *extra])


def test_peers_not_installed_are_columns_saying_so(no_peers: Path) -> None:
    out = no_peers
    result = _plan_quality(out, "--seeds", "1")
    assert result.exit_code == 0, result.output
    assert "LKH-3 (elkai) is not installed" in result.stdout
    assert "PyVRP (pyvrp) is not installed" in result.stdout
    assert result.stdout.count("not installed") == 4  # two lines, two cells
    doc = json.loads(out.read_text())
    assert (doc["lkh"], doc["pyvrp"]) == ("not installed", "not installed")
    assert doc["rows"][0]["lkh"] is None and doc["rows"][0]["pyvrp"] is None


# ---- the adapters, where their packages are installed -----------------------------------------


@pytest.mark.parametrize("solve", ["solve_lkh", "solve_pyvrp"])
def test_peer_finds_the_optimum_of_a_tiny_closed_tour_instance(solve: str) -> None:
    pytest.importorskip("elkai" if solve == "solve_lkh" else "pyvrp")
    from test_bench import best_closed_makespan, closed_lengths

    problem = bench.closed_tour_problem(XY, 2)
    result = getattr(bench_peers, solve)(problem, 1.0, 1)
    assert result["errors"] == []
    assert result["makespan"] == pytest.approx(max(closed_lengths(XY, tuple(result["tours"]))),
                                               rel=1e-12)
    assert result["makespan"] == pytest.approx(best_closed_makespan(XY, 2), rel=1e-6)


def open_problem():
    """XY's cities as open routes: both robots start on city 0 and go out to city 7."""
    from qlacs_kernel.planning import PlanningProblem

    return PlanningProblem(dist=bench.closed_tour_problem(XY, 2).dist, goal=7, starts=(0, 0),
                           required=tuple(range(1, 7)))


def best_open_makespan(problem) -> float:
    """Brute force over every split of the required nodes and every order (tiny only)."""
    import itertools

    best = np.inf
    nodes = list(problem.required)
    for owner in itertools.product(range(problem.n_robots), repeat=len(nodes)):
        longest = max(min(tour_cost(problem.dist, (s, *order, problem.goal)) for order in
                          itertools.permutations([v for v, o in zip(nodes, owner) if o == k]))
                      for k, s in enumerate(problem.starts))
        best = min(best, longest)
    return best


@pytest.mark.parametrize("solve", ["solve_lkh", "solve_pyvrp"])
def test_peer_plans_open_routes_from_the_start_out_to_the_goal(solve: str) -> None:
    pytest.importorskip("elkai" if solve == "solve_lkh" else "pyvrp")
    problem = open_problem()
    result = getattr(bench_peers, solve)(problem, 1.0, 1)
    assert result["errors"] == []
    assert all(t[0] == 0 and t[-1] == 7 for t in result["tours"])
    assert result["makespan"] == pytest.approx(best_open_makespan(problem), rel=1e-6)


def test_pyvrp_plans_from_several_starts_and_lkh_says_it_cannot() -> None:
    pytest.importorskip("pyvrp")
    problem = bench.mine_problem(load_mine("2ee"), 2)  # two exits, one robot each
    result = bench_peers.solve_pyvrp(problem, 1.0, 1)
    assert result["errors"] == [] and [t[0] for t in result["tours"]] == list(problem.starts)
    assert result["makespan"] == pytest.approx(7.0)  # the known optimum on 2EE
    with pytest.raises(bench_peers.Unsupported):
        bench_peers.solve_lkh(problem, 1.0, 1)


def test_pyvrp_bisection_improves_on_its_unlimited_solve() -> None:
    pytest.importorskip("pyvrp")
    problem = bench.closed_tour_problem(XY, 3)
    result = bench_peers.solve_pyvrp(problem, 1.0, 2)
    probes = result["probes"]
    assert probes[0]["limit"] is None and len(probes) >= 2
    longest = min(p["longest"] for p in probes if p["ok"]) / bench_peers.PYVRP_SCALE
    assert result["makespan"] == pytest.approx(longest, abs=1e-2)  # re-costed, unrounded
    assert lower_bound(problem) <= result["makespan"] <= probes[0]["longest"] / 1000


def test_a_peers_invalid_plan_fails_the_suite(tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("elkai")
    if not MTSP.is_dir():
        pytest.skip(f"{MTSP} not present")
    monkeypatch.setattr(bench_solvers, "check_routes", lambda problem, tours: ["a planted bug"])
    out = tmp_path / "pq.json"
    result = CliRunner().invoke(bench.app, [
        "plan-quality", "--budget", "0.2", "--instances", "mtsp51", "--robots", "10", "--subt",
        "none", "--seeds", "1", "--no-ortools", "--no-pyvrp", "--out", str(out)])
    assert result.exit_code == 1
    assert "INVALID PLAN lkh on mtsp51, 10 robots: a planted bug" in result.stdout
    assert json.loads(out.read_text())["rows"][0]["lkh"]["makespan"] is None


def test_show_prints_the_peers_columns_as_the_run_did(no_peers: Path) -> None:
    out = no_peers
    ran = _plan_quality(out, "--seeds", "2", "--no-pyvrp")
    assert ran.exit_code == 0, ran.output
    shown = CliRunner().invoke(bench.app, ["show", str(out)])
    assert shown.exit_code == 0, shown.output
    table = ran.stdout[ran.stdout.index("mtsp: makespan"):ran.stdout.index("results:")]
    assert table in shown.stdout  # the same table: seeds, statuses, numbers
    assert "not installed" in table and "skipped (--no-pyvrp)" in table
    assert "the median of seeds 1-2" in table
