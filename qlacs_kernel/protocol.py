"""The wire protocol: typed, frozen, versioned messages and one strict msgpack codec.

Every message travels in one envelope::

    {"v": 1, "t": "<tag>", "from": "<sender id>", "seq": <int>, "ts": <unix seconds>, "b": {...}}

Decoding is strict: bytes that are not msgpack, an unknown version or tag, a body whose fields
are missing, extra or of the wrong type, an oversized payload, or a sender that does not match the
key it came on all raise `ProtocolError` with a `kind` the receiver counts and logs once. Only
``str`` keys and builtin scalars, lists and dicts go on the wire.
"""

from __future__ import annotations

import math
import time
import types
import typing
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar, Union

import msgpack

from qlacs_kernel.errors import ProtocolError

VERSION = 1
#: Largest payload accepted for most messages; plans, snapshots and reports may be larger.
MAX_PAYLOAD = 1 << 20
MAX_LARGE_PAYLOAD = 32 << 20

_REGISTRY: dict[str, type[Message]] = {}


class Message:
    """Base of all messages; subclasses register their tag with `@message("tag")`."""

    TAG: ClassVar[str] = ""
    LARGE: ClassVar[bool] = False


def message(tag: str, *, large: bool = False):
    """Class decorator: freeze, slot and register a message type under `tag`."""

    def wrap(cls):
        cls = dataclass(frozen=True, slots=True, kw_only=True)(cls)
        cls.TAG = tag
        cls.LARGE = large
        _REGISTRY[tag] = cls
        return cls

    return wrap


# ---------------------------------------------------------------------------------------------
# Messages

@message("robot.state")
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


@message("robot.commit")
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


@message("ack")
class Ack(Message):
    """Coordinator to robot: these of your results are stored; `final` once your shutdown is."""

    robot: str
    rooms: list[str]
    final: bool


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


# ---------------------------------------------------------------------------------------------
# Codec

@dataclass(slots=True)
class Encoder:
    """Stamps envelopes for one sender with a growing sequence number."""

    sender: str
    seq: int = field(default=0)

    def encode(self, msg: Message, ts: float | None = None) -> bytes:
        """One envelope, stamped `ts` (unix seconds; a sans-IO core passes its own wall time,
        None reads the clock)."""
        self.seq += 1
        env = {"v": VERSION, "t": msg.TAG, "from": self.sender, "seq": self.seq,
               "ts": time.time() if ts is None else ts, "b": _body(msg)}
        return msgpack.packb(env, use_bin_type=True)


@dataclass(frozen=True, slots=True)
class Envelope:
    sender: str
    seq: int
    ts: float
    msg: Message


def _body(msg: Message) -> dict[str, Any]:
    # Fields hold only builtin scalars, lists and dicts (`_checker` refuses anything else), so
    # a shallow copy is what msgpack needs: no recursive `asdict` deep copy per message.
    return {name: getattr(msg, name) for name in _shape(type(msg)).order}


def decode(payload: bytes | bytearray | memoryview, *,
           expect: tuple[type, ...] | type | None = None,
           sender: str | None = None) -> Envelope:
    """Decode and validate one envelope.

    Args:
        payload: the raw bytes.
        expect: the message type(s) allowed on this key; anything else is rejected.
        sender: the id the key says sent it (``robot/<id>/...``); the envelope and the body's
            ``robot`` field must match it.
    """
    raw = bytes(payload)
    env = _MEMO.get(raw) if _MEMO is not None else None
    if env is None:
        env = _unpack(raw)
        if _MEMO is not None:
            if len(_MEMO) >= _MEMO_LIMIT:
                _MEMO.clear()
            _MEMO[raw] = env
    if expect is not None and not isinstance(env.msg, expect):
        raise ProtocolError("type", f"{env.msg.TAG} is not expected here")
    if sender is not None:
        claimed = getattr(env.msg, "robot", env.sender)
        if env.sender != sender or claimed != sender:
            raise ProtocolError("sender", f"{env.sender!r} published under {sender!r}'s key")
    return env


#: Envelopes decoded before, by their bytes: on when many cores in one process receive the
#: same message (the simulator), off in a process of its own, where each arrives once.
_MEMO: dict[bytes, Envelope] | None = None
_MEMO_LIMIT = 50_000


def remember_decoded(on: bool) -> None:
    """Decode each distinct payload once per process from now on (or no longer). Messages
    are frozen, and no core changes what a message holds."""
    global _MEMO
    _MEMO = {} if on else None


def _unpack(raw: bytes) -> Envelope:
    if len(raw) > MAX_LARGE_PAYLOAD:
        raise ProtocolError("oversized", f"{len(raw)} bytes")
    try:
        env = msgpack.unpackb(raw, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise ProtocolError("malformed", f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(env, dict):
        raise ProtocolError("malformed", "envelope is not a map")
    if env.get("v") != VERSION:
        raise ProtocolError("version", f"unknown schema version {env.get('v')!r}")
    cls = _REGISTRY.get(env.get("t")) if isinstance(env.get("t"), str) else None
    if cls is None:
        raise ProtocolError("type", f"unknown message type {env.get('t')!r}")
    if not cls.LARGE and len(raw) > MAX_PAYLOAD:
        raise ProtocolError("oversized", f"{cls.TAG} of {len(raw)} bytes")
    if set(env) != {"v", "t", "from", "seq", "ts", "b"}:
        raise ProtocolError("shape", f"envelope fields {sorted(map(str, env))}")
    who, seq, ts, body = env["from"], env["seq"], env["ts"], env["b"]
    if (not isinstance(who, str) or not _is_int(seq) or not _is_num(ts)
            or not isinstance(body, dict)):
        raise ProtocolError("shape", "envelope field of the wrong type")
    return Envelope(sender=who, seq=int(seq), ts=float(ts), msg=_build(cls, body))


def _build(cls: type[Message], body: dict[str, Any]) -> Message:
    shape = _shape(cls)
    if not shape.names.issuperset(body):
        extra = set(body) - shape.names
        raise ProtocolError("shape", f"{cls.TAG}: unknown fields {sorted(map(str, extra))}")
    for name in shape.required:
        if name not in body:
            raise ProtocolError("shape", f"{cls.TAG}: missing field {name!r}")
    for name, value in body.items():
        if not shape.checks[name](value):
            raise ProtocolError("shape", f"{cls.TAG}.{name}: wrong type {type(value).__name__}")
    return cls(**body)


@dataclass(frozen=True, slots=True)
class _Shape:
    """What a message body must look like: its field names, the ones without a default, and a
    compiled type check per field (built once per message type, not once per message)."""

    order: tuple[str, ...]  # the fields in declaration order (the encoder's order)
    names: frozenset[str]
    required: tuple[str, ...]
    checks: dict[str, typing.Callable[[Any], bool]]


_SHAPES: dict[type, _Shape] = {}


def _shape(cls: type) -> _Shape:
    shape = _SHAPES.get(cls)
    if shape is None:
        hints = typing.get_type_hints(cls)
        fs = fields(cls)  # type: ignore[arg-type]
        shape = _Shape(
            order=tuple(f.name for f in fs),
            names=frozenset(f.name for f in fs),
            required=tuple(f.name for f in fs
                           if f.default is MISSING and f.default_factory is MISSING),
            checks={f.name: _checker(hints[f.name]) for f in fs})
        _SHAPES[cls] = shape
    return shape


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return _is_int(v) or isinstance(v, float)


def _is_str(v: Any) -> bool:
    return isinstance(v, str)


_SCALARS: dict[Any, typing.Callable[[Any], bool]] = {
    bool: lambda v: isinstance(v, bool),
    int: _is_int,
    float: _is_num,
    str: _is_str,
    bytes: lambda v: isinstance(v, bytes),
    type(None): lambda v: v is None,
}


def _checker(hint: Any) -> typing.Callable[[Any], bool]:
    """A function telling whether a decoded msgpack value matches a type hint (recursively).

    Compiled from the hint once, so that checking a message costs a few calls per field
    instead of a walk through `typing` introspection per value."""
    if hint is Any:
        return lambda v: True
    if hint in _SCALARS:
        return _SCALARS[hint]
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (Union, types.UnionType):
        alts = tuple(_checker(h) for h in args)
        return lambda v: any(c(v) for c in alts)
    if origin is list:
        item = _checker(args[0])
        if item is _is_str:
            return lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v)
        return lambda v: isinstance(v, list) and all(map(item, v))
    if origin is dict:
        key, item = _checker(args[0]), _checker(args[1])
        if key is _is_str:
            return lambda v: (isinstance(v, dict) and all(isinstance(k, str) for k in v)
                              and all(map(item, v.values())))
        return lambda v: (isinstance(v, dict) and all(map(key, v))
                          and all(map(item, v.values())))
    raise TypeError(f"no wire check for the type hint {hint!r}")


def finite_or_none(x: Any) -> float | None:
    """A reading as it may go on the wire: a finite float, or None (NaN and inf become None)."""
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None
