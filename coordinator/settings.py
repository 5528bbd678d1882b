"""What a coordinator is asked to do (its settings), the exit codes it ends with, and where its
mission store lives: shared by the Zenoh shell (`coordinator.service`) and the core."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from coordinator.store import STORE_FILE
from qlacs_kernel import defaults, entry
from qlacs_kernel.mine import Mine

if TYPE_CHECKING:  # the core runs without Zenoh (in the simulator): only the shell needs it
    from qlacs_kernel.io.bus import BusSettings

#: A coordinator exits with its mission's entry code (`qlacs_kernel.entry.exit_code`: 0 clear,
#: 1 rooms not inspected, 3 aborted, 4 do not enter, 5 rooms inconclusive); 3 too if it is
#: stopped before it has a report.
EXIT_ABORTED = entry.EXIT_ABORTED


@dataclass(frozen=True, slots=True)
class CoordinatorSettings:
    mission: str
    bus: BusSettings
    mine: Mine
    robots: int
    planner: str = defaults.PLANNER
    seed: int = defaults.SEED
    report: Path | None = None
    join_timeout_s: float = defaults.JOIN_TIMEOUT_S
    mission_timeout_s: float = defaults.MISSION_TIMEOUT_S
    time_budget_s: float | None = None
    store: Path | None = None  # the SQLite mission store (default: next to the report)
    #: After a restart, how long robots get to show they live.
    recover_grace_s: float = defaults.RECOVER_GRACE_S
    clock: str = "wall"  # sim: events are stamped with the mission's simulated time
    #: The radio model (`qlacs_kernel.comms`) and the robots' seconds per unit of cost: under
    #: visibility a robot out of contact is dead only once overdue (`coordinator.contact`).
    comms: str = defaults.COMMS
    time_scale: float = defaults.TIME_SCALE
    lease_ms: int = defaults.LEASE_MS  # the mission's lease: how loaded its hosts are


def store_path(s: CoordinatorSettings) -> Path:
    """The mission store: --store, else beside the report, else qlacs-runs/MISSION/."""
    if s.store is not None:
        return s.store
    if s.report is not None:
        return s.report.parent / STORE_FILE
    return Path("qlacs-runs") / s.mission / STORE_FILE
