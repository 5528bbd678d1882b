"""The coordinator process: its core (`coordinator.core`) in the Zenoh shell
(`qlacs_kernel.io.shell`). This module only opens and closes things: the session, the mission
store (and reads back a mission to recover from it), and supplies what the core may not read
itself: the clock's offset to unix time, the process id, its memory, Zenoh's refusals.
(`build_core` is re-exported from `coordinator.core`, which a simulator imports without
Zenoh.)"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from coordinator.core import build_core
from coordinator.replay import EVENTS_FILE, events, write_events
from coordinator.settings import (
    EXIT_ABORTED,
    CoordinatorSettings,
    store_path,
)
from coordinator.store import MissionStore
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io.bus import StopFlag, close_or_exit, open_session
from qlacs_kernel.io.files import write_json
from qlacs_kernel.io.memory import peak_rss_bytes
from qlacs_kernel.io.security import AccessWatch
from qlacs_kernel.io.shell import CapGate, Shell
from qlacs_kernel.io.signing import boot_nonce, process_auth

__all__ = ["CoordinatorSettings", "EXIT_ABORTED", "RunStore", "build_core", "run"]

log = logging.getLogger(__name__)


class RunStore(MissionStore):
    """The mission store, and the run directory's two files the core asks for at the end
    with ``Persist("write_report", (report, path))``: ``events.jsonl`` beside the store and
    the report at `path` (if any). They are written once the batch that asks has committed,
    so the files hold what the store holds (the "finished" event included)."""

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self._pending: list[tuple[dict, Path | None]] = []

    def write_report(self, report: dict[str, Any], path: Path | None) -> None:
        """Write the files after the batch this is called in (the shell's) has committed."""
        self._pending.append((report, path))

    @contextmanager
    def batch(self) -> Iterator[None]:
        self._pending = []
        with super().batch():
            yield
        pending, self._pending = self._pending, []
        for report, path in pending:
            write_events(events(self), self.path.parent / EVENTS_FILE)
            if path is not None:
                write_json(path, report)


def run(settings: CoordinatorSettings) -> int:
    if settings.robots < 1:
        raise ConfigError(f"--robots {settings.robots}: at least 1 robot is needed")
    stop = StopFlag().install()
    session = open_session(settings.bus)
    code = EXIT_ABORTED
    try:
        with RunStore.open(store_path(settings), settings.mission) as store:
            gate = CapGate()
            core = build_core(settings, store, wall0=time.time() - time.monotonic(),
                              pid=os.getpid(), rss=peak_rss_bytes,
                              refused=lambda: {**AccessWatch.counts(), **gate.counts()},
                              auth=process_auth(settings.mission, settings.bus.identity,
                                                boot_nonce()))
            code = Shell(session, stop, store=store, logger=log, gate=gate).run(core)
    finally:
        close_or_exit(session, code)
    return code
