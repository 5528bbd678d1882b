"""The sensors process: the sensors' core (`sensor_sim.core`) run over Zenoh by the shell
(`qlacs_kernel.io.shell`), which answers ``qlacs/<m>/sensor/<room>/<kind>`` with what the core
replies and hands it the fault commands of ``qlacs/<m>/fault/sensors``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

from qlacs_kernel.io.bus import BusSettings, StopFlag, close_or_exit, open_session
from qlacs_kernel.io.security import AccessWatch
from qlacs_kernel.io.shell import CapGate, Shell
from qlacs_kernel.io.signing import boot_nonce, process_auth
from qlacs_kernel.mine import Mine
from qlacs_kernel.sensor_faults import SensorFault
from sensor_sim.core import FAULT_TARGET, SensorsCore, reading
from sensor_sim.corruption import check_rooms

__all__ = ["FAULT_TARGET", "SensorSettings", "core", "reading", "run"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class SensorSettings:
    mission: str
    bus: BusSettings
    mine: Mine
    seed: int = 1
    ident: str = "main"
    faults: tuple[SensorFault, ...] = ()
    #: sim: faults that change with time (a drift) follow the simulated time each robot
    #: sends with its query (`?t=`), so that the same seed reads the same on any machine.
    clock: str = "wall"
    #: Stand for this robot's instruments alone (`qlacs run --comms visibility`: one sensors
    #: process beside each robot, a client of it): its token is ``alive/sensors/<robot>`` and
    #: its queryable complete, so the robot's queries go to it, the nearest, and no other.
    robot: str | None = None

    def __post_init__(self) -> None:
        check_rooms(self.faults, self.mine.rooms)
        if self.robot is not None:
            object.__setattr__(self, "ident", self.robot)


def core(settings: SensorSettings, gate: CapGate | None = None) -> SensorsCore:
    """The core of these settings, stamping envelopes with wall time (monotonic `now` on);
    it counts what `gate` drops among its rejected messages."""
    caps = gate.counts if gate is not None else dict
    return SensorsCore(settings.mission, settings.mine, seed=settings.seed,
                       ident=settings.ident, faults=settings.faults,
                       sim_clock=settings.clock == "sim",
                       wall_offset=time.time() - time.monotonic(),
                       refused=lambda: {**AccessWatch.counts(), **caps()},
                       auth=process_auth(settings.mission, settings.bus.identity, boot_nonce()))


def run(settings: SensorSettings) -> int:
    stop = StopFlag().install()
    session = open_session(settings.bus)
    code = 1
    try:
        gate = CapGate()
        code = Shell(session, stop, logger=log, gate=gate,
                     complete=settings.robot is not None).run(core(settings, gate))
    finally:
        close_or_exit(session, code)
    return code
