"""`qlacs sensors` / `python -m sensor_sim`: serve the sensor readings of a mine."""

from __future__ import annotations

from typing import Annotated

import typer

from qlacs_kernel.bus import DEFAULT_LEASE_MS
from qlacs_kernel.cli_options import (
    Connect,
    LeaseMs,
    Listen,
    MineSpec,
    Mission,
    SkipUnreachable,
    Verbose,
    ZenohConfig,
    bus_settings,
    exit_with,
    setup_logging,
    single_command_main,
)
from qlacs_kernel.mine_io import load_mine
from sensor_sim.service import SensorSettings, run


def command(
    mission: Mission,
    mine: MineSpec = "2ee",
    seed: Annotated[int, typer.Option(help="Seed of the ground truth and the noise.")] = 1,
    skip_unreachable: SkipUnreachable = False,
    connect: Connect = None,
    listen: Listen = None,
    lease_ms: LeaseMs = DEFAULT_LEASE_MS,
    zenoh_config: ZenohConfig = None,
    verbose: Verbose = 1,
) -> None:
    """Serve roof-crack (rc) and toxic-gas (tg) readings for every room of the mine."""
    setup_logging(verbose, "sensors")

    def body() -> int:
        settings = SensorSettings(
            mission=mission, mine=load_mine(mine, skip_unreachable=skip_unreachable), seed=seed,
            bus=bus_settings(connect, listen, lease_ms, zenoh_config))
        return run(settings)

    exit_with(body)


def main() -> None:
    single_command_main(command)
