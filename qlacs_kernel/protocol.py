"""The wire protocol: typed, frozen, versioned messages and one strict msgpack codec.

Every message travels in one envelope::

    {"v": 1, "t": "<tag>", "from": "<sender id>", "seq": <int>, "ts": <unix seconds>, "b": {...}}

Decoding is strict: bytes that are not msgpack, an unknown version or tag, a body whose fields
are missing, extra or of the wrong type, an oversized payload, or a sender that does not match the
key it came on all raise `ProtocolError` with a `kind` the receiver counts and logs once. Only
``str`` keys and builtin scalars, lists and dicts go on the wire.
"""

from __future__ import annotations

from dataclasses import field
from typing import Any

from qlacs_kernel.codec import (  # noqa: F401  (the codec's names, used as protocol.X)
    MAX_LARGE_PAYLOAD,
    MAX_PAYLOAD,
    OMIT_NONE,
    VERSION,
    Encoder,
    Envelope,
    Message,
    decode,
    expect_type,
    finite_or_none,
    message,
    remember_decoded,
)

# ---------------------------------------------------------------------------------------------
# Messages

@message("robot.state", droppable=True)  # each one whole: the newest is what counts
class RobotState(Message):
    """A robot's full state, published on every change and periodically (it only grows)."""

    robot: str
    pid: int
    entrance: str | None
    status: str  # joining | waiting | moving | deciding | shutdown
    epoch: int  # plan epoch it follows (0: none yet)
    room: str | None
    step: int  # visits of its route decided so far
    cost: float  # cost travelled since its start
    inspected: list[str]
    ignored: list[str]
    q: dict[str, dict[str, float]]
    host: str = ""
    #: Its own results as far as trust goes (`qlacs_kernel.trust`), so that whoever hears
    #: this state before the result itself (another subscription) does not count a room
    #: cleared that awaits re-inspection: room -> kind not trusted -> step; room -> step of
    #: its re-inspections.
    untrusted: dict[str, dict[str, int]] = field(default_factory=dict)
    rechecked: dict[str, int] = field(default_factory=dict)
    #: Under visibility: [travel, rooms] before it is back in contact at the latest, were it
    #: to lose contact now (`qlacs_kernel.overdue.next_contact`); None: left out.
    next_contact: list[float] | None = field(default=None, metadata=OMIT_NONE)
    #: On the simulated clock: when (seconds since the plan). A state can reach a robot
    #: before the tick of its time, and before the result it lists (each comes on its own
    #: subscription): whoever acts on it knows it is that time at least. None: left out.
    t: float | None = field(default=None, metadata=OMIT_NONE)


@message("robot.inspected")
class RoomInspected(Message):
    """A robot inspected a room: the verdict and the readings behind it."""

    robot: str
    room: str
    epoch: int
    step: int
    cost: float
    verdict: str  # safe | warning | unsafe | inconclusive
    reasons: list[str]
    readings: dict[str, float | None]
    q: float
    #: When, on the simulated clock (seconds since the plan); None on the wall clock.
    t: float | None = None
    #: Sensor kinds whose readings the robot does not trust: its sensor failed its checks
    #: here, or was suspect already (`qlacs_kernel.trust`).
    untrusted: list[str] = field(default_factory=list)
    #: A re-inspection: the room awaited one when the robot decided to inspect it.
    recheck: bool = False
    #: When the robot inspected the room, unix seconds on its clock (the mission's clock its
    #: core is given), so base can tell how late the result reached it: sent under
    #: ``--comms visibility`` only (left out of the message under full: `OMIT_NONE`).
    inspected_at: float | None = field(default=None, metadata=OMIT_NONE)


@message("robot.ignored")
class RoomIgnored(Message):
    """A robot reached a room someone else had inspected and went on."""

    robot: str
    room: str
    epoch: int
    step: int
    cost: float
    q: float
    #: When, on the simulated clock (seconds since the plan); None on the wall clock.
    t: float | None = None


@message("robot.shutdown")
class RobotShutdown(Message):
    """A robot reached the outside and shut down: its final account."""

    robot: str
    pid: int
    entrance: str
    exit: str | None
    path: list[str]
    inspected: list[str]
    ignored: list[str]
    cost: float
    q_values: dict[str, dict[str, float]]
    rss_bytes: int
    learning_bytes: int
    status: str = "shutdown"  # shutdown | recalled (declared dead, came back, work reassigned)
    rejected: dict[str, int] = field(default_factory=dict)  # bad messages it received, per kind
    #: When, on the simulated clock (seconds since the plan); None on the wall clock.
    t: float | None = None


@message("robot.relay-dropped")
class RelayDropped(Message):
    """A robot dropped one of its relay radios in `room`, where it stays for the mission
    (``--comms visibility:relays=K``, `robot_agent.relays`): the other robots count it among
    the fixed radios their own drops go by, the coordinator lists it in the report."""

    robot: str
    room: str
    left: int  # relays it still carries
    at: float  # unix seconds on the robot's clock
    #: When, on the simulated clock (seconds since the plan); None on the wall clock.
    t: float | None = None


@message("robot.claimed")
class RoomClaimed(Message):
    """A robot is about to inspect a room (sent before it reads the sensors). A room claimed by
    a robot that died before reporting it is not inspected: it goes back to the pool."""

    robot: str
    room: str
    epoch: int
    step: int
    cost: float
    #: When, on the simulated clock (seconds since the plan); None on the wall clock.
    t: float | None = None


@message("robot.commit", droppable=True)  # sent again until its round closes
class ReplanCommit(Message):
    """A robot learnt that robots died: it will stand at `room` (step `step` of its route in
    epoch `base_epoch`, at cost `cost`) and decide nothing until every live robot's commit for
    the same dead set is in. Then every survivor computes the same plan, epoch base + 1.
    `inspected` is every room it knows inspected; `detected` is when it learnt of each death
    (unix seconds). `room` is the outside for a robot standing there in reserve."""

    robot: str
    base_epoch: int
    dead: list[str]
    step: int
    room: str
    cost: float
    inspected: list[str]
    detected: dict[str, float]
    #: When, on the simulated clock (seconds since the plan); None on the wall clock.
    t: float | None = None
    #: What it knows of the sensors (`qlacs_kernel.trust`): robot -> suspect kind -> since
    #: which step, the rooms awaiting re-inspection and those re-inspected. The re-plan gives
    #: the rooms left and those awaiting re-inspection to robots no kind is suspect for.
    suspect: dict[str, dict[str, int]] = field(default_factory=dict)
    recheck: list[str] = field(default_factory=list)
    rechecked: list[str] = field(default_factory=list)
    #: Rooms awaiting re-inspection because two robots' results disagree -> those robots
    #: (`qlacs_kernel.trust.Dispute`): the re-plan gives them to a third (`third_robots`).
    disputed: dict[str, list[str]] = field(default_factory=dict)


@message("robot.relay")
class ResultRelay(Message):
    """Results of robot `of`, as it published them (encoded RoomInspected envelopes), sent on by
    `robot` because `of` died before the store acknowledged them: a survivor that heard a
    result keeps it until the store has it, so a robot's death loses no result."""

    robot: str
    of: str
    results: list[bytes]


@message("plan", large=True)
class Plan(Message):
    """Route assignment. `routes[robot]` is the door-by-door walk as [room, arrival cost] pairs,
    from the robot's start (cost 0) to the outside."""

    epoch: int
    planner: str
    seed: int
    mine: str
    outside: str
    rooms: list[str]
    routes: dict[str, list[list[Any]]]
    makespan: float
    lower_bound: float
    planning_time_s: float
    dead: list[str] = field(default_factory=list)  # robots left out since epoch 1
    by: str = "coordinator"  # who computed it: the coordinator, or a survivor (its robot id)
    made_at: float = 0.0  # unix seconds when it was computed
    #: The mine's doors [[a, b, cost], ...] (outside included) and exits, so that survivors
    #: can re-plan without the coordinator and without the mine file.
    edges: list[list[Any]] = field(default_factory=list)
    exits: list[str] = field(default_factory=list)
    #: When, on the simulated clock (seconds since the plan); None on the wall clock.
    t: float | None = None
    #: A survivors' re-plan: the round's commits as their senders published them, so that
    #: every receiver recomputes the plan rather than believe its server
    #: (`qlacs_kernel.round_plan.check_plan`).
    commits: list[bytes] = field(default_factory=list)
    #: The survivors' re-plan this one was made on, as it was served (empty on the
    #: coordinator's plan): a receiver that missed it checks it first.
    base: bytes = b""


@message("ack", droppable=True)  # says all it acknowledges; robots send again
class Ack(Message):
    """Coordinator to robot: these of your results are stored; `final` once your shutdown is."""

    robot: str
    rooms: list[str]
    final: bool
    #: Results of a robot counted dead that the coordinator refused for good (its side of a
    #: cut followed a plan that is not the mission's, `coordinator.claims`): not stored, and
    #: not to be sent again.
    refused: list[str] = field(default_factory=list)
    #: Rooms the coordinator holds disputed (two robots' results that cannot both be right,
    #: `qlacs_kernel.trust.Dispute`), not yet decided -> the disputants. Robots refuse a
    #: result a robot sends after they saw it die, so a frozen robot's late result reaches the
    #: coordinator only: this is how the robots learn to send a third robot.
    disputed: dict[str, list[str]] = field(default_factory=dict)


@message("sensor.reading")
class SensorReading(Message):
    """Reply to a sensor query: named values (None where the sensor gave nothing)."""

    room: str
    kind: str
    values: dict[str, float | None]
    #: The raw samples behind each value, and the sensor's reading of its built-in reference
    #: (its bump test); the robot checks both before it trusts a value.
    samples: dict[str, list[float | None]] = field(default_factory=dict)
    reference: dict[str, float | None] = field(default_factory=dict)


@message("control.abort")
class Abort(Message):
    """Coordinator to all: the mission cannot go on; every process stops."""

    reason: str


@message("fault")
class Fault(Message):
    """A fault to inject, sent on ``fault/<target>``: the target applies it to itself.
    `action` is drop | delay (a robot's outgoing messages), sensor (the sensors process) or
    clear; `params` holds the action's numbers and names (see `qlacs_kernel.fault_specs`)."""

    action: str
    target: str
    params: dict[str, Any]


@message("fault.notice")
class FaultNotice(Message):
    """Whoever injected a process fault says when (kill, pause, resume), so the report can give
    the detection latency."""

    action: str
    target: str
    at: float
    pid: int


@message("clock.wait")
class ClockWait(Message):
    """Robot -> clock, on the simulated clock (`qlacs_kernel.simclock`): where it stands.

    `seen` is the last tick it took in. `busy`: it is doing something that takes no simulated
    time (deciding, reading sensors, re-planning) and the clock must not move. Otherwise it
    waits: for simulated time `until` (travelling), or for nothing the clock brings (None: in
    reserve, or for another robot's decision). `step` counts the visits it has decided,
    `heard[r]` the visits of robot r it has heard of; `gone` are the robots whose liveliness
    it saw vanish; `inspected` counts its inspections (for faults fired after the N-th)."""

    robot: str
    seen: int
    busy: bool
    until: float | None
    step: int
    heard: dict[str, int]
    gone: list[str]
    inspected: int


@message("clock.tick")
class ClockTick(Message):
    """Clock -> all: simulated time is now `now` (seconds since the plan); tick number `seq`."""

    now: float
    seq: int


@message("snapshot", large=True)
class Snapshot(Message):
    """The mission as the coordinator sees it, in the report's field names."""

    mission: str
    phase: str  # joining | planning | running | finished | aborted
    state: dict[str, Any]


@message("report", large=True)
class Report(Message):
    """The final report (schema qlacs.report/1)."""

    report: dict[str, Any]


