"""A robot's settings, the record of what it has done, and the phases of its mission (see
`robot_agent.core`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from qlacs_kernel import defaults
from qlacs_kernel import protocol as p
from qlacs_kernel.simclock import WALL

JOIN, MOVE, TRAVEL, DECIDE, READ, FINAL, DONE = (
    "join", "move", "travel", "decide", "read", "final", "done")


@dataclass(frozen=True, slots=True)
class RobotSettings:
    robot: str
    mission: str
    entrance: str | None = None
    time_scale: float = defaults.TIME_SCALE  # seconds per unit of edge cost
    sensor_timeout_s: float = defaults.SENSOR_TIMEOUT_S
    sensor_attempts: int = defaults.SENSOR_ATTEMPTS
    join_timeout_s: float = defaults.JOIN_TIMEOUT_S  # how long to wait for a plan
    ack_timeout_s: float = defaults.ACK_TIMEOUT_S  # how long to wait for the store at the end
    state_period_s: float = defaults.STATE_PERIOD_S
    clock: str = WALL  # wall: travel takes real time; sim: the mission's simulated clock
    lease_ms: int = defaults.LEASE_MS  # our Zenoh lease: what a freeze must exceed to matter
    comms: str = defaults.COMMS  # the radio model (`qlacs_kernel.comms`): see `contact`

    #: What a robot repeats unasked (its state, its results and relays the store has not
    #: acknowledged) it repeats this many times less often: its lease over the default one.
    #: The lease grows with the robots per core (`deploy.spec.fleet_lease_ms`), and so would
    #: their chatter: every robot hears every state (issue 16: 64 robots on two cores spent
    #: most of both hearing the others' periodic states). Worked out once, from `lease_ms`
    #: (asked at every step).
    repeat_scale: float = field(init=False, repr=False, compare=False)
    state_every_s: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        scale = defaults.load_scale(self.lease_ms)
        object.__setattr__(self, "repeat_scale", scale)
        object.__setattr__(self, "state_every_s", self.state_period_s * scale)

    def every(self, period_s: float) -> float:
        """A period of what the robot repeats unasked (`repeat_scale`), on this host."""
        return period_s * self.repeat_scale


@dataclass
class Run:
    """What this robot has done."""

    path: list[str] = field(default_factory=list)
    inspected: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)
    cost: float = 0.0
    step: int = 0
    status: str = "joining"
    unacked: dict[str, p.RoomInspected] = field(default_factory=dict)  # room -> our result
    final_acked: bool = False
    aborted: str | None = None
    recalled: bool = False
