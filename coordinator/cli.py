"""`qlacs coordinator` / `python -m coordinator`: plan and supervise one mission."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from qlacs_kernel import defaults
from qlacs_kernel.comms import parse_comms
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fleet import PLANNERS
from qlacs_kernel.io.bus import DEFAULT_LEASE_MS
from qlacs_kernel.io.cli_options import (
    Client,
    Clock,
    Comms,
    Connect,
    LeaseMs,
    Listen,
    MineSpec,
    Mission,
    Secure,
    SkipUnreachable,
    Verbose,
    ZenohConfig,
    bus_settings,
    exit_with,
    setup_logging,
    single_command_main,
)
from qlacs_kernel.mine_io import load_mine


def command(
    mission: Mission,
    mine: MineSpec = "2ee",
    robots: Annotated[int, typer.Option(help="How many robots to wait for and plan for.")] = 2,
    planner: Annotated[str, typer.Option(help=f"Planner: {' or '.join(PLANNERS)}.")] = "minmax",
    seed: Annotated[int, typer.Option(help="Planner seed: the same seed gives the same plan.")
                    ] = 1,
    report: Annotated[Optional[Path], typer.Option(help="Write the report JSON here.")] = None,
    store: Annotated[Optional[Path], typer.Option(
        help="The SQLite mission store (default: mission.db beside the report). A restarted "
        "coordinator recovers the mission from it.")] = None,
    skip_unreachable: SkipUnreachable = False,
    join_timeout: Annotated[float, typer.Option(help="Seconds to wait for the robots.")] = 60.0,
    timeout: Annotated[float, typer.Option(help="Seconds the mission may last.")] = 3600.0,
    time_budget: Annotated[Optional[float], typer.Option(
        help="Seconds the planner may search (default: until it converges).")] = None,
    time_scale: Annotated[float, typer.Option(
        help="The robots' seconds per unit of edge cost (under --comms visibility, when a robot "
        "out of contact is overdue).")] = defaults.TIME_SCALE,
    connect: Connect = None,
    listen: Listen = None,
    lease_ms: LeaseMs = DEFAULT_LEASE_MS,
    zenoh_config: ZenohConfig = None,
    clock: Clock = "wall",
    comms: Comms = defaults.COMMS,
    client: Client = False,
    secure: Secure = None,
    verbose: Verbose = 1,
) -> None:
    """Run the coordinator: plan the routes, collect every inspection, write the report.

    Waits for the robots and a sensors process first. Exits with the code of the mission's
    entry decision, first match wins: 4 do not enter (a room is unsafe), 3 aborted, 1 rooms
    not inspected, 5 rooms inconclusive, 0 clear.
    """
    setup_logging(verbose, "coordinator", zenoh=True, secure=secure is not None)

    def body() -> int:
        from coordinator.service import CoordinatorSettings, run  # not for --help or `qlacs`

        if planner not in PLANNERS:
            raise ConfigError(f"--planner {planner!r}: use one of {', '.join(PLANNERS)}")
        if time_scale < 0:
            raise ConfigError(f"--time-scale {time_scale}: must be 0 or more")
        parse_comms(comms)  # a bad one: one line, exit 2
        settings = CoordinatorSettings(
            mission=mission, mine=load_mine(mine, skip_unreachable=skip_unreachable),
            robots=robots, planner=planner, seed=seed, report=report, store=store,
            join_timeout_s=join_timeout, mission_timeout_s=timeout, time_budget_s=time_budget,
            bus=bus_settings(connect, listen, lease_ms, zenoh_config,
                             mode="client" if client else "peer", secure=secure,
                             name="coordinator"), clock=clock, comms=comms, time_scale=time_scale,
            lease_ms=lease_ms)
        return run(settings)

    exit_with(body)


def main() -> None:
    single_command_main(command)
