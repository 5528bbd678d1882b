"""Per-sender caps on what a process takes in, so that one sender (a stolen robot) cannot
starve the others: a largest size for each kind of key, and a budget of messages and of bytes
per second for each sender. A pure state machine: the time is passed in.

A budget is per sender and kind of key (a robot's states, its events): a flood of one never
holds up the other, so a robot whose stolen credential floods its state key still gets its
results through. The sender is the one the key names (`robot/<id>/...`, `clock/wait/<id>`);
the coordinator's keys are the coordinator's, `clock/tick` the rendezvous', `fault/...` the
operator's (access control has already made sure only they publish there). A message over
its key's size, or beyond its sender's budget, is dropped before it is decoded, and counted
by reason and sender.

Budgets are token buckets that may go into debt: a message passes while its sender's bucket is
not empty and then takes its whole size out, so one large message (a plan) always passes and
holds up only what that sender sends next.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from qlacs_kernel import defaults
from qlacs_kernel.codec import MAX_LARGE_PAYLOAD, MAX_PAYLOAD

#: The keys (after qlacs/<mission>/) whose messages may be large: plans, snapshots, reports.
LARGE_KEYS = ("plan", "snapshot", "report")
#: The coordinator's keys (see qlacs_kernel.keys).
COORDINATOR_KEYS = ("plan", "ack", "control", "report", "snapshot")


def size_cap(key: str) -> int:
    """The largest message accepted on `key` (a full key, qlacs/<mission>/...): the codec's
    limit for its kind, now applied before decoding (and by Zenoh, `io.bus`)."""
    parts = key.split("/")[2:]
    large = parts[:1] if len(parts) == 1 else parts[2:] if parts[:1] == ["robot"] else []
    return MAX_LARGE_PAYLOAD if large and large[0] in LARGE_KEYS else MAX_PAYLOAD


def kind_of(key: str) -> str:
    """The kind of a full key, for budgets: a robot's `state`, `event` or `plan`, else the key
    without the mission (a robot's id only for its clock waits: one kind)."""
    parts = key.split("/")[2:]
    if parts[:1] == ["robot"]:
        return parts[2] if len(parts) == 3 and parts[2] in ("state", "event", "plan") else "other"
    return "clock/wait" if parts[:2] == ["clock", "wait"] else "/".join(parts[:1])


def sender_of(key: str) -> str:
    """Who may have put on `key` (a full key), as access control has it."""
    parts = key.split("/")[2:]
    if len(parts) >= 2 and parts[0] == "robot":
        return parts[1]
    if len(parts) >= 3 and parts[:2] == ["clock", "wait"]:
        return parts[2]
    if parts and parts[0] in COORDINATOR_KEYS:
        return "coordinator"
    if parts[:2] == ["clock", "tick"]:
        return "rendezvous"
    if parts and parts[0] == "fault":
        return "operator"
    return "unknown"


@dataclass(frozen=True, slots=True)
class Budget:
    """What one sender may send: messages and bytes per second, and the bursts above them."""

    messages_per_s: float = defaults.CAP_MESSAGES_PER_S
    messages_burst: float = defaults.CAP_MESSAGES_BURST
    bytes_per_s: float = defaults.CAP_BYTES_PER_S
    bytes_burst: float = defaults.CAP_BYTES_BURST


@dataclass(slots=True)
class _Bucket:
    messages: float
    bytes: float
    t: float


@dataclass(slots=True)
class Caps:
    """The caps of one receiving process: `admit` lets a message in or names why not."""

    budget: Budget = field(default_factory=Budget)
    _buckets: dict[tuple[str, str], _Bucket] = field(default_factory=dict)
    #: Messages dropped, by (reason, sender).
    dropped: dict[tuple[str, str], int] = field(default_factory=dict)

    def admit(self, key: str, size: int, now: float) -> str | None:
        """None if a message of `size` bytes on `key`, arriving at `now`, is let in (and
        counted against its sender's budget); else why not, the drop counted with its
        reason and sender."""
        sender = sender_of(key)
        if size > size_cap(key):
            return self._drop("oversized", sender)
        b = self.budget
        which = (sender, kind_of(key))
        bucket = self._buckets.get(which)
        if bucket is None:
            bucket = self._buckets[which] = _Bucket(b.messages_burst, b.bytes_burst, now)
        dt = max(0.0, now - bucket.t)
        bucket.t = max(bucket.t, now)
        bucket.messages = min(b.messages_burst, bucket.messages + dt * b.messages_per_s)
        bucket.bytes = min(b.bytes_burst, bucket.bytes + dt * b.bytes_per_s)
        if bucket.messages < 1.0:
            return self._drop("over message rate", sender)
        if bucket.bytes <= 0.0:
            return self._drop("over byte rate", sender)
        bucket.messages -= 1.0
        bucket.bytes -= size
        return None

    def _drop(self, reason: str, sender: str) -> str:
        self.dropped[(reason, sender)] = self.dropped.get((reason, sender), 0) + 1
        return reason

    def counts(self) -> dict[str, int]:
        """Drops per kind, as `rejected_messages` counts them ("capped oversized from R2")."""
        return {f"capped {reason} from {sender}": n
                for (reason, sender), n in sorted(self.dropped.items())}
