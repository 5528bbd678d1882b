"""`qlacs bench mission`, `bus` and `fleet`: the suites that start real processes (the
measuring is in deploy/bench_runtime.py); their options, their tables, where their runs go."""

from __future__ import annotations

from datetime import datetime
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from deploy.bench_options import OutOpt, SeedOpt, counts, names, pick
from deploy.bench_results import TABLE_STYLE, consoles, finish, start
from qlacs_kernel.errors import ConfigError, QlacsError
from qlacs_kernel.io.cli_options import Secure, fail
from qlacs_kernel.mine_gen import KINDS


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
    console, say = consoles()
    try:
        if runs < 1:
            raise ConfigError(f"--runs {runs}: at least 1")
        started = start()
        if clock not in ("wall", "sim"):
            raise ConfigError(f"--clock {clock!r}: use wall or sim")
        rows = runtime.mission_rows(names(mines), counts(robots, "--robots"), runs,
                                    _runs_dir("mission", out), say, clock, secure)
    except QlacsError as err:
        raise fail(err) from None
    rows = [dict(r, name=r["mine"], errors=[]) for r in rows]
    console.print(_mission_table(rows))
    finish("mission", options, started, rows, out, console, {})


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
    console, _ = consoles()
    try:
        if messages < 10 or rate <= 0 or rooms < 1:
            raise ConfigError("--messages >= 10, --rate > 0 and --rooms >= 1, please")
        started = start()
        results = runtime.bus_rows(messages, rate, rooms)
    except QlacsError as err:
        raise fail(err) from None
    rows = [dict(vars(r), name=r.stack, robots=1, errors=[]) for r in results]
    console.print(_bus_table(rows))
    finish("bus", options, started, rows, out, console, {})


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

    console, say = consoles()
    try:
        pick(kind, list(KINDS), "--kind")
        started = start()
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
    finish("fleet", options, started, rows, out, console, {})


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


def show_mission(console: Console, rows: list[dict], options: dict) -> None:
    """A saved run's table, for `qlacs bench show`."""
    console.print(_mission_table(rows))


def show_bus(console: Console, rows: list[dict], options: dict) -> None:
    """A saved run's table, for `qlacs bench show`."""
    console.print(_bus_table(rows))


def show_fleet(console: Console, rows: list[dict], options: dict) -> None:
    """A saved run's table, for `qlacs bench show`."""
    console.print(_fleet_table(rows))
