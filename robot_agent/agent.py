"""The robot process: its sans-IO core (`robot_agent.core`) in the Zenoh shell
(`qlacs_kernel.io.shell`). Everything the robot decides is in the core; this module opens the
session, supplies the clock and the process's own facts (pid, host, memory), and closes."""

from __future__ import annotations

import logging
import os
import socket
import time
from dataclasses import dataclass, replace
from pathlib import Path

from qlacs_kernel.comms import parse_comms
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.bus import BusSettings, StopFlag, close_or_exit, open_session
from qlacs_kernel.io.memory import one_malloc_arena, peak_rss_bytes
from qlacs_kernel.io.security import AccessWatch
from qlacs_kernel.io.shell import CapGate, Shell
from qlacs_kernel.io.signing import boot_nonce, process_auth
from qlacs_kernel.keys import check_id
from qlacs_kernel.simclock import CLOCKS
from robot_agent.core import EXIT_ABORTED, EXIT_FAILED, EXIT_NOT_IN_PLAN, EXIT_OK, RobotCore
from robot_agent.state import RobotSettings
from robot_agent.store import MemoryStore, RobotStore

log = logging.getLogger(__name__)

__all__ = ["AgentSettings", "run", "EXIT_OK", "EXIT_FAILED", "EXIT_NOT_IN_PLAN",
           "EXIT_ABORTED"]


@dataclass(frozen=True, slots=True)
class AgentSettings:
    """A robot process: its core's settings and how it joins the bus (whose lease is the one
    the core's freeze check measures against), and the file of its durable store (None: in
    memory, lost with the process)."""

    core: RobotSettings
    bus: BusSettings
    store: Path | None = None


def run(settings: AgentSettings) -> int:
    """Run one robot to the end of its mission; returns the process exit code."""
    c = replace(settings.core, lease_ms=settings.bus.lease_ms)
    check_id(c.robot, "robot id")
    if c.time_scale < 0:
        raise ConfigError(f"--time-scale {c.time_scale}: must be 0 or more")
    parse_comms(c.comms)  # a bad one: one line, exit 2
    if c.clock not in CLOCKS:
        raise ConfigError(f"--clock {c.clock!r}: use one of {', '.join(CLOCKS)}")
    store = RobotStore.open(settings.store) if settings.store else MemoryStore()
    stored = store.load()  # what it kept before a restart (nothing at a first start)
    stop = StopFlag().install()
    if settings.bus.mode == "client":
        one_malloc_arena()  # before Zenoh's threads start
    session = open_session(settings.bus)
    code = EXIT_FAILED
    try:
        gate = CapGate()
        core = RobotCore(c, wall0=time.time() - time.monotonic(),
                         pid=os.getpid(), host=socket.gethostname(), rss=peak_rss_bytes,
                         refused=lambda: {**AccessWatch.counts(), **gate.counts()},
                         auth=process_auth(c.mission, settings.bus.identity, boot_nonce()),
                         stored=stored)
        code = Shell(session, stop, store=store, logger=log, gate=gate).run(core)
    finally:
        store.close()
        close_or_exit(session, code)
    return code
