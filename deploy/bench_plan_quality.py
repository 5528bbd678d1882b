"""`qlacs bench plan-quality`: our min-max planner's makespan against best known values (the
mtsp instances) and the lower bound (the SubT maps), beside OR-Tools on the same problem."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer
from rich.console import Console
from rich.table import Table

from deploy.bench_options import OutOpt, SeedOpt, counts, pick
from deploy.bench_problems import closed_tour_problem, load_bks, load_cities, mine_problem
from deploy.bench_results import TABLE_STYLE, consoles, finish, gap_pct, pct, start
from deploy.bench_solvers import OrTools, run_ours
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.io.cli_options import fail

if TYPE_CHECKING:  # the planner is imported when the suite runs (see bench_problems)
    from qlacs_kernel.planning import PlanningProblem

SHARED = Path(__file__).resolve().parents[2] / "shared"
#: SubT maps plan-quality runs by default: every circuit's practice worlds and the finals'.
DEFAULT_SUBT = tuple(
    f"{circuit}_practice_0{k}" for circuit in ("tunnel_circuit", "cave_circuit",
                                               "urban_circuit", "finals") for k in (1, 2, 3))

SharedOpt = Annotated[Path, typer.Option(
    help="The benchmark data directory, not in the repository: benchmarks/mtsp (min-max "
    "mTSP instances) and maps/subt (the *.dot files of osrf/subt's subt_ign/worlds).")]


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
    if not chosen:
        return []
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
    console, say = consoles()
    try:
        if not budget > 0:
            raise ConfigError(f"--budget {budget}: must be > 0 seconds")
        data, maps = shared / "benchmarks" / "mtsp", shared / "maps" / "subt"
        chosen = pick(instances, _available(data, ".tsv", instances, "--instances"),
                      "--instances")
        maps_chosen = pick(subt, _available(maps, ".dot", subt, "--subt"), "--subt")
        if not chosen and not maps_chosen:
            raise ConfigError("--instances none and --subt none: nothing to measure")
        mtsp_m = counts(robots, "--robots") if robots else None
        subt_m = counts(subt_robots, "--subt-robots")
        started = start()
        ortools = OrTools(not no_ortools, console)
        rows = (mtsp_rows(data, chosen, mtsp_m, seed, budget, ortools, say)
                + subt_rows(maps, maps_chosen, subt_m, seed, budget, ortools, say))
    except QlacsError as err:
        raise fail(err) from None
    print_quality(console, rows, budget)
    finish("plan-quality", options, started, rows, out, console, {"ortools": ortools.status})


def print_quality(console: Console, rows: list[dict], budget: float) -> None:
    for part, title in (("mtsp", "makespan / best known"), ("subt", "makespan / lower bound")):
        part_rows = [r for r in rows if r["set"] == part]
        if part_rows:
            console.print(_quality_table(part_rows, f"{part}: {title}, budget {budget:g} s"))


def show(console: Console, rows: list[dict], options: dict) -> None:
    """A saved run's tables, for `qlacs bench show`."""
    print_quality(console, rows, options["budget"])


#: What each data set is and where it comes from (neither is in the repository).
_SOURCES = {
    "--instances": "the min-max mTSP instances, NAME.tsv files and bks.json (the instances of "
                   "Mahmoudinazlou & Kwon 2024, github.com/Sasanm88/m-TSP)",
    "--subt": "the DARPA SubT maps, the subt_ign/worlds/*.dot files of github.com/osrf/subt "
              "(Apache 2.0)",
}


def _available(folder: Path, suffix: str, wanted: str, option: str) -> list[str]:
    """The benchmark names a folder offers; a one-line error naming what is missing, where to
    get it and how to point at it, if the folder is not there and the set is wanted."""
    if folder.is_dir():
        return sorted(p.stem for p in folder.iterdir() if p.suffix == suffix)
    if wanted.strip().casefold() == "none":
        return []
    raise ConfigError(f"plan-quality needs {folder}: {_SOURCES[option]}; put them there, or "
                      f"give --shared DIR holding {folder.relative_to(folder.parents[1])}/, "
                      f"or leave the set out with {option} none")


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
    return pct((ours["makespan"] / other["makespan"] - 1) * 100)


def _solver_cells(result: dict | None, digits: int) -> tuple[str, str, str]:
    if result is None:
        return "-", "-", "-"
    if result["errors"]:
        return "[bold red]INVALID[/]", "", f"{result['seconds']:.1f}"
    gap = result["gap_pct"]
    return (f"{result['makespan']:.{digits}f}", "-" if gap is None else pct(gap),
            f"{result['seconds']:.1f}")
