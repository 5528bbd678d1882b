"""Tests for deploy.bench (`qlacs bench`): correctness only, never timing.

The benchmark figures are only worth something if every number is the value of a valid plan:
the closed-tour construction must give real closed tours whose longest one is the reported
value, the OR-Tools adapter must return routes that visit every required node once, and each
suite must run end to end and write JSON a reader can parse.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from deploy import bench, bench_solvers
from qlacs_kernel.mine import build_mine
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.planning import plan_minmax, validate_plan

SHARED = Path(__file__).resolve().parents[2] / "shared"
MTSP = SHARED / "benchmarks" / "mtsp"
needs_mtsp = pytest.mark.skipif(not MTSP.is_dir(), reason=f"{MTSP} not present")
needs_subt = pytest.mark.skipif(not (SHARED / "maps" / "subt").is_dir(),
                                reason="the SubT maps are not present")

# Eight cities around a depot at the origin: small enough to check by hand and by brute force.
XY = np.array([[0, 0], [3, 0], [4, 3], [0, 5], [-3, 4], [-4, -1], [-1, -4], [2, -3]], float)


def closed_lengths(xy: np.ndarray, tours: tuple[tuple[int, ...], ...]) -> list[float]:
    """Each tour as a closed tour of cities (the depot copy read as the depot), measured from
    the coordinates directly, not from the matrix the bench built."""
    depot_copy = len(xy)
    lengths = []
    for tour in tours:
        cities = [0 if v == depot_copy else v for v in tour]
        assert cities[0] == cities[-1] == 0, tour
        lengths.append(sum(float(np.hypot(*(xy[a] - xy[b])))
                           for a, b in zip(cities, cities[1:])))
    return lengths


def best_closed_makespan(xy: np.ndarray, m: int) -> float:
    """Brute force over every split of the cities into m tours (tiny instances only)."""
    cities = range(1, len(xy))
    best = np.inf
    for owner in itertools.product(range(m), repeat=len(xy) - 1):
        longest = 0.0
        for k in range(m):
            group = [c for c, o in zip(cities, owner) if o == k]
            longest = max(longest, min(
                (closed_lengths(xy, ((0, *order, 0),))[0]
                 for order in itertools.permutations(group)), default=0.0))
        best = min(best, longest)
    return best


# ---- the mtsp loader and the closed-tour construction --------------------------------------


@needs_mtsp
def test_mtsp_loader_and_best_known_values() -> None:
    xy = bench.load_cities(MTSP / "mtsp51.tsv")
    assert xy.shape == (51, 2) and tuple(xy[0]) == (37.0, 52.0)  # city 1, the depot
    bks = bench.load_bks(MTSP / "bks.json")
    assert bks["mtsp51"] == {3: (159.57, False), 5: (118.13, False), 10: (112.07, True)}
    assert sorted(bks) == sorted(p.stem for p in MTSP.glob("*.tsv"))


def test_load_cities_rejects_ids_out_of_order(tmp_path: Path) -> None:
    path = tmp_path / "bad.tsv"
    path.write_text("1 0 0\n3 1 1\n")
    with pytest.raises(bench.ConfigError, match="ids must run 1..2"):
        bench.load_cities(path)


def test_depot_copy_gives_closed_tours_whose_longest_is_the_makespan() -> None:
    problem = bench.closed_tour_problem(XY, 3)
    assert problem.goal == len(XY) and problem.starts == (0, 0, 0)
    assert problem.dist[0, len(XY)] == 0 and problem.dist[3, len(XY)] == problem.dist[3, 0]
    result = plan_minmax(problem, rng=np.random.default_rng(1))
    assert validate_plan(problem, result) == []
    lengths = closed_lengths(XY, result.tours)
    assert max(lengths) == pytest.approx(result.makespan, rel=1e-12)
    visited = sorted(v for tour in result.tours for v in tour[1:-1])
    assert visited == list(range(1, len(XY)))  # every city once, the depot never inside
    assert bench.run_ours(problem, 1, None)["makespan"] == pytest.approx(max(lengths))


@needs_mtsp
def test_depot_copy_on_a_real_instance_is_valid() -> None:
    xy = bench.load_cities(MTSP / "mtsp51.tsv")
    problem = bench.closed_tour_problem(xy, 5)
    result = plan_minmax(problem, rng=np.random.default_rng(1), time_budget_s=0.5)
    assert validate_plan(problem, result) == []
    assert max(closed_lengths(xy, result.tours)) == pytest.approx(result.makespan, rel=1e-12)
    assert result.makespan >= 118.13 - 0.01  # nobody beats the best known value


def test_check_routes_names_every_kind_of_mistake() -> None:
    problem = bench.closed_tour_problem(XY, 2)
    good = [(0, 1, 2, 3, 8), (0, 4, 5, 6, 7, 8)]
    assert bench.check_routes(problem, good) == []
    assert bench.check_routes(problem, good[:1]) == [
        "1 routes for 2 robots", "nodes not visited: [4, 5, 6, 7]"]
    assert bench.check_routes(problem, [(0, 1, 2, 3, 8), (0, 3, 4, 5, 6, 7)]) == [
        "route 1 runs 0..7, not 0..8", "nodes not visited: [7]",
        "nodes visited more than once: [3]"]
    assert bench.check_routes(problem, [(0, 1, 2, 3, 8), (0, 4, 5, 6, 7, 0, 8)]) == [
        "nodes visited but not required: [0]"]


# ---- the OR-Tools adapter ------------------------------------------------------------------


def test_ortools_adapter_returns_a_valid_solution_on_a_tiny_instance() -> None:
    pytest.importorskip("ortools")
    problem = bench.closed_tour_problem(XY[:6], 2)
    result = bench.solve_ortools(problem, 1.0)
    assert result["errors"] == []
    lengths = closed_lengths(XY[:6], tuple(result["tours"]))
    assert result["makespan"] == pytest.approx(max(lengths), rel=1e-12)
    assert result["makespan"] == pytest.approx(best_closed_makespan(XY[:6], 2), rel=1e-6)


def test_ortools_adapter_plans_open_routes_on_a_mine() -> None:
    pytest.importorskip("ortools")
    mine = load_mine("2ee")
    problem = bench.mine_problem(mine, 2)
    result = bench.solve_ortools(problem, 1.0)
    assert result["errors"] == []
    assert [t[0] for t in result["tours"]] == list(problem.starts)
    assert result["makespan"] == pytest.approx(7.0)  # the known optimum on 2EE


# ---- the suites end to end -----------------------------------------------------------------


def invoke(*args: str):
    """The bench Typer app, in process, as `qlacs bench ...` runs it."""
    return CliRunner().invoke(bench.app, list(args))


@needs_mtsp
@needs_subt
def test_plan_quality_end_to_end_writes_parseable_json(tmp_path: Path) -> None:
    out = tmp_path / "pq.json"
    result = invoke("plan-quality", "--budget", "0.5", "--instances", "mtsp51", "--robots",
                    "3", "--subt", "niosh_ex_config_a", "--subt-robots", "2", "--seeds", "2",
                    "--no-lkh", "--no-pyvrp", "--out", str(out))
    assert result.exit_code == 0, result.output
    assert "mtsp51" in result.stdout and "niosh_ex_config_a" in result.stdout
    doc = json.loads(out.read_text())
    assert doc["suite"] == "plan-quality" and doc["failures"] == 0
    assert doc["machine"]["cpu_count"] >= 1 and doc["machine"]["numpy"] == np.__version__
    assert doc["command"]["options"]["instances"] == "mtsp51"
    assert len(doc["code"]["qlacs_kernel/planning/minmax.py"]["sha256"]) == 16
    mtsp, subt = doc["rows"]
    assert (mtsp["set"], mtsp["robots"], mtsp["reference_value"]) == ("mtsp", 3, 159.57)
    assert mtsp["ours"]["errors"] == [] and mtsp["ours"]["makespan"] >= 159.57 - 0.01
    assert mtsp["ours"]["seeds"] == [1, 2] and len(mtsp["ours"]["makespans"]) == 2
    assert mtsp["ours"]["makespan"] == min(mtsp["ours"]["makespans"])  # the lower middle
    assert doc["lkh"] == "skipped (--no-lkh)" and mtsp["lkh"] is None
    assert subt["reference"] == "lower_bound" and subt["unreachable"] == []
    assert subt["ours"]["makespan"] >= subt["lower_bound"]
    if bench.ortools_version():
        assert doc["ortools"] == "ok" and mtsp["ortools"]["errors"] == []
        assert mtsp["ortools"]["seeds"] == [1]  # deterministic: run once
        assert subt["ortools"]["makespan"] >= subt["lower_bound"]


@needs_mtsp
def test_plan_quality_without_ortools_fills_its_column_with_dashes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bench_solvers, "ortools_version", lambda: None)
    out = tmp_path / "pq.json"
    result = invoke("plan-quality", "--budget", "0.2", "--instances", "mtsp51", "--robots",
                    "10", "--subt", "none", "--seeds", "1", "--no-lkh", "--no-pyvrp", "--out",
                    str(out))
    assert result.exit_code == 0, result.output
    assert result.stdout.count("OR-Tools (ortools) is not installed") == 1
    doc = json.loads(out.read_text())
    assert doc["ortools"] == "not installed" and doc["rows"][0]["ortools"] is None
    skipped = invoke("plan-quality", "--budget", "0.2", "--instances", "mtsp51", "--robots",
                     "10", "--subt", "none", "--no-ortools", "--seeds", "1", "--no-lkh",
                     "--no-pyvrp", "--out", str(out))
    assert skipped.exit_code == 0 and "not installed" not in skipped.stdout
    assert json.loads(out.read_text())["ortools"] == "skipped (--no-ortools)"


@needs_mtsp
def test_an_invalid_plan_is_reported_loudly_not_as_a_number(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import qlacs_kernel.planning  # the suite imports the planner when it runs

    monkeypatch.setattr(qlacs_kernel.planning, "validate_plan",
                        lambda problem, result: ["a planted bug"])
    out = tmp_path / "pq.json"
    result = invoke("plan-quality", "--budget", "0.2", "--instances", "mtsp51", "--robots",
                    "10", "--subt", "none", "--no-ortools", "--no-lkh", "--no-pyvrp",
                    "--seeds", "2", "--out", str(out))
    assert result.exit_code == 1
    assert "INVALID" in result.stdout and "seed 2: a planted bug" in result.stdout
    row = json.loads(out.read_text())["rows"][0]
    assert row["ours"]["makespan"] is None
    assert row["ours"]["errors"] == ["seed 1: a planted bug", "seed 2: a planted bug"]


def test_show_prints_a_saved_run_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import qlacs_kernel.mine_gen  # the suite imports the generator when it runs

    monkeypatch.setattr(qlacs_kernel.mine_gen, "generate_mine", chain_mine)
    out = tmp_path / "pt.json"
    assert invoke("plan-time", "--sizes", "6", "--robots", "2", "--kinds", "tunnel", "--out",
                  str(out)).exit_code == 0
    shown = invoke("show", str(out))
    assert shown.exit_code == 0, shown.output
    assert "plan-time: minmax planner, budget none" in shown.stdout
    assert " tunnel      6  2 " in shown.stdout
    (tmp_path / "junk.json").write_text("[1, 2]")
    bad = invoke("show", str(tmp_path / "junk.json"))
    assert bad.exit_code == 2 and bad.stderr.startswith(f"qlacs: error: {tmp_path}/junk.json: "
                                                        "not a bench result")


@pytest.mark.parametrize(("args", "message"), [
    (("plan-quality", "--instances", "mtsp51,nope"), "--instances: unknown nope (valid: all, "
     "none, gtsp150, kroa200, lin318, mtsp100, mtsp150, mtsp51)"),
    (("plan-quality", "--budget", "0"), "--budget 0.0: must be > 0 seconds"),
    (("plan-time", "--kinds", "grid,maze"), "--kinds: unknown maze (valid: all, none, grid, "
     "tunnel, cave)"),
    (("plan-time", "--sizes", "10,x"), "--sizes '10,x': expected comma-separated integers"),
])
def test_bad_options_are_one_line_errors(args: tuple[str, ...], message: str) -> None:
    if args[0] == "plan-quality" and not MTSP.is_dir():
        pytest.skip(f"{MTSP} not present")
    result = invoke(*args)
    assert result.exit_code == 2
    assert result.stderr == f"qlacs: error: {message}\n"


def test_plan_quality_without_its_data_says_what_it_needs_and_where_to_get_it(tmp_path):
    # A fresh clone has no ../shared: one line each, naming the data, its source, the option.
    mtsp = invoke("plan-quality", "--shared", str(tmp_path), "--no-ortools")
    assert mtsp.exit_code == 2 and mtsp.stderr.count("\n") == 1
    assert mtsp.stderr.startswith(f"qlacs: error: plan-quality needs {tmp_path}/benchmarks/mtsp")
    assert "Sasanm88/m-TSP" in mtsp.stderr and "--instances none" in mtsp.stderr
    subt = invoke("plan-quality", "--shared", str(tmp_path), "--no-ortools", "--instances",
                  "none")
    assert subt.exit_code == 2 and subt.stderr.count("\n") == 1
    assert "osrf/subt" in subt.stderr and "subt_ign/worlds/*.dot" in subt.stderr
    assert "--shared DIR" in subt.stderr and "--subt none" in subt.stderr
    # With only the set that is there, it runs (here: the example mine in the SubT format).
    (tmp_path / "maps" / "subt").mkdir(parents=True)
    example = Path(__file__).resolve().parents[1] / "docs" / "examples" / "flooded-drift.dot"
    (tmp_path / "maps" / "subt" / example.name).write_text(example.read_text())
    ran = invoke("plan-quality", "--shared", str(tmp_path), "--no-ortools", "--instances",
                 "none", "--subt", "flooded-drift", "--subt-robots", "2", "--budget", "0.2",
                 "--seeds", "1", "--no-lkh", "--no-pyvrp", "--out", str(tmp_path / "pq.json"))
    assert ran.exit_code == 0, ran.stderr
    assert json.loads((tmp_path / "pq.json").read_text())["rows"][0]["name"] == "flooded-drift"


def chain_mine(kind: str, rooms: int, exits: int, seed: int):
    """A stand-in for generate_mine: rooms in a line, the first `exits` of them exits."""
    names = [f"{kind}{k}" for k in range(rooms)]
    return build_mine(name=f"{kind}-{rooms}", source=f"builtin:{kind}",
                      edges=[(a, b, 1 + (seed + i) % 3) for i, (a, b) in
                             enumerate(zip(names, names[1:]))], exits=names[:exits])


def test_plan_time_end_to_end_with_a_stand_in_generator(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import qlacs_kernel.mine_gen  # the suite imports the generator when it runs

    monkeypatch.setattr(qlacs_kernel.mine_gen, "generate_mine", chain_mine)
    out = tmp_path / "pt.json"
    result = invoke("plan-time", "--sizes", "5,12", "--robots", "2,8", "--kinds",
                    "grid,cave", "--out", str(out))
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    done = [(r["kind"], r["size"], r["robots"]) for r in doc["rows"]]
    assert done == [("grid", 5, 2), ("grid", 12, 2), ("grid", 12, 8), ("cave", 5, 2),
                    ("cave", 12, 2), ("cave", 12, 8)]  # 8 robots > 5 rooms: skipped
    for row in doc["rows"]:
        assert row["errors"] == [] and row["rooms"] == row["size"]
        assert row["makespan"] >= row["lower_bound"] > 0
    assert "[6/6] cave 12 rooms, 8 robots" in result.stderr


def test_plan_time_with_the_real_generator(tmp_path: Path) -> None:
    out = tmp_path / "pt.json"
    result = invoke("plan-time", "--sizes", "10", "--robots", "2,16", "--out", str(out))
    assert result.exit_code == 0, result.output
    rows = json.loads(out.read_text())["rows"]
    assert [(r["kind"], r["robots"]) for r in rows] == [("grid", 2), ("tunnel", 2), ("cave", 2)]
    assert all(r["errors"] == [] and r["makespan"] >= r["lower_bound"] for r in rows)


@pytest.mark.processes
def test_mission_suite_runs_real_missions_and_records_the_split(tmp_path: Path) -> None:
    out = tmp_path / "mission.json"
    result = invoke("mission", "--robots", "2", "--runs", "1", "--out", str(out))
    assert result.exit_code == 0, result.output
    (row,) = json.loads(out.read_text())["rows"]
    assert row["mine"] == "2ee" and row["robots"] == 2 and row["runs"] == 1
    assert 0 < row["coordination_s"] < row["wall_s"] and row["startup_s"] < row["wall_s"]
    assert row["paper_mean_s"] == 8.6  # Table 5's mean, beside ours


@pytest.mark.processes
def test_bus_suite_measures_both_stacks_and_loses_nothing(tmp_path: Path) -> None:
    out = tmp_path / "bus.json"
    result = invoke("bus", "--messages", "200", "--rate", "400", "--out", str(out))
    assert result.exit_code == 0, result.output
    rows = {r["stack"]: r for r in json.loads(out.read_text())["rows"]}
    assert set(rows) == {"zenoh", "qlacs"}
    for r in rows.values():
        assert r["received"] == 200  # reliable puts: nothing lost
        assert 0 < r["p50_ms"] <= r["p99_ms"] and r["throughput_msg_s"] > 0
    assert abs(rows["zenoh"]["payload_bytes"] - rows["qlacs"]["payload_bytes"]) < 16


def test_auth_suite_measures_every_backend_and_counts_a_missions_envelopes(tmp_path: Path):
    out = tmp_path / "auth.json"
    result = invoke("auth", "--out", str(out))
    assert result.exit_code == 0, result.output
    doc = json.loads(out.read_text())
    assert doc["suite"] == "auth" and doc["failures"] == 0
    rows = {r["name"]: r for r in doc["rows"]}
    ecdsa, plain = rows["ECDSA P-256 (--secure)"], rows["plain"]
    assert ecdsa["bytes"] > plain["bytes"] and ecdsa["sign_us"] > 0 < plain["open_us"]
    two, four = rows["2EE mission, 2 robots"], rows["2EE mission, 4 robots"]
    assert 0 < two["signed"] < four["signed"] and 0 < two["checked"] < four["checked"]
