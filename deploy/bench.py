"""`qlacs bench`: the benchmark suites whose figures docs/BENCHMARKS.md records.

plan-quality puts the min-max planner beside published best known values (the min-max mTSP
instances in ../shared/benchmarks/mtsp) and beside the lower bound (the DARPA SubT maps in
../shared/maps/subt; neither is in the repository, `--shared` points elsewhere), with
OR-Tools' routing solver run on the same problem, with the same time budget, in the same run,
so the comparison never mixes machines or days. plan-time
measures how planning scales with the mine's size and the number of robots.

Every suite prints a table and writes JSON holding the machine, the command line and every
row, so a figure in the docs can always be traced back to the run that produced it. A plan
that fails its check is reported loudly and never shown as a number; the suite then exits 1.
OR-Tools is an optional, benchmark-only dependency (`pip install 'qlacs-fleet[bench]'`).

This module is the Typer app: each suite is a command in its own module (bench_plan_quality,
bench_plan_time, bench_processes), registered here with `add_suite`, which also tells
`qlacs bench show` how to print a saved run of it. What the suites share is in bench_options
(options, parsing) and bench_results (consoles, tables' style, the JSON); the problems and
solvers plan-quality compares in bench_problems and bench_solvers.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from deploy import bench_auth, bench_plan_quality, bench_plan_time, bench_processes, bench_sim
from deploy.bench_problems import closed_tour_problem, load_bks, load_cities, mine_problem
from deploy.bench_solvers import check_routes, ortools_version, run_ours, solve_ortools
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.cli_options import fail

#: The app, and what tests and scripts import from deploy.bench (the suites' own modules hold
#: them now).
__all__ = ["app", "add_suite", "check_routes", "closed_tour_problem", "ConfigError",
           "load_bks", "load_cities", "mine_problem", "ortools_version", "run_ours",
           "solve_ortools"]

app = typer.Typer(no_args_is_help=True, add_completion=False,
                  help="Benchmarks: plan quality against best known values, the lower bound "
                  "and OR-Tools; planning time against mine size; whole missions, the bus and "
                  "large fleets of robot processes.")

#: How `qlacs bench show` prints a saved run: (stdout console, its rows, its options).
Printer = Callable[[Console, list[dict], dict], None]
#: Each registered suite's printer, by suite name (the `suite` of its JSON).
PRINTERS: dict[str, Printer] = {}


def add_suite(name: str, command: Callable[..., None], printer: Printer) -> None:
    """Register a suite: `qlacs bench NAME` runs `command` (a Typer command: its parameters
    are the options, its docstring the help), and `qlacs bench show` prints its saved runs with
    `printer`. Commands are listed in --help in the order they are added."""
    app.command(name)(command)
    PRINTERS[name] = printer


add_suite("plan-quality", bench_plan_quality.plan_quality, bench_plan_quality.show)
add_suite("plan-time", bench_plan_time.plan_time, bench_plan_time.show)
add_suite("mission", bench_processes.mission, bench_processes.show_mission)
add_suite("bus", bench_processes.bus, bench_processes.show_bus)
add_suite("fleet", bench_processes.fleet, bench_processes.show_fleet)
add_suite("sim", bench_sim.sim, bench_sim.show)
add_suite("auth", bench_auth.bench_auth, bench_auth.show)
# A new suite: one more add_suite line here, before `show` (which stays last in --help).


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
    if suite not in PRINTERS:
        raise fail(ConfigError(f"{result}: unknown suite {suite!r}"))
    PRINTERS[suite](console, rows, options)
