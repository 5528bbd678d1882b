"""The robot process: its sans-IO core (`robot_agent.core`) in the Zenoh shell
(`qlacs_kernel.io.shell`). Everything the robot decides is in the core; this module opens the
session, supplies the clock and the process's own facts (pid, host, memory), and closes."""

from __future__ import annotations

import logging
import os
import resource
import socket
import time
from dataclasses import dataclass

from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.bus import BusSettings, StopFlag, close_or_exit, open_session
from qlacs_kernel.io.security import AccessWatch
from qlacs_kernel.io.shell import Shell
from qlacs_kernel.keys import check_id
from qlacs_kernel.simclock import CLOCKS, WALL
from robot_agent.core import EXIT_ABORTED, EXIT_FAILED, EXIT_NOT_IN_PLAN, EXIT_OK, RobotCore
from robot_agent.state import RobotSettings

log = logging.getLogger(__name__)

__all__ = ["AgentSettings", "run", "EXIT_OK", "EXIT_FAILED", "EXIT_NOT_IN_PLAN",
           "EXIT_ABORTED"]


@dataclass(frozen=True, slots=True)
class AgentSettings:
    robot: str
    mission: str
    bus: BusSettings
    entrance: str | None = None
    time_scale: float = defaults.TIME_SCALE  # seconds per unit of edge cost
    sensor_timeout_s: float = defaults.SENSOR_TIMEOUT_S
    sensor_attempts: int = defaults.SENSOR_ATTEMPTS
    join_timeout_s: float = defaults.JOIN_TIMEOUT_S
    ack_timeout_s: float = defaults.ACK_TIMEOUT_S
    state_period_s: float = defaults.STATE_PERIOD_S
    clock: str = WALL

    def core(self) -> RobotSettings:
        return RobotSettings(
            robot=self.robot, mission=self.mission, entrance=self.entrance,
            time_scale=self.time_scale, sensor_timeout_s=self.sensor_timeout_s,
            sensor_attempts=self.sensor_attempts, join_timeout_s=self.join_timeout_s,
            ack_timeout_s=self.ack_timeout_s, state_period_s=self.state_period_s,
            clock=self.clock, lease_ms=self.bus.lease_ms)


def _rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def run(settings: AgentSettings) -> int:
    """Run one robot to the end of its mission; returns the process exit code."""
    check_id(settings.robot, "robot id")
    if settings.time_scale < 0:
        raise ConfigError(f"--time-scale {settings.time_scale}: must be 0 or more")
    if settings.clock not in CLOCKS:
        raise ConfigError(f"--clock {settings.clock!r}: use one of {', '.join(CLOCKS)}")
    stop = StopFlag().install()
    session = open_session(settings.bus)
    code = EXIT_FAILED
    try:
        core = RobotCore(settings.core(), wall0=time.time() - time.monotonic(),
                         pid=os.getpid(), host=socket.gethostname(), rss=_rss_bytes,
                         refused=AccessWatch.counts)
        code = Shell(session, stop, logger=log).run(core)
    finally:
        close_or_exit(session, code)
    return code
