"""Bus settings and the plumbing every process shares: open a Zenoh session, receive through one
queue, count rejected messages, close without hanging.

Topology (see ../shared/ZENOH.md): every process is a Zenoh peer with multicast scouting off,
listening on an explicit address and connecting to a rendezvous; gossip then meshes the peers
directly, so data does not depend on the rendezvous staying up. Each process announces its own
lease, which is what bounds failure detection of a frozen process or a cut link.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import re
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from qlacs_kernel import defaults
from qlacs_kernel.errors import ConfigError
from qlacs_kernel.io import lanes
from qlacs_kernel.io.security import ACL_LOG_TARGET, AccessWatch, Identity
from qlacs_kernel.protocol import MAX_LARGE_PAYLOAD, MAX_PAYLOAD

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:0"
SECURE_LISTEN = "tls/127.0.0.1:0"
DEFAULT_LEASE_MS = defaults.LEASE_MS


@dataclass(frozen=True, slots=True)
class BusSettings:
    """How a process joins the bus: the one connection surface of every executable."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = (DEFAULT_LISTEN,)
    mode: str = "peer"
    lease_ms: int = DEFAULT_LEASE_MS
    config_file: str | None = None
    #: `--secure`: mutual TLS and access control as this process name.
    identity: Identity | None = None

    def zenoh_config(self) -> zenoh.Config:
        """The Zenoh configuration; raises ConfigError naming the setting Zenoh refused."""
        if self.mode not in ("peer", "router", "client"):
            raise ConfigError(f"mode {self.mode!r}: use peer, router or client")
        if not defaults.LEASE_MIN_MS <= self.lease_ms <= defaults.LEASE_MAX_MS:
            raise ConfigError(f"--lease-ms {self.lease_ms}: use {defaults.LEASE_MIN_MS} to "
                              f"{defaults.LEASE_MAX_MS} milliseconds")
        try:
            conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        except Exception as exc:
            raise ConfigError(f"zenoh config {self.config_file}: {exc}") from None
        settings: list[tuple[str, Any]] = [
            ("mode", self.mode),
            ("scouting/multicast/enabled", False),
            ("transport/link/tx/lease", self.lease_ms),
            # Room for bursts, at every priority (the puts that must wait, `lanes`, and Zenoh's
            # own declarations too): the default 2 batches filled up when dozens of robots
            # broadcast at once, and a router forwarding BLOCK messages then stopped reading its
            # other links until their leases ran out.
            ("transport/link/tx/queue/size", dict.fromkeys(_PRIORITIES, TX_QUEUE_BATCHES)),
            # No shared memory: our messages are small, and with it each robot mapped the
            # pools of the others (bench fleet: 280-340 MB resident per robot, 60 MB without).
            ("transport/shared_memory/enabled", False),
            # A peer may not make us take in more than this at once (Zenoh's default is
            # 1 GiB); our own largest message, a plan, is refused beyond MAX_LARGE_PAYLOAD.
            ("transport/link/rx/max_message_size", MAX_MESSAGE_BYTES),
            # A put with congestion control BLOCK towards a link that stopped moving (a cut
            # cable: no reset, the queue fills) waits this long before Zenoh closes the link.
            # The default 5 s held every survivor's re-plan commit 10 s after a robot's host
            # was cut; a link silent for a lease is dead anyway. (A quarter of a lease at the
            # rendezvous closed the coordinator's link, the slowest reader, 20 s into a
            # 128-robot mission: issue 16, docs/BENCHMARKS.md.)
            (BLOCK_WAIT, self.lease_ms * 1000),
            # Zenoh drops a put on a key of small messages beyond twice what the decoder takes
            # before Python sees it. It does not say so (no log, no counter Python can read),
            # so below that the shell's caps (`shell.CapGate`) drop, and count, what is too large.
            ("low_pass_filter", [{"id": "small-keys", "flows": ["ingress"], "messages": ["put"],
                                  "key_exprs": SMALL_KEYS, "size_limit": 2 * MAX_PAYLOAD}]),
        ]
        if self.config_file and _given(conf, BLOCK_WAIT):
            # The file's wins (under --comms visibility a router forwarding to a link the
            # radio just cut must not stall every other link it serves: `deploy.radio_run`).
            settings = [(k, v) for k, v in settings if k != BLOCK_WAIT]
        if self.connect:
            settings.append(("connect/endpoints", list(self.connect)))
        elif self.mode == "router":
            # A router that connects to no one has no one to wait for: Zenoh's scouting delay
            # (500 ms) would only hold up its open, and every mission's start with it.
            settings.append(("scouting/delay", 0))
        if self.listen:
            settings.append(("listen/endpoints", list(self.listen)))
        if self.identity is not None:
            plain = [e for e in (*self.listen, *self.connect) if not e.startswith("tls/")]
            if plain:
                raise ConfigError(f"--secure takes tls/ endpoints only, not {plain[0]} (the "
                                  "secure profile refuses every other link)")
            settings += self.identity.settings()
        for key, value in settings:
            try:
                conf.insert_json5(key, json.dumps(value))
            except Exception as exc:
                raise ConfigError(f"zenoh setting {key}={value!r} refused: "
                                  f"{zenoh_message(exc)}") from None
        return conf


#: How long a put with congestion control BLOCK waits for a stuck link before Zenoh closes it.
BLOCK_WAIT = "transport/link/tx/queue/congestion_control/block/wait_before_close"


def _given(conf: zenoh.Config, key: str) -> bool:
    """Whether `conf` (read from a file) sets `key` to other than Zenoh's default."""
    return conf.get_json(key) != zenoh.Config().get_json(key)


#: The largest message Zenoh takes in from a link: twice what the decoder accepts.
MAX_MESSAGE_BYTES = 2 * MAX_LARGE_PAYLOAD
#: The keys whose messages are never large (`qlacs_kernel.caps.size_cap`).
SMALL_KEYS = ["qlacs/*/robot/*/state", "qlacs/*/robot/*/event", "qlacs/*/clock/**",
              "qlacs/*/ack/*", "qlacs/*/control", "qlacs/*/fault/**"]
#: Batches (of up to 64 KB) a link may queue per priority; Zenoh allows 1 to 16.
TX_QUEUE_BATCHES = 16
_PRIORITIES = ("control", "real_time", "interactive_high", "interactive_low", "data_high",
               "data", "data_low", "background")


def zenoh_message(exc: BaseException) -> str:
    """Zenoh's error text without the Rust source locations it carries."""
    return re.sub(r" at /\S+?\.rs:\d+\.?", "", str(exc)).strip()


def open_session(settings: BusSettings) -> zenoh.Session:
    """Open a session, turning Zenoh's refusal (a bad endpoint, a port in use) into ConfigError."""
    conf = settings.zenoh_config()
    try:
        return zenoh.open(conf)
    except Exception as exc:
        where = ", ".join(settings.listen) or "(no listen endpoint)"
        raise ConfigError(f"cannot open the Zenoh session (listen {where}; connect "
                          f"{', '.join(settings.connect) or '-'}): {zenoh_message(exc)}") from None


def zenoh_log(access_watch: bool = False, console: bool = False) -> None:
    """Zenoh's own errors (a link it closed, a refused certificate) go to standard output,
    which is the log file of a process `qlacs run` starts; RUST_LOG (say zenoh=warn) asks for
    more. Not for console commands (`console`): links closing at the end of a mission are
    logged as errors too. `access_watch` (the secure profile): also count what access control
    refuses (see `AccessWatch`), which needs Zenoh's decisions in its log."""
    level = "off" if console else "error"
    if access_watch:
        AccessWatch.start(passthrough=not console)
        level = f"{os.environ.get('RUST_LOG') or level},{ACL_LOG_TARGET}=trace"
    elif console:
        return
    saved = os.environ.pop("RUST_LOG", None) if access_watch else None
    try:
        zenoh.init_log_from_env_or(level)  # RUST_LOG, if set, wins: it is in `level` already
    except Exception as exc:  # already initialised
        log.debug("zenoh log: %s", exc)
    finally:
        if saved is not None:  # as it was: the processes this one starts choose their own
            os.environ["RUST_LOG"] = saved


def close_session(session: zenoh.Session, timeout_s: float = 3.0) -> bool:
    """Close a session without hanging on it (close has been seen to stall); False if it did
    not finish in time."""
    t = threading.Thread(target=_close_quietly, args=(session,), daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        log.warning("zenoh session close did not finish within %.1f s", timeout_s)
        return False
    return True


def close_or_exit(session: zenoh.Session, code: int) -> None:
    """End of a process: close its session; if that stalls, exit now with `code` rather than
    hang at interpreter exit (a hung process would keep its liveliness token alive)."""
    if not close_session(session):
        logging.shutdown()
        os._exit(code)


def _close_quietly(session: zenoh.Session) -> None:
    try:
        session.close()
    except Exception as exc:  # closing is best effort
        log.debug("session close: %s", exc)


@dataclass(frozen=True, slots=True)
class Delivery:
    """One thing that arrived: a sample (or liveliness change) on `key`."""

    channel: str
    key: str
    payload: bytes
    put: bool  # False for a DELETE (a liveliness token that went away)
    query: Any = None  # a zenoh.Query to answer (queryables only); reply inside `with query:`


class Inbox:
    """Every subscription of a process hands its samples to this one queue; one loop drains it.

    Zenoh delivers each subscription into its own channel (`FifoChannel`, filled by Zenoh's
    own threads without the GIL) and one small thread per subscription moves the samples to
    the queue. Python callbacks would make Zenoh's receive thread wait for the GIL: on a
    loaded machine (dozens of processes on two cores) that wait grew past the lease, so links
    that were fine timed out and live robots were declared dead.
    """

    #: Samples a subscription may hold before Zenoh waits for its thread to take them.
    CAPACITY = 100_000

    def __init__(self, session: zenoh.Session, stop: StopFlag | None = None,
                 gate: Callable[[str, int], bool] | None = None) -> None:
        self._session = session
        self._gate = gate  # subscriptions' samples it refuses are dropped before a copy
        # SimpleQueue: its put is reentrant, so a signal handler may wake the loop (`wake`)
        self._queue: queue.SimpleQueue[Delivery | None] = queue.SimpleQueue()
        self._subs: list[Any] = []
        self._pumps: list[threading.Thread] = []
        if stop is not None:
            stop.on_set(self.wake)

    def wake(self) -> None:
        """Make a waiting `get` return None now (a stop was asked for: no need to sit out
        the rest of its timeout)."""
        self._queue.put(None)

    def _pump(self, sub: Any, convert: Callable[[Any], Delivery | None]) -> None:
        """Keep `sub` and start the daemon thread that moves what Zenoh received for it into
        the queue, until it is undeclared (then `recv` raises)."""
        q = self._queue
        handler = sub.handler  # not sub.recv(): a thread blocked in it keeps `sub` borrowed,
        # and undeclaring it from another thread would then fail ("Already borrowed")

        def run() -> None:
            while True:
                try:
                    item = handler.recv()  # blocks in Rust, without the GIL
                except Exception:  # closed: undeclared, or the session ended
                    return
                delivery = convert(item)
                if delivery is not None:  # None: answered here (see `serve`)
                    q.put(delivery)

        t = threading.Thread(target=run, name=f"inbox {sub.key_expr}", daemon=True)
        t.start()
        self._subs.append(sub)
        self._pumps.append(t)

    def _channel(self) -> zenoh.handlers.FifoChannel:
        return zenoh.handlers.FifoChannel(self.CAPACITY)

    @staticmethod
    def _sample(channel: str) -> Callable[[zenoh.Sample], Delivery]:
        return lambda sample: Delivery(channel, str(sample.key_expr), sample.payload.to_bytes(),
                                       sample.kind == zenoh.SampleKind.PUT)

    def subscribe(self, key: str, channel: str) -> None:
        convert = self._sample(channel)
        gate = self._gate
        if gate is not None:
            def convert(sample: zenoh.Sample, plain=convert) -> Delivery | None:
                return plain(sample) if gate(str(sample.key_expr), len(sample.payload)) else None
        self._pump(self._session.declare_subscriber(key, self._channel()), convert)

    def serve(self, key: str, channel: str,
              answer: Callable[[], bytes | None] | None = None, complete: bool = False) -> None:
        """Declare a queryable whose queries arrive in this inbox, to be answered by the loop;
        or, given `answer` (what to reply now, None for nothing), answered at once by its
        thread: a loop that is busy (a put held up by a cut link) then still answers, and
        others can tell a busy process from an unreachable one. `complete`: it answers for
        every key of `key`, so a query (Zenoh's default target, best matching) goes to the
        nearest complete one alone (a robot's own sensors, not another robot's)."""
        if answer is None:
            self._pump(self._session.declare_queryable(key, self._channel(), complete=complete),
                       lambda query: Delivery(channel, str(query.key_expr), b"", True, query))
            return

        def reply(query: zenoh.Query) -> None:
            with query:
                payload = answer()
                if payload is not None:
                    lanes.reliable_reply(query, key, payload)

        self._pump(self._session.declare_queryable(key, self._channel()), reply)

    def watch_liveliness(self, key: str, channel: str) -> None:
        """Follow tokens matching `key`, including the ones already there."""
        self._pump(self._session.liveliness().declare_subscriber(key, self._channel(),
                                                                 history=True),
                   self._sample(channel))

    def push(self, item: Any) -> None:
        """Hand the loop something that did not come through a subscription (a query's
        replies, from the thread that waits on them)."""
        self._queue.put(item)

    def get(self, timeout: float | None) -> Delivery | None:
        try:
            return self._queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self) -> list[Delivery]:
        out = []
        while True:
            try:
                d = self._queue.get_nowait()
            except queue.Empty:
                return out
            if d is not None:
                out.append(d)

    def close(self) -> None:
        """Undeclare every subscriber (before the session closes); their threads end."""
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception as exc:
                log.debug("undeclare: %s", exc)
        self._subs.clear()
        deadline = time.monotonic() + 1.0  # one second for all (daemon threads: best effort)
        for t in self._pumps:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
        self._pumps.clear()


class StopFlag:
    """SIGTERM and SIGINT become a clean stop: the loop sees `is_set()` and withdraws its token.

    The signal handler takes no lock: it sets a plain flag and puts into SimpleQueues, whose
    put is reentrant. (`threading.Event.set` takes a lock; a second signal arriving while the
    first handler held it deadlocked a process that `qlacs run`'s death had signalled.)"""

    def __init__(self) -> None:
        self._set = False
        self._woken: queue.SimpleQueue[bool] = queue.SimpleQueue()
        self.signal: int | None = None
        self._wakers: list[Callable[[], None]] = []

    def on_set(self, waker: Callable[[], None]) -> None:
        """Call `waker` (from the signal handler: it must be reentrant) when the stop comes."""
        self._wakers.append(waker)

    def install(self) -> StopFlag:
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._on_signal)
        return self

    def _on_signal(self, signum: int, _frame: Any) -> None:
        if self._set:
            return  # stopping already: a second signal changes nothing
        self.signal = signum
        self.set()

    def set(self) -> None:
        if self._set:
            return
        self._set = True
        self._woken.put(True)
        for waker in self._wakers:
            waker()

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float) -> bool:
        """Wait up to `timeout` for the stop; whether it came."""
        if self._set:
            return True
        try:
            self._woken.get(timeout=max(0.0, timeout))
            self._woken.put(True)  # for any other waiter
        except queue.Empty:
            pass
        return self._set
