"""`qlacs bench plan-quality`: our min-max planner's makespan against best known values (the
mtsp instances) and the lower bound (the SubT maps), beside LKH-3, PyVRP and OR-Tools on the
same problem, the same budget, in the same run; the median of several seeds each."""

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
from deploy.bench_solvers import PEERS, Peer, peers, run_ours, run_seeds
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.io.cli_options import fail

if TYPE_CHECKING:  # the planner is imported when the suite runs (see bench_problems)
    from qlacs_kernel.planning import PlanningProblem

SHARED = Path(__file__).resolve().parents[2] / "shared"
#: SubT maps plan-quality runs by default: every circuit's practice worlds and the finals'.
DEFAULT_SUBT = tuple(
    f"{circuit}_practice_0{k}" for circuit in ("tunnel_circuit", "cave_circuit",
                                               "urban_circuit", "finals") for k in (1, 2, 3))

#: The tables' width: ours and three peers, three columns each.
QUALITY_WIDTH = 150

SharedOpt = Annotated[Path, typer.Option(
    help="The benchmark data directory, not in the repository: benchmarks/mtsp (min-max "
    "mTSP instances) and maps/subt (the *.dot files of osrf/subt's subt_ign/worlds).")]


def compare(problem: PlanningProblem, reference: float | None, seeds: list[int],
            budget: float, others: list[Peer], bound: float | None = None) -> dict[str, Any]:
    """Ours then each peer on one problem, once per seed (the median counts), each with its
    gap to the reference value; `bound` is the problem's lower bound if the caller has it."""
    from qlacs_kernel.planning import lower_bound

    row: dict[str, Any] = {"lower_bound": lower_bound(problem) if bound is None else bound,
                           "ours": run_seeds(lambda s: run_ours(problem, s, budget), seeds)}
    for peer in others:
        row[peer.key] = peer.run(problem, budget, seeds)
    for solver in ("ours", *(peer.key for peer in others)):
        if row[solver] is not None:
            row[solver]["gap_pct"] = gap_pct(row[solver]["makespan"], reference)
    return row


def mtsp_rows(data: Path, chosen: list[str], robots: list[int] | None, seeds: list[int],
              budget: float, others: list[Peer], say: Callable[[str], None]) -> list[dict]:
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
                     **compare(closed_tour_problem(xy, m), best, seeds, budget, others)})
    return rows


def subt_rows(maps: Path, chosen: list[str], robots: list[int], seeds: list[int],
              budget: float, others: list[Peer], say: Callable[[str], None]) -> list[dict]:
    """One row per (map, robots), measured against the lower bound (no best known exists).

    Maps are loaded with skip_unreachable: two of them hold an isolated tile that no robot
    can reach; it is left out and listed in the row.
    """
    if not chosen:
        return []
    from coordinator.routes import certified_bounds
    from qlacs_kernel.fleet import resolve_entrances, robot_ids
    from qlacs_kernel.mine_io import load_mine

    todo = [(name, m) for name in chosen for m in robots]
    rows = []
    for k, (name, m) in enumerate(todo, start=1):
        mine = load_mine(maps / f"{name}.dot", skip_unreachable=True)
        say(f"[{k}/{len(todo)}] subt {name} ({len(mine.rooms)} rooms), {m} robots")
        problem = mine_problem(mine, m)
        # The certified bound: the best of the closure's, the pigeonhole's and the mine
        # graph's (issue 16).
        three = certified_bounds(mine, resolve_entrances(mine, robot_ids(m)))
        bound = max(three.values())
        rows.append({"set": "subt", "name": name, "size": len(mine.rooms), "robots": m,
                     "reference": "lower_bound", "reference_value": bound,
                     **{f"{kind}_bound": value for kind, value in three.items()},
                     "unreachable": list(mine.unreachable),
                     **compare(problem, bound, seeds, budget, others, bound=bound)})
    return rows


def plan_quality(
    budget: Annotated[float, typer.Option(
        help="Seconds each solver may search per problem and seed (ours and every peer "
        "alike).")] = 10.0,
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
    no_lkh: Annotated[bool, typer.Option("--no-lkh", help="Do not run LKH-3 (elkai).")
                      ] = False,
    no_pyvrp: Annotated[bool, typer.Option("--no-pyvrp", help="Do not run PyVRP.")] = False,
    seed: SeedOpt = 1,
    seeds: Annotated[int, typer.Option(
        help="Seeds per row, --seed onwards, for every solver that takes one (ours, LKH-3, "
        "PyVRP): the median makespan counts. OR-Tools is deterministic: it runs once.")] = 5,
    shared: SharedOpt = SHARED,
    out: OutOpt = None,
) -> None:
    """Makespan against best known (mtsp) and the lower bound (SubT), beside the peers."""
    options = dict(locals())
    console, say = consoles()
    try:
        if not budget > 0:
            raise ConfigError(f"--budget {budget}: must be > 0 seconds")
        if seeds < 1:
            raise ConfigError(f"--seeds {seeds}: must be >= 1")
        data, maps = shared / "benchmarks" / "mtsp", shared / "maps" / "subt"
        chosen = pick(instances, _available(data, ".tsv", instances, "--instances"),
                      "--instances")
        maps_chosen = pick(subt, _available(maps, ".dot", subt, "--subt"), "--subt")
        if not chosen and not maps_chosen:
            raise ConfigError("--instances none and --subt none: nothing to measure")
        mtsp_m = counts(robots, "--robots") if robots else None
        subt_m = counts(subt_robots, "--subt-robots")
        started = start()
        others = peers({"ortools": not no_ortools, "lkh": not no_lkh,
                        "pyvrp": not no_pyvrp}, console)
        used = list(range(seed, seed + seeds))
        rows = (mtsp_rows(data, chosen, mtsp_m, used, budget, others, say)
                + subt_rows(maps, maps_chosen, subt_m, used, budget, others, say))
    except QlacsError as err:
        raise fail(err) from None
    status = {peer.key: peer.status for peer in others}
    print_quality(console, rows, budget, status, used)
    finish("plan-quality", options, started, rows, out, console,
           {**status, "versions": {peer.key: peer.version for peer in others}})


def print_quality(console: Console, rows: list[dict], budget: float,
                  status: dict[str, str], seeds: list[int]) -> None:
    """The tables, one per set; `status` says for each peer whether it ran ("ok") or why
    not, which its column then reads."""
    console.width = max(console.width, QUALITY_WIDTH)
    for part, title in (("mtsp", "makespan / best known"), ("subt", "makespan / lower bound")):
        part_rows = [r for r in rows if r["set"] == part]
        if part_rows:
            console.print(_quality_table(part_rows, f"{part}: {title}, budget {budget:g} s",
                                         status, seeds))


def show(console: Console, rows: list[dict], options: dict) -> None:
    """A saved run's tables, for `qlacs bench show` (a run from before the peers or --seeds:
    one seed, and the peers it did not run read "not run")."""
    seeds = list(range(options["seed"], options["seed"] + options.get("seeds", 1)))
    status = {key: f"skipped (--no-{key})" if options.get(f"no_{key}") else
              "ok" if any(r.get(key) for r in rows) else
              "not installed" if f"no_{key}" in options else "not run"
              for key, *_ in PEERS}
    print_quality(console, rows, options["budget"], status, seeds)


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


def _quality_table(rows: list[dict], title: str, status: dict[str, str],
                   seeds: list[int]) -> Table:
    said = (f"seed {seeds[0]}" if len(seeds) == 1 else
            f"the median of seeds {seeds[0]}-{seeds[-1]}")
    caption = (f"{'* certified optimal. ' if any(r.get('certified') for r in rows) else ''}"
               f"Each solver: {said}; OR-Tools (deterministic) runs once. s: median wall "
               "seconds. ours/best: ours to the best peer.")
    table = Table(title=title, title_justify="left", caption_justify="left",
                  caption=caption, **TABLE_STYLE)
    reference = "best known" if rows[0]["reference"] == "best_known" else "bound"
    for head in ("instance", "n", "m", reference, "ours", "gap", "s"):
        table.add_column(head, justify="left" if head == "instance" else "right")
    ran = [(key, label) for key, label, *_ in PEERS if status[key] == "ok"]
    for key, label, *_ in PEERS:
        for head in ((label, "gap", "s") if status[key] == "ok" else (label,)):
            table.add_column(head, justify="right")
    table.add_column("ours/best", justify="right")
    digits = 2 if rows[0]["set"] == "mtsp" else 1  # as published; SubT doors cost whole units
    for r in rows:
        value = r["reference_value"]
        ref = "-" if value is None else f"{value:.{digits}f}{'*' if r.get('certified') else ''}"
        cells = [r["name"], str(r["size"]), str(r["robots"]), ref,
                 *_solver_cells(r["ours"], digits)]
        for key, _, *_ in PEERS:
            cells += _solver_cells(r.get(key), digits) if status[key] == "ok" else [
                status[key]]
        table.add_row(*cells, _versus(r["ours"], [r.get(key) for key, _ in ran]))
    return table


def _versus(ours: dict, others: list[dict | None]) -> str:
    """Our makespan against the best peer's, in percent (negative: ours is shorter)."""
    theirs = [o["makespan"] for o in others if o and o.get("makespan") is not None]
    if ours["makespan"] is None or not theirs:
        return "-"
    return pct((ours["makespan"] / min(theirs) - 1) * 100)


def _solver_cells(result: dict | None, digits: int) -> tuple[str, str, str]:
    if result is None:
        return "-", "-", "-"
    if result.get("unsupported"):
        return "n/a", "", ""
    if result["errors"]:
        return "[bold red]INVALID[/]", "", f"{result['seconds']:.1f}"
    gap = result["gap_pct"]
    return (f"{result['makespan']:.{digits}f}", "-" if gap is None else pct(gap),
            f"{result['seconds']:.1f}")
