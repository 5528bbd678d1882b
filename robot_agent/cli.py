"""`qlacs agent` / `python -m robot_agent`: run one robot."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.cli_options import (
    Client,
    Clock,
    Comms,
    Connect,
    LeaseMs,
    Listen,
    Mission,
    Router,
    Secure,
    Verbose,
    ZenohConfig,
    bus_settings,
    exit_with,
    setup_logging,
    single_command_main,
)


def command(
    robot: Annotated[str, typer.Option("--id", help="This robot's id, e.g. R1.")],
    mission: Mission,
    entrance: Annotated[Optional[str], typer.Option(
        help="Room the robot starts in (default: the coordinator assigns an exit).")] = None,
    time_scale: Annotated[float, typer.Option(
        help="Seconds an edge of cost 1 takes to travel (0: as fast as possible).")
    ] = defaults.TIME_SCALE,
    sensor_timeout: Annotated[float, typer.Option(help="Seconds to wait for one sensor reply.")
                              ] = defaults.SENSOR_TIMEOUT_S,
    join_timeout: Annotated[float, typer.Option(help="Seconds to wait for a plan.")
                            ] = defaults.JOIN_TIMEOUT_S,
    connect: Connect = None,
    listen: Listen = None,
    lease_ms: LeaseMs = defaults.LEASE_MS,
    zenoh_config: ZenohConfig = None,
    client: Client = False,
    router: Router = False,
    clock: Clock = defaults.CLOCK,
    comms: Comms = defaults.COMMS,
    store: Annotated[Optional[Path], typer.Option(
        help="File of this robot's durable store: its results and what it carries for others "
             "survive a restart (default: kept in memory only).")] = None,
    secure: Secure = None,
    verbose: Verbose = 1,
) -> None:
    """Run one robot: join the mission, follow its route, inspect, shut down at the exit."""
    setup_logging(verbose, f"robot[{robot}]", zenoh=True, secure=secure is not None)

    def body() -> int:
        from robot_agent.agent import AgentSettings, run  # not for --help or `qlacs`
        from robot_agent.state import RobotSettings

        settings = AgentSettings(
            core=RobotSettings(robot=robot, mission=mission, entrance=entrance,
                               time_scale=time_scale, sensor_timeout_s=sensor_timeout,
                               join_timeout_s=join_timeout, clock=clock,
                               comms=comms),
            bus=bus_settings(connect, listen, lease_ms, zenoh_config,
                             mode=_mode(client, router), secure=secure,
                             name=robot),
            store=store)
        return run(settings)

    exit_with(body)


def _mode(client: bool, router: bool) -> str:
    if client and router:
        raise ConfigError("--client and --router: choose one (a client routes nothing)")
    return "client" if client else "router" if router else "peer"


def main() -> None:
    single_command_main(command)
