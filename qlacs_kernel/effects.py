"""The vocabulary of the sans-IO cores: what happens to a process (events) and what it asks
the world to do (actions).

A core (the robot's, the coordinator's, the sensors') is a state machine with three methods:

- ``start(now) -> list[Action]``: what to declare and send first;
- ``handle(event, now) -> list[Action]``: take one event at time ``now``;
- ``wake_at`` (attribute): the time at which it wants a `Wake` event, or None.

``now`` is seconds on a clock that only moves forward: the shell's monotonic clock over Zenoh
(`qlacs_kernel.io.shell`), the virtual clock inside the simulator (`deploy.sim`). A core never
reads a clock, opens a socket or a file, starts a thread or a process: the same core runs
under both, and a test can feed it events by hand.

Actions are carried out in the order given, once the event that produced them is handled.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, field
from typing import Protocol

# -- events --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Received:
    """A sample put on a key matching one of the core's `Subscribe`s."""

    key: str
    payload: bytes


@dataclass(frozen=True, slots=True)
class Liveliness:
    """A token matching one of the core's `Watch`es appeared (alive) or vanished."""

    key: str
    alive: bool


@dataclass(frozen=True, slots=True)
class Reply:
    """One reply to the core's `Query` `tag`, from `key`; payload None for an error reply."""

    tag: str
    key: str
    payload: bytes | None


@dataclass(frozen=True, slots=True)
class QueryDone:
    """Every reply to `Query` `tag` is in: the query ended or its timeout passed."""

    tag: str


@dataclass(frozen=True, slots=True)
class Asked:
    """A query on a key the core `Offer`s (without a fixed answer): it must end it with
    `Answer` or `Decline`, now or later. `qid` names the query for that."""

    qid: int
    key: str
    params: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class Wake:
    """The time the core asked for (`wake_at`) has come, or the shell just looked in."""


@dataclass(frozen=True, slots=True)
class Resumed:
    """The process did not run for `gap_s` seconds beyond any wait it asked for (stopped,
    starved, frozen): the shell measures it around its own sleeps, the simulator sends it when
    it thaws a frozen node. What follows from it is the core's to decide."""

    gap_s: float


@dataclass(frozen=True, slots=True)
class Interrupt:
    """The process was asked to stop (SIGTERM, SIGINT, the simulator ending a run)."""


Event = Received | Liveliness | Reply | QueryDone | Asked | Wake | Resumed | Interrupt

# -- actions -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Subscribe:
    """Deliver every sample put on keys matching `key` (a key expression) as `Received`.

    latest: each sample supersedes the ones put before it on the same key (a robot's full
    state, which only grows): of the samples of one key waiting to be read, only the newest
    is delivered. A process that falls behind then reads one state per robot, not every one
    it was sent (issue 16: 64 robots on two cores each fell further behind reading the
    others' states until their sensors' replies came too late)."""

    key: str
    latest: bool = False


@dataclass(frozen=True, slots=True)
class Watch:
    """Deliver liveliness changes of tokens matching `key`, those already there included."""

    key: str


@dataclass(frozen=True, slots=True)
class Offer:
    """Declare a queryable on `key`. With `fixed` set, queries are answered by the shell itself
    with the payload of the last `Serve` for that key (so a busy core still answers); without,
    each query reaches the core as `Asked`."""

    key: str
    fixed: bool = False


@dataclass(frozen=True, slots=True)
class Serve:
    """From now on answer queries on the fixed `Offer` `key` with `payload` (None: no answer)."""

    key: str
    payload: bytes | None


@dataclass(frozen=True, slots=True)
class Declare:
    """Declare a liveliness token."""

    key: str


@dataclass(frozen=True, slots=True)
class Undeclare:
    key: str


@dataclass(frozen=True, slots=True)
class Put:
    """Publish, reliably (congestion control BLOCK: results and plans must not be dropped).
    `latest`: a message that is superseded or sent again until it is answered
    (`Message.DROPPABLE`), which a link too slow to take it may drop (Zenoh's DROP) rather
    than hold up everything behind it (`qlacs_kernel.io.lanes`)."""

    key: str
    payload: bytes
    latest: bool = False


@dataclass(frozen=True, slots=True)
class Query:
    """Ask `key` (with selector `params`), or with `liveliness` the tokens matching it; each
    reply comes back as `Reply(tag)`, then `QueryDone(tag)` after at most `timeout_s`."""

    tag: str
    key: str
    timeout_s: float
    params: tuple[tuple[str, str], ...] = ()
    liveliness: bool = False


@dataclass(frozen=True, slots=True)
class Answer:
    """Reply to an `Asked` query and end it."""

    qid: int
    key: str
    payload: bytes


@dataclass(frozen=True, slots=True)
class Decline:
    """End an `Asked` query: with `error`, an error reply saying why; without, no reply."""

    qid: int
    error: str | None = None


@dataclass(frozen=True, slots=True)
class Persist:
    """Write to the process's durable store (the coordinator's mission store): call its method
    `op` with `args`. The shell applies every Persist of a batch of events in one transaction
    before it carries out any other action of that batch, so that what a core acknowledges
    after a Persist is committed when the acknowledgement leaves."""

    op: str
    args: tuple = ()


@dataclass(frozen=True, slots=True)
class Log:
    """A line for the process's log (the simulator keeps the warnings in its event log)."""

    level: int
    text: str


@dataclass(frozen=True, slots=True)
class Exit:
    """The process is done: withdraw its tokens, close, and exit with `code`."""

    code: int


@dataclass(frozen=True, slots=True)
class Crash:
    """Die at once, as SIGKILL would: no token withdrawn, nothing flushed (a fault asked for
    it). The shell kills its own process; the simulator crashes the node."""


Action = (Subscribe | Watch | Offer | Serve | Declare | Undeclare | Put | Query | Answer
          | Decline | Persist | Log | Exit | Crash)


class Core(Protocol):
    wake_at: float | None

    def start(self, now: float) -> list: ...

    def handle(self, event: Event, now: float) -> list: ...


def info(text: str) -> Log:
    return Log(logging.INFO, text)


def warning(text: str) -> Log:
    return Log(logging.WARNING, text)


def error(text: str) -> Log:
    return Log(logging.ERROR, text)


@functools.lru_cache(maxsize=1 << 14)
def key_matches(expr: str, key: str) -> bool:
    """Whether key expression `expr` (chunks, ``*`` one chunk, ``**`` any number) matches
    `key`, as Zenoh matches a subscription against a put (the simulator routes with it).
    Cached: a process meets the same few expressions and keys again and again."""
    return _match(expr.split("/"), key.split("/"))


def _match(e: list[str], k: list[str]) -> bool:
    if not e:
        return not k
    if e[0] == "**":
        return any(_match(e[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    return (e[0] == "*" or e[0] == k[0]) and _match(e[1:], k[1:])
