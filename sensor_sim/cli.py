"""`qlacs sensors` / `python -m sensor_sim`: serve the sensor readings of a mine."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.cli_options import (
    Client,
    Clock,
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
    fail,
    setup_logging,
    single_command_main,
)
from qlacs_kernel.keys import check_id
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.sensor_faults import MODES, parse_sensor_fault

Faults = Annotated[Optional[list[str]], typer.Option(
    "--fault", metavar="ROOM:KIND:MODE[:k=v,...]",
    help=f"Inject a sensor fault, e.g. E:tg:nan, *:rc:drift:rate=0.5, A:tg:slow:delay=3 (ROOM "
    f"and KIND may be *; modes: {', '.join(MODES)}), or one robot's own sensor, e.g. "
    "robot-sensor:R2:tg:low:factor=0.1. Repeatable.")]


def command(
    mission: Mission,
    mine: MineSpec = defaults.MINE,
    seed: Annotated[int, typer.Option(help="Seed of the ground truth and the noise.")
                    ] = defaults.SEED,
    skip_unreachable: SkipUnreachable = False,
    connect: Connect = None,
    listen: Listen = None,
    lease_ms: LeaseMs = defaults.LEASE_MS,
    zenoh_config: ZenohConfig = None,
    fault: Faults = None,
    clock: Clock = defaults.CLOCK,
    client: Client = False,
    robot: Annotated[Optional[str], typer.Option(
        "--robot", help="Stand for this robot's own instruments only: beside it, in its "
        "network namespace (`qlacs run --comms visibility`), its queryable declared complete "
        "so that the robot's queries come here and never cross the radio.")] = None,
    secure: Secure = None,
    verbose: Verbose = 1,
) -> None:
    """Serve roof-crack (rc) and toxic-gas (tg) readings for every room of the mine.

    Ends (exit 0) when the mission's coordinator publishes its report, as the coordinator
    ends with the mission, or on Ctrl-C / SIGTERM.
    """
    try:
        faults = tuple(parse_sensor_fault(text) for text in fault or ())
    except ConfigError as err:
        raise fail(err) from None
    setup_logging(verbose, "sensors", zenoh=True, secure=secure is not None)

    def body() -> int:
        from sensor_sim.service import SensorSettings, run  # not for --help or `qlacs`

        settings = SensorSettings(
            mission=mission, mine=load_mine(mine, skip_unreachable=skip_unreachable), seed=seed,
            bus=bus_settings(connect, listen, lease_ms, zenoh_config,
                             mode="client" if client else "peer", secure=secure,
                             name="sensors"), faults=faults,
            clock=clock, robot=check_id(robot, "robot id") if robot else None)
        return run(settings)

    exit_with(body)


def main() -> None:
    single_command_main(command)
