"""`qlacs bench plan-time`: planning time, makespan and gap to the lower bound against the
mine's size and the number of robots, on generated mines, and the time of a re-plan."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer
from rich.console import Console
from rich.table import Table

from deploy.bench_options import OutOpt, SeedOpt, counts, pick
from deploy.bench_results import TABLE_STYLE, consoles, finish, gap_pct, pct, start
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.fleet import resolve_entrances, robot_ids
from qlacs_kernel.io.cli_options import fail
from qlacs_kernel.mine_gen import KINDS

if TYPE_CHECKING:  # the generator and the planner are imported when the suite runs
    from qlacs_kernel.mine import Mine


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
    console, say = consoles()
    try:
        kind_list = pick(kinds, list(KINDS), "--kinds")
        size_list = counts(sizes, "--sizes")
        robot_list = counts(robots, "--robots")
        if budget is not None and not budget > 0:
            raise ConfigError(f"--budget {budget}: must be > 0 seconds")
        started = start()
        rows = time_rows(kind_list, size_list, robot_list, exits, seed, budget, say)
    except QlacsError as err:
        raise fail(err) from None
    console.print(time_table(rows, budget))
    finish("plan-time", options, started, rows, out, console, {})


def time_table(rows: list[dict], budget: float | None) -> Table:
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
                      f"{r['lower_bound']:.1f}", pct(r["gap_pct"]),
                      "-" if replan is None else f"{replan:.2f}")
    return table


def show(console: Console, rows: list[dict], options: dict) -> None:
    """A saved run's table, for `qlacs bench show`."""
    console.print(time_table(rows, options["budget"]))
