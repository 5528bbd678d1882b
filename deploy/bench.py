"""`qlacs bench`: the benchmark suites whose figures docs/BENCHMARKS.md records.

plan-quality puts the min-max planner beside published best known values (the min-max mTSP
instances in ../shared/benchmarks/mtsp) and beside the lower bound (the DARPA SubT maps in
../shared/maps/subt), with OR-Tools' routing solver run on the same problem, with the same
time budget, in the same run, so the comparison never mixes machines or days. plan-time
measures how planning scales with the mine's size and the number of robots.

Every suite prints a table and writes JSON holding the machine, the command line and every
row, so a figure in the docs can always be traced back to the run that produced it. A plan
that fails its check is reported loudly and never shown as a number; the suite then exits 1.
OR-Tools is an optional, benchmark-only dependency (`pip install 'qlacs-fleet[bench]'`).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from datetime import datetime
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer
from rich import box
from rich.console import Console
from rich.table import Table

from qlacs_kernel.cli_options import Secure, fail
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.fleet import resolve_entrances, robot_ids
from qlacs_kernel.mine_gen import KINDS

if TYPE_CHECKING:  # the suites import numpy, the planner and the runtime when they run, so
    import numpy as np  # that `qlacs run` (which registers this app) does not pay for them

    from qlacs_kernel.mine import Mine
    from qlacs_kernel.planning import PlanningProblem

SHARED = Path(__file__).resolve().parents[2] / "shared"
#: SubT maps plan-quality runs by default: every circuit's practice worlds and the finals'.
DEFAULT_SUBT = tuple(
    f"{circuit}_practice_0{k}" for circuit in ("tunnel_circuit", "cave_circuit",
                                               "urban_circuit", "finals") for k in (1, 2, 3))
#: OR-Tools works on integers: distances are multiplied by this and rounded.
ORTOOLS_SCALE = 1000
#: Weight of the longest route against the sum of all routes in OR-Tools' objective (the
#: value of OR-Tools' own min-max VRP example): large enough that the longest route decides.
ORTOOLS_SPAN_WEIGHT = 100

#: Tables fit 100 columns with the longest SubT map name: one space between columns.
TABLE_STYLE: dict[str, Any] = {"box": box.SIMPLE_HEAD, "collapse_padding": True,
                               "pad_edge": False}

REPO = Path(__file__).resolve().parents[1]
#: The code whose figures these are: other files change while benchmarks run, and a run must
#: say which version of the planner (and of the mine generator) it measured.
MEASURED = ("qlacs_kernel/planning/*.py", "qlacs_kernel/mine.py", "qlacs_kernel/mine_gen.py",
            "qlacs_kernel/mine_shapes.py", "coordinator/routes.py", "deploy/bench.py",
            "deploy/bench_runtime.py")

app = typer.Typer(no_args_is_help=True, add_completion=False,
                  help="Benchmarks: plan quality against best known values, the lower bound "
                  "and OR-Tools; planning time against mine size; whole missions, the bus and "
                  "large fleets of robot processes.")

SharedOpt = Annotated[Path, typer.Option(
    help="The shared data directory (benchmarks/mtsp, maps/subt).")]
OutOpt = Annotated[Optional[Path], typer.Option(
    help="Where to write the JSON (default: bench-results/SUITE-TIMESTAMP.json).")]
SeedOpt = Annotated[int, typer.Option(help="Seed of our planner (and of generated mines).")]


# ---- input ---------------------------------------------------------------------------------


def names(text: str) -> list[str]:
    """A comma-separated option as a list, blanks dropped."""
    return [part.strip() for part in text.split(",") if part.strip()]


def counts(text: str, option: str) -> list[int]:
    """A comma-separated list of positive integers, or a one-line error naming the option."""
    try:
        values = [int(part) for part in names(text)]
    except ValueError:
        raise ConfigError(f"{option} {text!r}: expected comma-separated integers") from None
    if not values or min(values) < 1:
        raise ConfigError(f"{option} {text!r}: expected integers >= 1")
    return values


def pick(wanted: str, valid: list[str], option: str) -> list[str]:
    """Resolve `all`, `none` or a list of names against the valid ones (in the given order)."""
    if wanted.strip().casefold() == "all":
        return list(valid)
    if wanted.strip().casefold() == "none":
        return []
    chosen = [name.removesuffix(".dot") for name in names(wanted)]
    unknown = [name for name in chosen if name not in valid]
    if unknown:
        raise ConfigError(f"{option}: unknown {', '.join(unknown)} (valid: all, none, "
                          f"{', '.join(valid)})")
    return chosen


def load_cities(path: Path) -> np.ndarray:
    """Coordinates from an mtsp `.tsv` (`id x y` a line, city 1 first, the depot)."""
    import numpy as np

    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    try:
        ids = [int(row[0]) for row in rows]
        xy = np.array([[float(row[1]), float(row[2])] for row in rows])
    except (ValueError, IndexError):
        raise ConfigError(f"{path}: every line must be 'id x y'") from None
    if ids != list(range(1, len(rows) + 1)):
        raise ConfigError(f"{path}: city ids must run 1..{len(rows)} in order")
    return xy


def load_bks(path: Path) -> dict[str, dict[int, tuple[float, bool]]]:
    """bks.json as instance -> robots -> (best known longest tour, certified optimal)."""
    table = json.loads(path.read_text())["instances"]
    out: dict[str, dict[int, tuple[float, bool]]] = {}
    for name, per_m in table.items():
        out[name] = {}
        for m, entry in per_m.items():
            if isinstance(entry, dict):
                out[name][int(m)] = (float(entry["value"]), bool(entry.get("certified")))
            else:
                out[name][int(m)] = (float(entry), False)
    return out


def closed_tour_problem(xy: np.ndarray, robots: int) -> PlanningProblem:
    """Min-max closed tours from depot 0 as an open-route problem for our planner.

    The planner's goal cannot be a required node and routes run from the starts to the goal,
    so the goal is a copy of the depot (node n, the same coordinates, distance 0 to it): every
    robot starts on the depot and ends on its copy, which makes each route a closed tour of
    exactly the same length. Distances are unrounded Euclidean, as in the literature.
    """
    import numpy as np

    from qlacs_kernel.planning import PlanningProblem

    points = np.vstack([xy, xy[:1]])
    dist = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(axis=2))
    return PlanningProblem(dist=dist, goal=len(xy), starts=(0,) * robots,
                           required=tuple(range(1, len(xy))))


def mine_problem(mine: Mine, robots: int) -> PlanningProblem:
    """The problem `make_plan` poses: robots from the exits in turn, routes out to H."""
    from coordinator.routes import mission_problem

    return mission_problem(mine, resolve_entrances(mine, robot_ids(robots)))[1]


# ---- the solvers ---------------------------------------------------------------------------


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


class OrTools:
    """Whether and how OR-Tools runs in this suite; says once when it is not installed."""

    def __init__(self, wanted: bool, console: Console) -> None:
        self.version = ortools_version()
        self.status = "skipped (--no-ortools)" if not wanted else (
            "ok" if self.version else "not installed")
        if wanted and not self.version:
            console.print("OR-Tools is not installed (pip install 'qlacs-fleet[bench]'): its "
                          "columns show -")

    def run(self, problem: PlanningProblem, budget: float) -> dict[str, Any] | None:
        if self.status != "ok":
            return None
        result = solve_ortools(problem, budget)
        result.pop("tours", None)
        return result


# ---- plan-quality --------------------------------------------------------------------------


def gap_pct(makespan: float | None, reference: float | None) -> float | None:
    """How far above the reference a makespan is, in percent (None when there is none)."""
    if makespan is None or reference is None or not reference > 0:
        return None
    return (makespan / reference - 1) * 100


def compare(problem: PlanningProblem, reference: float | None, seed: int, budget: float,
            ortools: OrTools, bound: float | None = None) -> dict[str, Any]:
    """Ours then OR-Tools on one problem, each with its gap to the reference value; `bound`
    is the problem's lower bound if the caller has it already."""
    from qlacs_kernel.planning import lower_bound

    row: dict[str, Any] = {"lower_bound": lower_bound(problem) if bound is None else bound,
                           "ours": run_ours(problem, seed, budget),
                           "ortools": ortools.run(problem, budget)}
    for solver in ("ours", "ortools"):
        if row[solver] is not None:
            row[solver]["gap_pct"] = gap_pct(row[solver]["makespan"], reference)
    return row


def mtsp_rows(data: Path, chosen: list[str], robots: list[int] | None, seed: int,
              budget: float, ortools: OrTools, say: Callable[[str], None]) -> list[dict]:
    """One row per (instance, m): the m listed in bks.json unless --robots gives them."""
    bks = load_bks(data / "bks.json")
    todo = [(name, m) for name in chosen for m in (robots or sorted(bks.get(name, {})))]
    rows = []
    for k, (name, m) in enumerate(todo, start=1):
        xy = load_cities(data / f"{name}.tsv")
        best, certified = bks.get(name, {}).get(m, (None, False))
        say(f"[{k}/{len(todo)}] mtsp {name} ({len(xy)} cities), m={m}")
        rows.append({"set": "mtsp", "name": name, "size": len(xy), "robots": m,
                     "reference": "best_known", "reference_value": best,
                     "certified": certified,
                     **compare(closed_tour_problem(xy, m), best, seed, budget, ortools)})
    return rows


def subt_rows(maps: Path, chosen: list[str], robots: list[int], seed: int, budget: float,
              ortools: OrTools, say: Callable[[str], None]) -> list[dict]:
    """One row per (map, robots), measured against the lower bound (no best known exists).

    Maps are loaded with skip_unreachable: two of them hold an isolated tile that no robot
    can reach; it is left out and listed in the row.
    """
    from qlacs_kernel.mine_io import load_mine
    from qlacs_kernel.planning import lower_bound

    todo = [(name, m) for name in chosen for m in robots]
    rows = []
    for k, (name, m) in enumerate(todo, start=1):
        mine = load_mine(maps / f"{name}.dot", skip_unreachable=True)
        say(f"[{k}/{len(todo)}] subt {name} ({len(mine.rooms)} rooms), {m} robots")
        problem = mine_problem(mine, m)
        bound = lower_bound(problem)
        rows.append({"set": "subt", "name": name, "size": len(mine.rooms), "robots": m,
                     "reference": "lower_bound", "reference_value": bound,
                     "unreachable": list(mine.unreachable),
                     **compare(problem, bound, seed, budget, ortools, bound=bound)})
    return rows


@app.command("plan-quality")
def plan_quality(
    budget: Annotated[float, typer.Option(
        help="Seconds each solver may search per problem (ours and OR-Tools alike).")] = 10.0,
    instances: Annotated[str, typer.Option(
        help="mtsp instances: all, none or a comma-separated list, e.g. mtsp51,kroa200.")
    ] = "all",
    robots: Annotated[Optional[str], typer.Option(
        help="Robot counts for the mtsp instances, e.g. 3,5,10 (default: those in bks.json).")
    ] = None,
    subt: Annotated[str, typer.Option(
        show_default=False, help="SubT maps: all, none or a comma-separated list of names "
        "(default: the circuit and finals practice worlds).")] = ",".join(DEFAULT_SUBT),
    subt_robots: Annotated[str, typer.Option(help="Robot counts for the SubT maps.")
                           ] = "2,4,8",
    no_ortools: Annotated[bool, typer.Option("--no-ortools", help="Do not run OR-Tools.")
                          ] = False,
    seed: SeedOpt = 1,
    shared: SharedOpt = SHARED,
    out: OutOpt = None,
) -> None:
    """Makespan against best known (mtsp) and the lower bound (SubT), beside OR-Tools."""
    options = dict(locals())
    console, say = _consoles()
    try:
        if not budget > 0:
            raise ConfigError(f"--budget {budget}: must be > 0 seconds")
        data, maps = shared / "benchmarks" / "mtsp", shared / "maps" / "subt"
        chosen = pick(instances, _available(data, ".tsv"), "--instances")
        maps_chosen = pick(subt, _available(maps, ".dot"), "--subt")
        mtsp_m = counts(robots, "--robots") if robots else None
        subt_m = counts(subt_robots, "--subt-robots")
        started = _started()
        ortools = OrTools(not no_ortools, console)
        rows = (mtsp_rows(data, chosen, mtsp_m, seed, budget, ortools, say)
                + subt_rows(maps, maps_chosen, subt_m, seed, budget, ortools, say))
    except QlacsError as err:
        raise fail(err) from None
    _print_quality(console, rows, budget)
    _finish("plan-quality", options, started, rows, out, console, {"ortools": ortools.status})


def _print_quality(console: Console, rows: list[dict], budget: float) -> None:
    for part, title in (("mtsp", "makespan / best known"), ("subt", "makespan / lower bound")):
        part_rows = [r for r in rows if r["set"] == part]
        if part_rows:
            console.print(_quality_table(part_rows, f"{part}: {title}, budget {budget:g} s"))


def _available(folder: Path, suffix: str) -> list[str]:
    """The benchmark names a folder offers, or a one-line error if it is not there."""
    if not folder.is_dir():
        raise ConfigError(f"{folder} is not a directory (give --shared DIR)")
    return sorted(p.stem for p in folder.iterdir() if p.suffix == suffix)


def _quality_table(rows: list[dict], title: str) -> Table:
    certified = any(r.get("certified") for r in rows)
    table = Table(title=title, title_justify="left", caption_justify="left",
                  caption="* certified optimal" if certified else None, **TABLE_STYLE)
    reference = "best known" if rows[0]["reference"] == "best_known" else "bound"
    for head in ("instance", "n", "m", reference, "ours", "gap", "s", "OR-Tools", "gap", "s",
                 "ours/OR"):
        table.add_column(head, justify="left" if head == "instance" else "right")
    digits = 2 if rows[0]["set"] == "mtsp" else 1  # as published; SubT doors cost whole units
    for r in rows:
        value = r["reference_value"]
        ref = "-" if value is None else f"{value:.{digits}f}{'*' if r.get('certified') else ''}"
        table.add_row(r["name"], str(r["size"]), str(r["robots"]), ref,
                      *_solver_cells(r["ours"], digits), *_solver_cells(r["ortools"], digits),
                      _versus(r["ours"], r["ortools"]))
    return table


def _versus(ours: dict, other: dict | None) -> str:
    """Our makespan against OR-Tools', in percent (negative: ours is shorter)."""
    if other is None or ours["makespan"] is None or other["makespan"] is None:
        return "-"
    return _pct((ours["makespan"] / other["makespan"] - 1) * 100)


def _solver_cells(result: dict | None, digits: int) -> tuple[str, str, str]:
    if result is None:
        return "-", "-", "-"
    if result["errors"]:
        return "[bold red]INVALID[/]", "", f"{result['seconds']:.1f}"
    gap = result["gap_pct"]
    return (f"{result['makespan']:.{digits}f}", "-" if gap is None else _pct(gap),
            f"{result['seconds']:.1f}")


def _pct(value: float) -> str:
    """A signed percentage to 0.1; a makespan a rounding error below its bound shows +0.0."""
    return f"{round(value, 1) + 0.0:+.1f}%"


# ---- plan-time -----------------------------------------------------------------------------


def time_rows(kinds: list[str], sizes: list[int], robots: list[int], exits: int, seed: int,
              budget: float | None, say: Callable[[str], None]) -> list[dict]:
    """One row per (kind, size, robots <= rooms): closure time, then `make_plan`'s time.

    The closure (all-pairs shortest paths) is computed once per mine and timed on its own:
    every planner needs it, and it is cached on the mine, so `make_plan` then times planning
    plus the expansion into door-by-door walks, as `qlacs plan` runs it.
    """
    from qlacs_kernel.mine_gen import generate_mine

    total = sum(1 for _ in kinds for s in sizes for m in robots if m <= s)
    rows: list[dict] = []
    for kind in kinds:
        for size in sizes:
            t0 = time.perf_counter()
            mine = generate_mine(kind, size, exits, seed)
            t1 = time.perf_counter()
            mine.closure()
            t2 = time.perf_counter()
            for m in (m for m in robots if m <= size):
                say(f"[{len(rows) + 1}/{total}] {kind} {len(mine.rooms)} rooms, {m} robots")
                rows.append({"kind": kind, "size": size, "rooms": len(mine.rooms),
                             "robots": m, "exits": len(mine.exits), "generate_s": t1 - t0,
                             "closure_s": t2 - t1, **_timed_plan(mine, m, seed, budget)})
    return rows


def _timed_plan(mine: Mine, robots: int, seed: int, budget: float | None) -> dict[str, Any]:
    """`make_plan` (which validates its plan and raises if it is invalid), timed."""
    from coordinator.routes import make_plan

    t0 = time.perf_counter()
    try:
        plan = make_plan(mine, resolve_entrances(mine, robot_ids(robots)), "minmax", seed,
                         time_budget_s=budget)
    except Exception as err:  # a failed row, reported; see run_ours
        return {"errors": [f"{type(err).__name__}: {err}"],
                "total_s": time.perf_counter() - t0}
    total = time.perf_counter() - t0
    row = {"errors": [], "plan_s": plan.planning_time_s, "total_s": total,
           "makespan": plan.makespan, "lower_bound": plan.lower_bound,
           "gap_pct": gap_pct(plan.makespan, plan.lower_bound), "replan_s": None,
           "replan_rooms": None}
    if robots >= 2:
        try:
            row.update(_timed_replan(mine, plan, seed))
        except Exception as err:  # a failed re-plan is a failed row, reported
            row["errors"] = [f"re-plan: {type(err).__name__}: {err}"]
    return row


def _timed_replan(mine: Mine, plan: Any, seed: int) -> dict[str, Any]:
    """The re-plan the survivors compute when R1 dies halfway through the planned mission:
    each survivor stands at the first visit of its walk at or after that moment (where it
    commits), the rooms walked through before it count as done, and the rest of the current
    routes is the warm start, as in a real re-plan round (`robot_agent.brain`)."""
    from qlacs_kernel.replan import replan

    t = plan.makespan / 2
    done = {room for walk in plan.walks.values() for room, cost in walk if cost < t}
    starts, current = {}, {}
    for r, walk in plan.walks.items():
        if r == "R1":
            continue
        k = next((i for i, (_, cost) in enumerate(walk) if cost >= t), len(walk) - 1)
        starts[r] = walk[k]
        current[r] = [room for room, _ in walk[k:]]
    remaining = [room for room in mine.rooms if room not in done]
    result = replan(mine, starts, remaining, seed + 1, current=current)
    return {"replan_s": result.planning_time_s, "replan_rooms": len(remaining)}


@app.command("plan-time")
def plan_time(
    sizes: Annotated[str, typer.Option(help="Mine sizes in rooms.")
                     ] = "10,50,100,500,1000,2000",
    robots: Annotated[str, typer.Option(help="Robot counts (those above the size are "
                                        "skipped).")] = "2,4,16,64",
    kinds: Annotated[str, typer.Option(help=f"Generated mine kinds: {', '.join(KINDS)}.")
                     ] = ",".join(KINDS),
    exits: Annotated[int, typer.Option(help="Exits of each generated mine.")] = 2,
    budget: Annotated[Optional[float], typer.Option(
        help="Seconds each plan may search (default: until the planner converges).")] = None,
    seed: SeedOpt = 1,
    out: OutOpt = None,
) -> None:
    """Planning time, makespan and gap to the lower bound against mine size and robots."""
    options = dict(locals())
    console, say = _consoles()
    try:
        kind_list = pick(kinds, list(KINDS), "--kinds")
        size_list = counts(sizes, "--sizes")
        robot_list = counts(robots, "--robots")
        if budget is not None and not budget > 0:
            raise ConfigError(f"--budget {budget}: must be > 0 seconds")
        started = _started()
        rows = time_rows(kind_list, size_list, robot_list, exits, seed, budget, say)
    except QlacsError as err:
        raise fail(err) from None
    console.print(_time_table(rows, budget))
    _finish("plan-time", options, started, rows, out, console, {})


def _time_table(rows: list[dict], budget: float | None) -> Table:
    shown = "none (until converged)" if budget is None else f"{budget:g} s"
    table = Table(title=f"plan-time: minmax planner, budget {shown}", title_justify="left",
                  **TABLE_STYLE)
    heads = ("kind", "rooms", "m", "closure s", "plan s", "total s", "makespan", "bound",
             "gap", "re-plan s")
    for head in heads:
        table.add_column(head, justify="left" if head == "kind" else "right")
    for r in rows:
        if r["errors"]:
            table.add_row(r["kind"], str(r["rooms"]), str(r["robots"]), f"{r['closure_s']:.2f}",
                          "[bold red]INVALID[/]", f"{r['total_s']:.2f}", "", "", "", "")
            continue
        replan = r.get("replan_s")  # absent in runs saved before it was measured
        table.add_row(r["kind"], str(r["rooms"]), str(r["robots"]), f"{r['closure_s']:.2f}",
                      f"{r['plan_s']:.2f}", f"{r['total_s']:.2f}", f"{r['makespan']:.1f}",
                      f"{r['lower_bound']:.1f}", _pct(r["gap_pct"]),
                      "-" if replan is None else f"{replan:.2f}")
    return table


# ---- runtime suites: mission, bus, fleet -----------------------------------------------------


@app.command("mission")
def mission(
    mines: Annotated[str, typer.Option(help="Mines: 2ee and/or files (SubT .dot, ours).")
                     ] = "2ee",
    robots: Annotated[str, typer.Option(help="Robot counts.")] = "2,3,4",
    runs: Annotated[int, typer.Option(help="Missions per (mine, robots); medians shown.")] = 3,
    clock: Annotated[str, typer.Option(
        help="wall: --time-scale 0; sim: the simulated clock at 1 s per unit of cost (the "
        "paper's times), to measure what the clock costs.")] = "wall",
    secure: Secure = None,
    out: OutOpt = None,
) -> None:
    """Wall time of `qlacs run --time-scale 0`, split into start-up, planning and
    coordination, beside the paper's reported times (Tables 5-7, 2EE). --secure DIR: every
    process with mutual TLS and access control, to measure what they cost."""
    options = dict(locals())
    from deploy import bench_runtime as runtime
    console, say = _consoles()
    try:
        if runs < 1:
            raise ConfigError(f"--runs {runs}: at least 1")
        started = _started()
        if clock not in ("wall", "sim"):
            raise ConfigError(f"--clock {clock!r}: use wall or sim")
        rows = runtime.mission_rows(names(mines), counts(robots, "--robots"), runs,
                                    _runs_dir("mission", out), say, clock, secure)
    except QlacsError as err:
        raise fail(err) from None
    rows = [dict(r, name=r["mine"], errors=[]) for r in rows]
    console.print(_mission_table(rows))
    _finish("mission", options, started, rows, out, console, {})


def _runs_dir(suite: str, out: Path | None) -> Path:
    """Where a suite's missions keep their logs and reports, beside its JSON (kept: a failed
    run must be explainable afterwards)."""
    base = out.parent if out is not None else Path("bench-results")
    path = base / "runs" / f"{suite}-{datetime.now():%Y%m%d-%H%M%S}"
    path.mkdir(parents=True, exist_ok=True)
    return path


def _mission_table(rows: list[dict]) -> Table:
    table = Table(title="mission: qlacs run --time-scale 0 (medians; paper: Tables 5-7)",
                  title_justify="left", **TABLE_STYLE)
    for head in ("mine", "m", "runs", "wall s", "start-up s", "plan s", "coordination s",
                 "ms/visit", "paper s (mean, range)"):
        table.add_column(head, justify="left" if head == "mine" else "right")
    for r in rows:
        paper = (f"{r['paper_mean_s']:.1f} ({r['paper_range_s'][0]:.0f}-"
                 f"{r['paper_range_s'][1]:.0f})" if r.get("paper_mean_s") else "-")
        table.add_row(r["mine"], str(r["robots"]), str(r["runs"]), f"{r['wall_s']:.2f}",
                      f"{r['startup_s']:.2f}", f"{r['planning_s']:.3f}",
                      f"{r['coordination_s']:.3f}", f"{r['ms_per_visit']:.2f}", paper)
    return table


@app.command("bus")
def bus(
    messages: Annotated[int, typer.Option(help="Messages per run.")] = 2000,
    rate: Annotated[float, typer.Option(help="Messages per second of the paced (latency) "
                                        "run.")] = 200.0,
    rooms: Annotated[int, typer.Option(help="Mine size the robot state describes (sets the "
                                       "message size).")] = 50,
    out: OutOpt = None,
) -> None:
    """Latency (p50, p99) and throughput of robot broadcasts between two processes, through
    our stack and through raw Zenoh pub/sub in the same run."""
    options = dict(locals())
    from deploy import bench_runtime as runtime
    console, _ = _consoles()
    try:
        if messages < 10 or rate <= 0 or rooms < 1:
            raise ConfigError("--messages >= 10, --rate > 0 and --rooms >= 1, please")
        started = _started()
        results = runtime.bus_rows(messages, rate, rooms)
    except QlacsError as err:
        raise fail(err) from None
    rows = [dict(vars(r), name=r.stack, robots=1, errors=[]) for r in results]
    console.print(_bus_table(rows))
    _finish("bus", options, started, rows, out, console, {})


def _bus_table(rows: list[dict]) -> Table:
    table = Table(title="bus: robot state broadcasts between two processes",
                  title_justify="left", **TABLE_STYLE)
    for head in ("stack", "bytes", "received", "p50 ms", "p99 ms", "msg/s flat out"):
        table.add_column(head, justify="left" if head == "stack" else "right")
    for r in rows:
        label = "raw Zenoh (floor)" if r["stack"] == "zenoh" else "qlacs (encode, decode)"
        table.add_row(label, str(r["payload_bytes"]), f"{r['received']}/{r['messages']}",
                      f"{r['p50_ms']:.3f}", f"{r['p99_ms']:.3f}", f"{r['throughput_msg_s']:.0f}")
    return table


@app.command("fleet")
def fleet(
    robots: Annotated[str, typer.Option(help="Fleet sizes.")] = "16,32,64",
    rooms: Annotated[int, typer.Option(help="Rooms of the generated mine.")] = 500,
    kind: Annotated[str, typer.Option(help=f"Generated mine kind: {', '.join(KINDS)}.")
                    ] = "grid",
    exits: Annotated[int, typer.Option(help="Exits of the generated mine.")] = 4,
    topology: Annotated[str, typer.Option(help="auto, mesh or routed (as qlacs run).")
                        ] = "auto",
    seed: SeedOpt = 1,
    out: OutOpt = None,
) -> None:
    """Many robot processes on one machine: completion, duplicates, RSS per robot process and
    bytes of learning state per robot, on a generated mine."""
    options = dict(locals())
    from deploy import bench_runtime as runtime
    from qlacs_kernel.mine_gen import generate, write_mine

    console, say = _consoles()
    try:
        pick(kind, list(KINDS), "--kind")
        started = _started()
        work = _runs_dir("fleet", out)
        mine_file = work / f"{kind}-{rooms}.json"
        write_mine(mine_file, generate(kind, rooms, exits, seed))
        rows = runtime.fleet_rows(str(mine_file), counts(robots, "--robots"), topology, work,
                                  say)
    except QlacsError as err:
        raise fail(err) from None
    rows = [dict(r, name=f"{kind} {rooms} rooms", errors=[] if r["complete"] and
                 not r["duplicates"] else [f"missed {r['missed']}, duplicates "
                                            f"{r['duplicates']}"]) for r in rows]
    console.print(_fleet_table(rows))
    _finish("fleet", options, started, rows, out, console, {})


def _fleet_table(rows: list[dict]) -> Table:
    table = Table(title="fleet: robot processes on one machine (qlacs run --time-scale 0)",
                  title_justify="left", **TABLE_STYLE)
    for head in ("robots", "topology", "complete", "dups", "wall s", "plan s", "coord s",
                 "RSS MB (med/max)", "learning kB (med/max)"):
        table.add_column(head, justify="right")
    for r in rows:
        table.add_row(str(r["robots"]), r["topology"], "yes" if r["complete"] else "NO",
                      str(r["duplicates"]), f"{r['wall_s']:.1f}", f"{r['planning_s']:.2f}",
                      f"{r['coordination_s']:.2f}", f"{r['rss_mb_median']}/{r['rss_mb_max']}",
                      f"{r['learning_kb_median']}/{r['learning_kb_max']}")
    return table


# ---- saved results ------------------------------------------------------------------------


@app.command("show")
def show(
    result: Annotated[Path, typer.Argument(help="A JSON file a bench suite wrote.")],
) -> None:
    """Print the tables of a saved run again (to compare runs, or to paste into the docs)."""
    try:
        doc = json.loads(result.read_text())
        suite, options, rows = doc["suite"], doc["command"]["options"], doc["rows"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise fail(ConfigError(f"{result}: not a bench result ({err})")) from None
    console = Console(highlight=False, width=100)
    console.print(f"{suite}, {doc['started']} on {doc['machine']['cpu_model']} "
                  f"({doc['machine']['cpus_usable']} CPUs usable)")
    if suite == "plan-quality":
        _print_quality(console, rows, options["budget"])
    elif suite == "plan-time":
        console.print(_time_table(rows, options["budget"]))
    else:
        tables = {"mission": _mission_table, "bus": _bus_table, "fleet": _fleet_table}
        if suite not in tables:
            raise fail(ConfigError(f"{result}: unknown suite {suite!r}"))
        console.print(tables[suite](rows))


# ---- output --------------------------------------------------------------------------------


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    import numpy as np

    uname = os.uname()
    return {
        "os": {"sysname": uname.sysname, "nodename": uname.nodename, "release": uname.release,
               "version": uname.version, "machine": uname.machine},
        "cpu_count": os.cpu_count(), "cpus_usable": len(os.sched_getaffinity(0)),
        "cpu_model": _proc_field("/proc/cpuinfo", "model name"),
        "memory": _proc_field("/proc/meminfo", "MemTotal"),
        "load_average": os.getloadavg(),  # other work on the machine skews the timings
        "python": sys.version.split()[0], "numpy": np.__version__,
        "ortools": ortools_version(), "platform": platform.platform(),
    }


def code_fingerprint() -> dict[str, dict[str, str]]:
    """sha256 (first 16 hex digits) and modification time of every measured source file."""
    out = {}
    for pattern in MEASURED:
        for path in sorted(REPO.glob(pattern)):
            stamp = datetime.fromtimestamp(path.stat().st_mtime).astimezone()
            out[str(path.relative_to(REPO))] = {
                "sha256": hashlib.sha256(path.read_bytes()).hexdigest()[:16],
                "modified": stamp.isoformat(timespec="seconds")}
    return out


_code_at_start: dict[str, dict[str, str]] = {}


def _started() -> str:
    """A suite starts: its time, and the fingerprint of the code it is about to run (taken
    now, not when `qlacs` imports this module: every `qlacs` command would hash the planner
    then, and not at the end: the files may change while a long suite runs)."""
    _code_at_start.update(code_fingerprint())
    return _now()


def _proc_field(path: str, key: str) -> str | None:
    """The first `key: value` of a /proc file (Linux only; None elsewhere)."""
    try:
        for line in Path(path).read_text().splitlines():
            if line.split(":")[0].strip() == key:
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def _now() -> str:
    return datetime.now().astimezone().isoformat(timespec="seconds")


def _consoles() -> tuple[Console, Callable[[str], None]]:
    """The table goes to stdout; progress lines go to stderr so stdout stays the result."""
    progress = Console(stderr=True, highlight=False)
    return Console(highlight=False, width=100), lambda line: progress.print(line, markup=False)


def _finish(suite: str, options: dict, started: str, rows: list[dict], out: Path | None,
            console: Console, extra: dict) -> None:
    """Write the JSON, say where, and exit 1 loudly if any plan failed its check."""
    failures = list(_failures(rows))
    path = out or Path("bench-results") / f"{suite}-{datetime.now():%Y%m%d-%H%M%S}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"schema": "qlacs.bench/1", "suite": suite, "started": started, "finished": _now(),
           "machine": machine(), "code": dict(_code_at_start),
           "command": {"argv": sys.argv, "options": _plain(options)},
           **extra, "rows": rows, "failures": len(failures)}
    path.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    console.print(f"results: {path}")
    for line in failures:
        console.print(f"[bold red]INVALID PLAN[/] {line}", soft_wrap=True)
    if failures:
        raise typer.Exit(1)


def _failures(rows: list[dict]) -> Iterator[str]:
    """One line per failed plan: which solver, on what, and everything wrong with it."""
    for row in rows:
        where = row.get("name") or f"{row['kind']} {row['rooms']} rooms"
        solved = [(s, row[s]) for s in ("ours", "ortools") if row.get(s)] or [("ours", row)]
        for solver, result in solved:
            if result["errors"]:
                yield (f"{solver} on {where}, {row['robots']} robots: "
                       f"{'; '.join(result['errors'])}")


def _plain(options: dict) -> dict:
    return {k: str(v) if isinstance(v, Path) else v for k, v in options.items()}
