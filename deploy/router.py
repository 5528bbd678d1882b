"""The rendezvous: a Zenoh session in router mode (no separate daemon to install).

Peers connect to it first; gossip then meshes them directly, so the mission goes on even if the
rendezvous dies (see ZENOH.md). It is mission-agnostic: several missions may share one."""

from __future__ import annotations

import logging

from qlacs_kernel.io.bus import BusSettings, StopFlag, close_or_exit, open_session

log = logging.getLogger(__name__)
READY = "qlacs router ready on"


def run(settings: BusSettings) -> int:
    stop = StopFlag().install()
    session = open_session(settings)
    try:
        log.info("%s %s", READY, ", ".join(settings.listen))
        while not stop.wait(1.0):
            pass
        log.info("router stopping")
    finally:
        close_or_exit(session, 0)
    return 0
