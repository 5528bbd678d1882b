"""The Zenoh shell every process runs its sans-IO core in (`qlacs_kernel.effects`).

It turns what arrives on the bus (samples, liveliness changes, queries, replies), timers and
a stop signal into events, hands them to the core with the monotonic time, and carries out
the actions the core returns: puts, queries, replies, tokens, log lines, store writes. The core
decides everything; this module only moves bytes and time.

Everything arrives through one `Inbox` queue (see `qlacs_kernel.io.bus`): subscriptions and
liveliness watches through their Zenoh FIFO channels, the replies of each query from a small
thread that waits on it, so that the loop never blocks on the network except in a put.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import queue
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from qlacs_kernel import effects as fx
from qlacs_kernel.caps import Caps, sender_of
from qlacs_kernel.io.bus import Delivery, Inbox, StopFlag
from qlacs_kernel.io.lanes import reliable_put, reliable_reply

log = logging.getLogger(__name__)

#: The loop looks at the clock at least this often, so that a process stopped for longer shows
#: as a gap (`effects.Resumed`).
WATCH_S = 0.1
#: Gaps shorter than this are scheduling noise, not worth an event.
GAP_FLOOR_S = 0.2
#: At the end, how long the puts still queued may take to leave.
SENDER_DRAIN_S = 2.0


def newest_only(batch: list) -> list:
    """`batch` without the samples of a `latest` subscription that a later one in the batch on
    the same key supersedes (`effects.Subscribe`); the rest as it came, in order."""
    latest = {i for i, d in enumerate(batch) if isinstance(d, Delivery) and d.channel == "latest"}
    newest = {batch[i].key: i for i in sorted(latest)}
    if len(newest) == len(latest):
        return batch
    keep = set(newest.values())
    return [d for i, d in enumerate(batch) if i not in latest or i in keep]


class Shell:
    """Runs one core over one Zenoh session until the core exits or the stop is asked.

    Args:
        store: what `Persist` actions write to (an object with the named methods and a
            `batch()` context manager, e.g. `coordinator.store.MissionStore`).
        logger: where `Log` actions go (the role's own logger).
        now: the clock (monotonic seconds); tests may pass their own.
        gate: the per-sender caps on what the subscriptions take in (`CapGate`; the
            process's core counts its drops among its rejected messages).
    """

    def __init__(self, session: zenoh.Session, stop: StopFlag, *, store: Any = None,
                 logger: logging.Logger = log, now: Callable[[], float] = time.monotonic,
                 gate: CapGate | None = None, complete: bool = False) -> None:
        self.session = session
        self.complete = complete  # declare the core's offers complete (`Inbox.serve`)
        self.stop = stop
        self.inbox = Inbox(session, stop, gate)
        self.store = store
        self.log = logger
        self.now = now
        self._fixed: dict[str, bytes | None] = {}
        self._tokens: dict[str, Any] = {}
        self._asked: dict[int, zenoh.Query] = {}
        self._qids = itertools.count(1)
        self._interrupted = False
        self._code: int | None = None
        self._sender = _Sender(session)

    # -- the loop ------------------------------------------------------------------------

    def run(self, core: fx.Core) -> int:
        """Start the core and feed it until it exits; returns its exit code.

        The loop looks in at least every WATCH_S. Time that passed beyond its waits and its own
        work (the process was stopped or starved) reaches the core as `Resumed`: whether that
        was a freeze is the core's decision. Puts leave from a sender thread, so a put held up
        by a link that stopped moving holds up the puts behind it, never the loop."""
        try:
            self.execute(core.start(self.now()))
            last, computing = self.now(), 0.0
            while self._code is None:
                wake = core.wake_at
                wait = WATCH_S if wake is None else min(WATCH_S, max(0.0, wake - self.now()))
                first = self.inbox.get(timeout=wait)
                now = self.now()
                gap = now - last - wait - computing
                last, computing = now, 0.0
                batch = newest_only([first, *self.inbox.drain()])
                events = [e for e in map(self._event, batch) if e]
                if gap > GAP_FLOOR_S:
                    events.insert(0, fx.Resumed(round(gap, 6)))
                if self.stop.is_set() and not self._interrupted:
                    self._interrupted = True
                    events.append(fx.Interrupt())
                if not events:
                    if wake is None or now < wake:
                        continue  # nothing happened and nothing is due
                    events = [fx.Wake()]
                actions: list = []
                debug = self.log.isEnabledFor(logging.DEBUG)  # -vv: every event and put
                for event in events:
                    if debug:
                        self.log.debug("event %s", _show(event))
                    actions += core.handle(event, self.now())
                    if any(isinstance(a, fx.Exit) for a in actions):
                        break
                self.execute(actions)
                computing = self.now() - now
        finally:
            self.close()
        return self._code if self._code is not None else 1

    def execute(self, actions: list) -> None:
        """Carry out actions: every `Persist` first, in one store transaction, then the rest
        in order."""
        writes = [a for a in actions if isinstance(a, fx.Persist)]
        if writes:
            with self.store.batch():
                for w in writes:
                    getattr(self.store, w.op)(*w.args)
        for a in actions:
            if not isinstance(a, fx.Persist):
                self._do(a)

    def _do(self, a: Any) -> None:
        if isinstance(a, fx.Put):
            self.log.debug("put %s (%d bytes)", a.key, len(a.payload))
            self._sender.put(a.key, a.payload, a.latest)
        elif isinstance(a, fx.Log):
            self.log.log(a.level, "%s", a.text)
        elif isinstance(a, fx.Query):
            self._query(a)
        elif isinstance(a, fx.Serve):
            self._fixed[a.key] = a.payload
        elif isinstance(a, fx.Answer):
            query = self._asked.pop(a.qid, None)
            if query is not None:
                with query:
                    reliable_reply(query, a.key, a.payload)
        elif isinstance(a, fx.Decline):
            query = self._asked.pop(a.qid, None)
            if query is not None:
                if a.error is None:
                    query.drop()  # the querier's get ends with no reply
                else:
                    with query:
                        query.reply_err(a.error)
        elif isinstance(a, fx.Subscribe):
            self.inbox.subscribe(a.key, "latest" if a.latest else "sub")
        elif isinstance(a, fx.Watch):
            self.inbox.watch_liveliness(a.key, "live")
        elif isinstance(a, fx.Offer):
            if a.fixed:
                self.inbox.serve(a.key, "fixed", answer=lambda k=a.key: self._fixed.get(k))
            else:
                self.inbox.serve(a.key, "ask", complete=self.complete)
        elif isinstance(a, fx.Declare):
            if a.key not in self._tokens:
                self._tokens[a.key] = self.session.liveliness().declare_token(a.key)
        elif isinstance(a, fx.Undeclare):
            token = self._tokens.pop(a.key, None)
            if token is not None:
                token.undeclare()
        elif isinstance(a, fx.Exit):
            self._code = a.code
        elif isinstance(a, fx.Crash):
            self.log.warning("fault injected: killing this process (SIGKILL)")
            logging.shutdown()
            os.kill(os.getpid(), signal.SIGKILL)
        else:
            raise TypeError(f"not an action: {a!r}")

    def _event(self, d: Delivery | Any) -> Any:
        if d is None or isinstance(d, (fx.Reply, fx.QueryDone)):
            return d
        if d.channel in ("sub", "latest"):  # a DELETE means nothing in our protocol
            return fx.Received(d.key, d.payload) if d.put else None
        if d.channel == "live":
            return fx.Liveliness(d.key, d.put)
        if d.channel == "ask":
            qid = next(self._qids)
            self._asked[qid] = d.query
            return fx.Asked(qid, d.key, _params(d.query))
        return None

    def _query(self, q: fx.Query) -> None:
        """Ask, and let a thread hand the replies (then the end) to the inbox."""
        if q.liveliness:
            replies = self.session.liveliness().get(q.key, timeout=q.timeout_s)
        else:
            selector = q.key + ("?" + ";".join(f"{k}={v}" for k, v in q.params)
                                if q.params else "")
            replies = self.session.get(selector, timeout=q.timeout_s)
        push = self.inbox.push

        def run() -> None:
            try:
                for reply in replies:
                    if reply.ok is None:
                        push(fx.Reply(q.tag, "", None))
                    else:
                        push(fx.Reply(q.tag, str(reply.ok.key_expr),
                                      reply.ok.payload.to_bytes()))
            except Exception as exc:  # the session closed under us
                log.debug("query %s: %s", q.key, exc)
            push(fx.QueryDone(q.tag))

        threading.Thread(target=run, name=f"query {q.key}", daemon=True).start()

    def close(self) -> None:
        """End what is open: queries waiting for an answer, subscriptions, tokens."""
        for query in self._asked.values():
            with contextlib.suppress(Exception):
                query.drop()
        self._asked.clear()
        self._sender.close(SENDER_DRAIN_S)  # what the core said last goes out first
        self.inbox.close()
        for token in self._tokens.values():
            with contextlib.suppress(Exception):
                token.undeclare()
        self._tokens.clear()


class CapGate:
    """The per-sender caps (`qlacs_kernel.caps`) where samples arrive: the inbox's threads
    ask it, on the monotonic clock, before a sample is copied or decoded."""

    def __init__(self, caps: Caps | None = None,
                 now: Callable[[], float] = time.monotonic) -> None:
        self._caps = caps or Caps()
        self._now = now
        self._lock = threading.Lock()

    def __call__(self, key: str, size: int) -> bool:
        with self._lock:
            why = self._caps.admit(key, size, self._now())
            first = why is not None and self._caps.dropped[(why, sender_of(key))] == 1
        if first:
            log.warning("dropped a %d-byte message on %s: %s (further drops of this kind from "
                        "this sender are counted, not logged)", size, key, why)
        return why is None

    def counts(self) -> dict[str, int]:
        """Drops per reason and sender (for `rejected_messages`)."""
        with self._lock:
            return self._caps.counts()


class _Sender:
    """Puts in the order given, from one thread. With congestion control BLOCK a put towards
    a host whose cable was cut waits until Zenoh closes that link (up to a lease): measured
    across network namespaces, such waits in the loop held a survivor's re-plan round, and
    counted as a freeze of its own, for seconds."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._queue: queue.SimpleQueue[tuple[str, bytes, bool] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="sender", daemon=True)
        self._thread.start()

    def put(self, key: str, payload: bytes, latest: bool = False) -> None:
        self._queue.put((key, payload, latest))

    def _run(self) -> None:
        while (item := self._queue.get()) is not None:
            try:
                reliable_put(self._session, *item)
            except Exception as exc:  # the session is closing
                log.debug("put %s: %s", item[0], exc)

    def close(self, timeout_s: float) -> None:
        self._queue.put(None)
        self._thread.join(timeout_s)


def _params(query: Any) -> dict[str, str]:
    try:
        return {str(k): str(v) for k, v in dict(query.parameters).items()}
    except Exception:  # parameters that do not parse are no parameters
        return {}


def _show(event: Any) -> str:
    """An event for the debug log: its type and key, not its payload."""
    key = getattr(event, "key", None)
    size = len(getattr(event, "payload", None) or b"")
    return f"{type(event).__name__}" + (f" {key}" if key else "") + (
        f" ({size} bytes)" if size else "")
