"""`qlacs bench sim`: how fast the simulator runs the real cores (issue 7's targets).

- mission: the paper's mine, 3 robots, R2 killed after its first inspection; the first run of
  the process (cold: planning and imports' caches empty) and the median of the next ones (warm:
  the first plan and the identical re-plans memoised, as in a campaign);
- campaign: random fault schedules on a generated 30-room grid, 3 to 6 robots, on one core,
  every run checked against the invariants;
- fleet: one mission of many robots on a large generated mine, planning included.

Times are the process's own CPU time (`time.process_time`) around `deploy.sim`'s own calls, so
that other work on a shared machine does not count (it still slows the caches; quiet-machine
figures are lower); the wall time is in the JSON beside it. The machine and the code's
fingerprint go in the JSON as for every suite. A violation is a failed row (exit 1).
"""

from __future__ import annotations

import statistics
import time
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from deploy.bench_options import OutOpt, SeedOpt
from deploy.bench_results import TABLE_STYLE, consoles, finish, start
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.io.cli_options import fail


def _mission_row(repeats: int, seed: int) -> dict:
    from deploy.sim import invariants
    from deploy.sim.mission import SimSpec, simulate
    from deploy.sim.schedule import parse
    from qlacs_kernel.mine_io import load_mine

    mine = load_mine("2ee")
    spec, faults = SimSpec(mine=mine, robots=3, seed=seed), [parse("kill:R2:after=1")]
    times, errors = [], []
    for i in range(repeats + 1):
        t0 = time.process_time()
        out = simulate(spec, faults, seed=seed + i)
        times.append(time.process_time() - t0)
        errors += [str(v) for v in invariants.check(out, mine, seed)]
    return {"name": "2EE, 3 robots, kill:R2:after=1", "robots": 3, "runs": repeats + 1,
            "cold_ms": round(times[0] * 1000, 2),
            "warm_ms": round(statistics.median(times[1:]) * 1000, 2),
            "warm_max_ms": round(max(times[1:]) * 1000, 2), "errors": errors[:5]}


def _campaign_row(runs: int, seed: int, say) -> dict:
    from deploy.sim import campaign as camp
    from deploy.sim.mission import SimSpec
    from qlacs_kernel.mine_gen import generate_mine

    mine = generate_mine("grid", 30, 2, 7)
    per = [runs // 4 + (1 if i < runs % 4 else 0) for i in range(4)]
    t0, w0 = time.process_time(), time.perf_counter()
    bad, done = [], 0
    for robots, n in zip((3, 4, 5, 6), per):
        c = camp.Campaign(spec=SimSpec(mine=mine, mine_spec="grid 30", robots=robots,
                                       seed=seed), runs=n, seed=seed + 10_000 * robots,
                          horizon_s=5.0)
        for r in camp.run(c):
            done += 1
            bad += [f"seed {r.seed}, {robots} robots: {v}" for v in r.violations]
        say(f"campaign: {done}/{runs} runs")
    total = time.process_time() - t0
    return {"name": "grid 30 rooms, 3-6 robots, random faults", "robots": "3-6", "runs": runs,
            "total_s": round(total, 2), "ms_per_run": round(1000 * total / max(runs, 1), 2),
            "wall_s": round(time.perf_counter() - w0, 2),
            "violations": len(bad), "errors": bad[:5]}


def _fleet_row(robots: int, rooms: int, budget: float, seed: int) -> dict:
    from deploy.sim import invariants
    from deploy.sim.mission import SimSpec, simulate
    from qlacs_kernel.mine_gen import generate_mine

    t0, w0 = time.process_time(), time.perf_counter()
    mine = generate_mine("grid", rooms, max(2, robots // 50), seed)
    spec = SimSpec(mine=mine, robots=robots, seed=seed, time_budget_s=budget)
    out = simulate(spec, [], seed=seed)
    total = time.process_time() - t0
    r = out.report or {}
    errors = [str(v) for v in invariants.check(out, mine, seed)]
    return {"name": f"grid {len(mine.rooms)} rooms, {robots} robots, no faults",
            "robots": robots, "runs": 1, "total_s": round(total, 2),
            "wall_s": round(time.perf_counter() - w0, 2),
            "planning_s": r.get("planning_time_s"), "makespan": r.get("makespan"),
            "sim_end_s": round(out.end_s, 3), "complete": bool(r.get("complete")),
            "errors": errors[:5]}


def sim(
    repeats: Annotated[int, typer.Option(help="Warm runs of the 2EE mission.")] = 50,
    runs: Annotated[int, typer.Option(help="Random schedules of the campaign row.")] = 1000,
    fleet: Annotated[str, typer.Option(
        help="ROBOTSxROOMS of the fleet row, e.g. 1000x5000, or 'none'.")] = "1000x5000",
    budget: Annotated[float, typer.Option(help="Seconds the fleet's first plan may take.")
                      ] = 20.0,
    seed: SeedOpt = 1,
    out: OutOpt = None,
) -> None:
    """The simulator's speed: one 2EE mission with a kill, a campaign of random fault
    schedules on a 30-room mine, and one mission of a large fleet."""
    options = dict(locals())
    console, say = consoles()
    try:
        if repeats < 1 or runs < 4:
            raise ConfigError("--repeats must be 1 or more and --runs 4 or more")
        size = None
        if fleet != "none":
            try:
                n, m = (int(x) for x in fleet.lower().split("x"))
            except ValueError:
                raise ConfigError(f"--fleet {fleet!r}: write ROBOTSxROOMS, e.g. 1000x5000, or "
                                  "none") from None
            size = (n, m)
        started = start()
        say("mission: 2EE with a kill")
        rows = [_mission_row(repeats, seed)]
        rows.append(_campaign_row(runs, seed, say))
        if size is not None:
            say(f"fleet: {size[0]} robots on {size[1]} rooms (planning included)")
            rows.append(_fleet_row(size[0], size[1], budget, seed))
    except QlacsError as err:
        raise fail(err) from None
    console.print(sim_table(rows))
    finish("sim", options, started, rows, out, console, {})


def sim_table(rows: list[dict]) -> Table:
    table = Table(title="sim: the real cores on a simulated network and clock (CPU time)",
                  title_justify="left", **TABLE_STYLE)
    for head in ("row", "runs", "figure", "violations"):
        table.add_column(head, justify="left" if head in ("row", "figure") else "right")
    for r in rows:
        if "cold_ms" in r:
            figure = f"{r['warm_ms']:.1f} ms a mission warm (max {r['warm_max_ms']:.1f}), " \
                     f"{r['cold_ms']:.1f} ms cold"
        elif "ms_per_run" in r:
            figure = f"{r['total_s']:.1f} s in all, {r['ms_per_run']:.1f} ms a run"
        else:
            figure = (f"{r['total_s']:.1f} s in all, planning {r['planning_s'] or 0:.1f} s, "
                      f"{'complete' if r['complete'] else 'NOT complete'}")
        table.add_row(r["name"], str(r["runs"]), figure, str(len(r["errors"])))
    return table


def show(console: Console, rows: list[dict], options: dict) -> None:
    console.print(sim_table(rows))
