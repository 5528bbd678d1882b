"""One simulated mission: the real cores of the coordinator, the sensors and every robot,
joined by the simulated network (`deploy.sim.network`) on a virtual clock, with a fault
schedule applied to processes and links. Deterministic: events at the same virtual time run in
the order they were scheduled, every draw comes from seeded generators, and the event log (every
put, fault, liveliness change and exit) hashes the same on any machine.

A node is one process: its core, its subscriptions, queryables and tokens, and its state (up,
frozen, crashed, exited). The world carries out the actions a core returns exactly as the Zenoh
shell does: store writes first, in one batch, then the rest in order. A crashed coordinator or
sensors process is restarted a second later (as `qlacs run` does), the coordinator recovering
from its store, which survives in memory; a crashed robot stays dead.
"""

from __future__ import annotations

import hashlib
import heapq
import itertools
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from deploy.sim.canon import canon as _canon
from deploy.sim.lifecycle import Lifecycle
from deploy.sim.network import Links, Profile, allowed, intersects
from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth, HashKeyring, identity_of
from qlacs_kernel.keys import Keys

STOLEN_INCARNATION = 1_000_000  # added to a stolen identity's node's start count
STOP_AFTER_S = 0.01  # after the coordinator exits, the others get their stop signal
BUSY_WAKES = 10_000  # wake-ups of one node at one instant that make it a busy loop


@dataclass
class Node:
    name: str
    role: str  # robot | coordinator | sensors | operator
    make: Callable[[], Any]
    core: Any = None
    state: str = "down"  # up | frozen | crashed | exited | down (not started)
    subs: list[str] = field(default_factory=list)
    watches: list[str] = field(default_factory=list)
    offers: dict[str, bool] = field(default_factory=dict)  # key -> fixed
    fixed: dict[str, bytes | None] = field(default_factory=dict)
    tokens: list[str] = field(default_factory=list)
    queued: list[Any] = field(default_factory=list)  # events that came while frozen
    wake_token: int = 0
    wake_pending: float | None = None
    code: int | None = None
    lives: int = 0
    frozen_at: float = 0.0
    busy: tuple[float, int] = (-1.0, 0)
    matches: dict[str, bool] = field(default_factory=dict)  # key -> subscribed (a cache)
    queries: list[_QueryRun] = field(default_factory=list)  # its queries under way
    identity: str = ""  # the certificate it holds (its name, unless stolen: `byzantine`)


@dataclass
class _QueryRun:
    node: str
    tag: str
    outstanding: int
    done: bool = False


class World(Lifecycle):
    """Runs one mission to its end (`run`); `log`, `digest` and the observers' records are
    what the invariants and the campaign read afterwards."""

    def __init__(self, mission: str, *, seed: int, profile: Profile, keep_log: bool = False,
                 log_text: bool = False) -> None:
        self.keys = Keys(mission)
        self.seed = seed
        self.keyring = HashKeyring(seed)  # one secret per identity, held here only
        self.links = Links(profile, random.Random(f"net:{seed}"))
        self.profile = profile
        self.nodes: dict[str, Node] = {}
        self.now = 0.0
        self._queue: list = []
        self._seq = itertools.count()
        self._qids = itertools.count(1)
        self._asked: dict[tuple[str, int], tuple[_QueryRun, str]] = {}  # (node, qid) -> query
        self._visible: dict[str, dict[str, bool]] = {}  # watcher -> token key -> seen alive
        self._noticed: dict[tuple[str, str], float] = {}  # (watcher, key) -> its last notice
        self._holders: dict[str, int] = {}  # token key -> processes that hold it now
        self._hash = hashlib.sha256()
        self.keep_log, self.log_text = keep_log, log_text
        self.log: list[str] = []
        self.logs: list[tuple[float, str, int, str]] = []  # the cores' own log lines
        self.observers: list[Callable[[str, str, bytes, float], None]] = []
        self.stores: dict[str, Any] = {}
        self.problems: list[str] = []  # what the world itself saw go wrong (a busy loop)
        self.on_exit: Callable[[Node], None] = lambda node: None
        self.running = 0  # processes up or frozen, and restarts due
        self.stopping = False  # the mission is over: nothing is restarted any more
        self.refused: dict[str, int] = {}  # identity -> puts the access rules dropped
        self.air: Any = None  # the radios under --comms visibility (`deploy.sim.radio.Air`)
    # -- building and running ---------------------------------------------------------------

    def add(self, name: str, role: str, make: Callable[[], Any]) -> Node:
        node = Node(name, role, make)
        self.nodes[name] = node
        self.running += 1  # due to start
        return node

    def at(self, t: float, fn: Callable, *args: Any) -> None:
        heapq.heappush(self._queue, (t, next(self._seq), fn, args))

    def run(self, until: float) -> bool:
        """Run events until none is left or virtual time passes `until`; True if it ended
        by itself."""
        q, pop = self._queue, heapq.heappop
        while q and self.running:  # (`stopped`, asked once per event)
            t, _, fn, args = pop(q)
            if t > until:
                self.now = until
                return False
            self.now = t
            fn(*args)
        return True

    def stopped(self) -> bool:
        """Every process has exited or crashed for good (none is due to restart)."""
        return self.running == 0

    def record(self, line: str, data: bytes = b"") -> None:
        """One line of the event log (hashed)."""
        text = f"{self.now!r} {line}"
        self._hash.update(text.encode())
        if data:
            self._hash.update(data)
        if self.keep_log:
            self.log.append(text + (" " + hashlib.sha256(data).hexdigest()[:16] if data
                                    else ""))

    @property
    def digest(self) -> str:
        return self._hash.hexdigest()

    # -- processes --------------------------------------------------------------------------

    def auth(self, name: str, incarnation: int) -> Auth:
        """What node `name` signs with (its own identity's key only) and checks with (the
        world's keyring, which answers whether a signature is right and gives no key away)."""
        return Auth(self.keys.mission, self.keyring.signer(identity_of(name)), self.keyring,
                    incarnation=incarnation)

    def start(self, name: str) -> None:
        node = self.nodes[name]
        if self.stopping and node.state == "restarting":
            node.state = "crashed"  # the mission ended meanwhile: not started again
            self.running -= 1
            return
        node.state, node.lives = "up", node.lives + 1
        # A second process with a stolen identity started after the robot: a newer boot nonce.
        stolen = bool(node.identity) and node.identity != name
        node.core = node.make(self.auth(node.identity or name,
                                        node.lives + (STOLEN_INCARNATION if stolen else 0)))
        node.subs, node.watches, node.offers, node.fixed = [], [], {}, {}
        node.matches = {}
        self._drop_tokens(node)
        node.queued, node.code = [], None
        self.record(f"{name} start")
        self._act(node, node.core.start(self.now))

    def deliver(self, name: str, event: Any) -> None:
        node = self.nodes[name]
        if node.state == "frozen":
            node.queued.append(event)
        elif node.state == "up":
            self._act(node, node.core.handle(event, self.now))

    # -- actions ----------------------------------------------------------------------------

    def _act(self, node: Node, actions: list) -> None:
        if actions:  # (most events, about 60 %, ask for nothing: echoes, quiet states)
            writes = [a for a in actions if isinstance(a, fx.Persist)]
            if writes:
                store = self.stores[node.name]
                with store.batch():
                    for w in writes:
                        getattr(store, w.op)(*w.args)
            for a in actions:
                if node.state != "up":
                    break  # crashed or exited by an earlier action
                self._do(node, a)
        if node.state == "up":
            self._schedule_wake(node)
        if self.air is not None:
            self.air.place(node)  # it may have moved, exited or crashed

    def _do(self, node: Node, a: Any) -> None:
        # The commonest first (store writes, puts, log lines: 70 % of a mission's actions).
        if isinstance(a, fx.Persist):
            return  # written before the others (`_act`)
        if isinstance(a, fx.Put):
            self._put(node, a.key, a.payload)
        elif isinstance(a, fx.Log):
            self.logs.append((self.now, node.name, a.level, a.text))
            if self.log_text:
                self.log.append(f"{self.now!r} {node.name} log {a.text}")
        elif isinstance(a, fx.Query):
            self._query(node, a)
        elif isinstance(a, fx.Answer):
            self._answer(node, a.qid, a.key, a.payload)
        elif isinstance(a, fx.Decline):
            self._answer(node, a.qid, "", None)
        elif isinstance(a, fx.Serve):
            node.fixed[a.key] = a.payload
            for obs in self.observers:
                obs("serve", node.name, a.key, a.payload or b"", self.now)
        elif isinstance(a, fx.Subscribe):
            node.subs.append(a.key)
            node.matches.clear()
        elif isinstance(a, fx.Watch):
            node.watches.append(a.key)
            for owner in self.nodes.values():  # history: the tokens already there
                if owner.state in ("up", "frozen") and self.links.connected(owner.name,
                                                                            node.name):
                    for key in owner.tokens:
                        if intersects(a.key, key):
                            self.notice(node.name, key, True, self.links.latency())
        elif isinstance(a, fx.Offer):
            node.offers[a.key] = a.fixed
        elif isinstance(a, fx.Declare):
            node.tokens.append(a.key)
            self._holders[a.key] = self._holders.get(a.key, 0) + 1
            self.record(f"{node.name} declares {a.key}")
            for w in self.nodes.values():
                if self.links.connected(node.name, w.name):
                    self.notice(w.name, a.key, True, self.links.latency())
        elif isinstance(a, fx.Undeclare):
            if a.key in node.tokens:
                node.tokens.remove(a.key)
                self._holders[a.key] -= 1
                for w in self.nodes.values():
                    self.notice(w.name, a.key, False, self.links.latency())
        elif isinstance(a, fx.Exit):
            node.state, node.code = "exited", a.code
            self.running -= 1
            self.record(f"{node.name} exit {a.code}")
            self._gone(node, crash=False)
            self.on_exit(node)
        elif isinstance(a, fx.Crash):
            self.crash(node.name, restart=node.role in ("coordinator", "sensors"))

    def _schedule_wake(self, node: Node) -> None:
        w = node.core.wake_at
        if w is None:
            return
        if w <= self.now:
            at, n = node.busy
            node.busy = (self.now, n + 1 if at == self.now else 1)
            if node.busy[1] > BUSY_WAKES:
                self.problems.append(f"{node.name} asked to be woken at once {BUSY_WAKES} "
                                     f"times at t={self.now:.6f} (a busy loop)")
                self.crash(node.name, restart=False)
                return
            w = self.now
        if node.wake_pending is not None and node.wake_pending <= w:
            return
        node.wake_token += 1
        node.wake_pending = w
        self.at(w, self._wake, node.name, node.wake_token)

    def _wake(self, name: str, token: int) -> None:
        node = self.nodes[name]
        if token != node.wake_token:
            return
        node.wake_pending = None
        self.deliver(name, fx.Wake())  # a frozen node takes it in when it thaws

    def _put(self, node: Node, key: str, payload: bytes) -> None:
        who = node.identity or node.name
        if not allowed(who, node.role, key, self.keys.prefix):
            self.record(f"{node.name} refused {key}")
            self.refused[who] = self.refused.get(who, 0) + 1
            return
        self.record(f"{node.name} put {key}", _canon(payload))
        for obs in self.observers:
            obs("put", node.name, key, payload, self.now)
        event = fx.Received(key, payload)  # one (immutable) event for every subscriber
        for dst in self.nodes.values():
            if dst.state not in ("up", "frozen") or not self._subscribed(dst, key):
                continue
            for t in self.links.deliveries(node.name, dst.name, self.now, len(payload)):
                self.at(t, self._arrive, dst.name, event, node.name)

    def _subscribed(self, node: Node, key: str) -> bool:
        hit = node.matches.get(key)
        if hit is None:
            hit = node.matches[key] = any(intersects(s, key) for s in node.subs)
        return hit

    def _arrive(self, name: str, event: Any, src: str) -> None:
        """A message reaches `name`, unless the link broke while it travelled."""
        if self.links.connected(src, name):
            self.deliver(name, event)

    def _query(self, node: Node, a: fx.Query) -> None:
        run = _QueryRun(node.name, a.tag, 0)
        node.queries.append(run)
        if a.liveliness:
            for owner in self.nodes.values():
                if owner.state in ("up", "frozen") and self.links.connected(owner.name,
                                                                            node.name):
                    for key in owner.tokens:
                        if intersects(a.key, key):
                            run.outstanding += 1
                            self._reply_later(run, key, b"", owner.name)
        else:
            for dst in self.nodes.values():
                for offer, fixed in dst.offers.items():
                    if dst.state not in ("up", "frozen") or not intersects(offer, a.key):
                        continue
                    run.outstanding += 1
                    if dst.state == "frozen" or not self.links.connected(node.name, dst.name):
                        continue  # routed there, never answered: the query times out
                    go = self.now + (0.0 if dst is node else self.links.latency())
                    if fixed:
                        self.at(go, self._fixed_reply, dst.name, offer, run)
                    else:
                        qid = next(self._qids)
                        self._asked[(dst.name, qid)] = (run, offer)
                        self.at(go, self.deliver, dst.name, fx.Asked(qid, a.key, dict(a.params)))
        self.at(self.now + (a.timeout_s if run.outstanding else 0.0), self._query_done, run)

    def _fixed_reply(self, name: str, offer: str, run: _QueryRun) -> None:
        node = self.nodes[name]
        if node.state == "up":
            self._reply_later(run, offer, node.fixed.get(offer), name)

    def _answer(self, node: Node, qid: int, key: str, payload: bytes | None) -> None:
        asked = self._asked.pop((node.name, qid), None)
        if asked is not None:
            run, offer = asked
            self._reply_later(run, key or offer, payload, node.name)

    def _reply_later(self, run: _QueryRun, key: str, payload: bytes | None, src: str) -> None:
        delay = 0.0 if src == run.node else self.links.latency()
        self.at(self.now + delay, self._reply, run, key, payload, src)

    def _reply(self, run: _QueryRun, key: str, payload: bytes | None, src: str) -> None:
        """One queryable's answer (None: it declined) reaches the querier; the query ends
        when every queryable it reached has answered, or at its timeout."""
        if run.done:
            return
        if payload is not None and self.links.connected(src, run.node):
            self.deliver(run.node, fx.Reply(run.tag, key, payload))
        run.outstanding -= 1
        if run.outstanding <= 0:
            self._query_done(run)

    def _query_done(self, run: _QueryRun) -> None:
        if not run.done:  # a query of a process that crashed meanwhile is done already
            run.done = True
            self.nodes[run.node].queries.remove(run)
            self.deliver(run.node, fx.QueryDone(run.tag))


def decode(payload: bytes) -> p.Message | None:
    try:
        return p.decode(payload).msg
    except Exception:
        return None
