"""What a robot sends, as actions: envelopes stamped with its own time, and the injected faults
that drop or delay everything it sends for a while. Pure: the core passes `now`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.errors import ProtocolError


@dataclass
class Outbox:
    """Encodes and publishes for one robot; `actions` collects what leaves during one event."""

    sender: str
    wall0: float  # unix seconds at now = 0
    auth: Auth
    actions: list = field(default_factory=list)
    drop_until: float = 0.0
    delay_until: float = 0.0
    delay_by: float = 0.0
    delayed: list[tuple[float, str, bytes, bool]] = field(default_factory=list)  # (.., latest)

    def __post_init__(self) -> None:
        self.enc = self.auth.encoder(self.sender)

    def encode(self, msg: p.Message, now: float, key: str) -> bytes:
        """`msg` signed for `key`. Each send is encoded anew (a re-send too): receivers drop
        a sequence number they have heard as the network's duplicate."""
        return self.enc.encode(msg, ts=self.wall0 + now, key=key)

    def put(self, key: str, payload: bytes, now: float, latest: bool = False) -> None:
        """Publish, unless an injected fault drops or delays what we send."""
        if now < self.drop_until:
            return
        if now < self.delay_until:
            self.delayed.append((now + self.delay_by, key, payload, latest))
            return
        self.actions.append(fx.Put(key, payload, latest))

    def send(self, key: str, msg: p.Message, now: float) -> bytes:
        """Encode and publish `msg`; droppable if its type is (`fx.Put.latest`)."""
        payload = self.encode(msg, now, key)
        self.put(key, payload, now, msg.DROPPABLE)
        return payload

    def flush_due(self, now: float) -> None:
        """Send the delayed messages whose time has come."""
        if not self.delayed:  # (asked after every event; a delay fault is rare)
            return
        due = [x for x in self.delayed if x[0] <= now]
        if due:
            self.delayed = [x for x in self.delayed if x[0] > now]
            self.actions += [fx.Put(key, payload, latest) for _, key, payload, latest in due]

    def next_due(self) -> float | None:
        if not self.delayed:
            return None
        return min(x[0] for x in self.delayed)

    def fault(self, f: p.Fault, now: float) -> str:
        """An injected fault aimed at us; returns the log line saying what it does."""
        if f.action == "drop":
            span = _number(f.params.get("for"))
            self.drop_until = now + span
            return f"fault: dropping every outgoing message for {span:.1f} s"
        if f.action == "delay":
            span = _number(f.params.get("for"))
            self.delay_by = _number(f.params.get("by"))
            self.delay_until = now + span
            return (f"fault: delaying every outgoing message by {self.delay_by:.2f} s for "
                    f"{span:.1f} s")
        if f.action == "clear":
            self.drop_until = self.delay_until = 0.0
            return "fault: cleared"
        raise ProtocolError("shape", f"fault action {f.action!r} is not one a robot takes")

    def take(self) -> list:
        out, self.actions = self.actions, []
        return out


def _number(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
            value) or value < 0:
        raise ProtocolError("shape", f"fault parameter {value!r} is not a non-negative number")
    return float(value)
