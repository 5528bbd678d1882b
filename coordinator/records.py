"""What the coordinator keeps of each robot and of each result it stored (`Mission` holds
them; the report, the replay and the verdicts read them)."""

from __future__ import annotations

from dataclasses import dataclass, field

from qlacs_kernel import protocol as p

ACTIVE, DEAD, SHUTDOWN = "active", "dead", "shutdown"


@dataclass
class RobotView:
    id: str
    pid: int = 0
    entrance: str | None = None
    host: str = ""
    status: str = ACTIVE
    activity: str = "joining"
    room: str | None = None
    step: int = 0
    cost: float = 0.0
    inspected: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)
    q_values: dict[str, dict[str, float]] = field(default_factory=dict)
    final: p.RobotShutdown | None = None
    died_at: float | None = None  # when the coordinator learnt it died
    recalled: bool = False  # declared dead, came back, handed over what it held


@dataclass
class Inspection:
    robot: str
    verdict: str
    reasons: list[str]
    readings: dict[str, float | None]
    cost: float
    epoch: int
    at: float
    t: float | None = None  # on the simulated clock: when, in simulated seconds
    step: int = 0  # the visit of the robot's route
    untrusted: list[str] = field(default_factory=list)  # kinds the robot did not trust
    recheck: bool = False  # a re-inspection of a room whose result was not trusted
    inspected_at: float | None = None  # unix s, the robot's clock (visibility): how late
