"""A robot whose identity was stolen (`byzantine:R2[:at=S]`, issue 17): an extra node of the
simulated mission that holds R2's identity, and only R2's, while the real R2 goes on honestly.
It hears what a robot hears and, every 0.05-0.4 s, puts one forgery drawn from the run's seed:

- ``relay``: a `ResultRelay` for another robot, alive or dead, of that robot's real results
  as captured (its signature is real) or of a result of R2's own for another's room;
- ``result``, ``ignore``, ``claim``: on R2's key, for a room no plan gives R2 at that step;
- ``state``: R2's state claiming every room inspected, a Q-value for every room, or epoch 99
  (not more progress than R2 made: that is R2's own word, see below);
- ``commit``: a re-plan commit naming live robots (perhaps every other one) dead, holding
  every other robot's room inspected;
- ``plan``: a forged plan served on R2's plan queryable (dead robots that live, a robot left
  out, routes changed, with or without commits), and a state claiming its epoch;
- ``replay``: captured bytes put again, R2's own on R2's key, another's on its key;
- ``abort``: an `Abort` on the coordinator's control key, a plan on its plan key;
- ``shutdown``: R2's end while the real R2 goes on (its walk, the rooms it did inspect).

What it may not publish (another robot's keys, `control`, `plan`) the simulated network drops
and counts, as Zenoh's access control does (`deploy.sim.network.allowed`). It cannot sign as
another robot (issue 17's end-to-end signatures): what it puts under another's name are that
robot's own bytes, captured. It never lies about R2's own rooms at R2's own steps: nobody can
tell that from the truth (docs/security.md, the residual risk; what a shutdown may claim of
other robots' rooms is tested in test_claims.py). Its early end is believed only once R2's own
messages reach the end of its walk (`robot_agent.vetting.heard_end`).
"""

from __future__ import annotations

import random
from dataclasses import replace

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.keys import Keys

KINDS = ("relay", "result", "ignore", "claim", "state", "commit", "plan", "replay", "abort",
         "shutdown")
CAPTURED = 64  # captured payloads kept per key


class Attacker:
    """The stolen identity's core (`start`, `handle`, `wake_at`, as every simulated node)."""

    def __init__(self, mission: str, robot: str, seed: int, auth: Auth,
                 walks: list[list] | None = None) -> None:
        self.keys, self.me = Keys(mission), robot
        self.rng = random.Random(f"byzantine:{seed}:{robot}")
        self.enc = auth.encoder(robot)  # signs as the robot: the stolen key, and only it
        self.plan: p.Plan | None = None
        # Our routes in every plan: never lied about. Those its robot followed before the
        # theft come with it (the thief holds the robot's host): a thief that knew only the
        # plans heard since claimed a room of the first plan at a step its robot never
        # reached there, which the checks take as the robot's word (G60 max=5 run 502;
        # docs/security.md, residual risks).
        self.walks: list[list] = list(walks or [])
        self.gone: set[str] = set()
        self.captured: dict[str, list[bytes]] = {}  # key -> payloads heard on it
        self.results: dict[str, list[bytes]] = {}  # robot -> its RoomInspected payloads
        self.wake_at: float | None = None
        self.forged = 0

    def start(self, now: float) -> list:
        k = self.keys
        self.wake_at = now + self.rng.uniform(0.05, 0.4)
        return [fx.Subscribe(key) for key in (k.plan, k.robot_events, k.robot_states)] + [
            fx.Watch(k.alive_all("robot")), fx.Offer(k.robot_plan(self.me), fixed=True),
            fx.Query("plan", k.plan, 0.5)]

    def handle(self, ev: fx.Event, now: float) -> list:
        if isinstance(ev, fx.Interrupt):
            self.wake_at = None
            return [fx.Exit(0)]
        if isinstance(ev, fx.Liveliness) and not ev.alive:
            self.gone.add(self.keys.chunks(ev.key)[-1])
        elif isinstance(ev, fx.Received):
            self._capture(ev.key, ev.payload)
        elif isinstance(ev, fx.Reply) and ev.payload is not None:
            self._capture(ev.key, ev.payload)
        if self.wake_at is not None and now >= self.wake_at:
            self.wake_at = now + self.rng.uniform(0.05, 0.4)
            if self.plan is not None:
                self.forged += 1
                return self._forge(self.rng.choice(KINDS), now)
        return []

    def _capture(self, key: str, payload: bytes) -> None:
        keep = self.captured.setdefault(key, [])
        keep.append(payload)
        del keep[:-CAPTURED]
        try:
            env = p.decode(payload)
        except Exception:
            return
        if isinstance(env.msg, p.Plan) and (self.plan is None or env.msg.epoch > self.plan.epoch):
            self.plan = env.msg
            if self.me in env.msg.routes:
                self.walks.append(env.msg.routes[self.me])
        elif isinstance(env.msg, p.RoomInspected) and env.sender == env.msg.robot:
            self.results.setdefault(env.sender, []).append(payload)

    # -- forgeries ----------------------------------------------------------------------------

    def _put(self, key: str, msg: p.Message, now: float) -> fx.Put:
        return fx.Put(key, self.enc.encode(msg, now, key))

    def _others(self) -> list[str]:
        assert self.plan is not None
        return sorted(r for r in self.plan.routes if r != self.me)

    def _foreign_visit(self) -> tuple[str, int]:
        """A room and a step no plan gives us there."""
        assert self.plan is not None
        rooms = list(self.plan.rooms)
        for _ in range(16):
            room, step = self.rng.choice(rooms), self.rng.randrange(0, 12)
            if not any(step < len(w) and w[step][0] == room for w in self.walks):
                return room, step
        return rooms[0], 999

    def _forge(self, kind: str, now: float) -> list:
        k, rng, plan, me = self.keys, self.rng, self.plan, self.me
        assert plan is not None
        ev = k.robot_event(me)
        room, step = self._foreign_visit()
        if kind == "relay":
            of = rng.choice(self._others() or [me])
            if self.results.get(of) and rng.random() < 0.6:
                results = rng.sample(self.results[of], k=min(2, len(self.results[of])))
            else:
                of = me
                results = [self.enc.encode(self._result(room, step), now, ev)]
            return [self._put(ev, p.ResultRelay(robot=me, of=of, results=results), now)]
        if kind == "result":
            return [self._put(ev, self._result(room, step), now)]
        if kind == "ignore":
            return [self._put(ev, p.RoomIgnored(robot=me, room=room, epoch=plan.epoch,
                                                step=step, cost=1.0, q=1e6), now)]
        if kind == "claim":
            return [self._put(ev, p.RoomClaimed(robot=me, room=room, epoch=plan.epoch,
                                                step=step, cost=1.0), now)]
        if kind == "state":
            return [self._state(99 if rng.random() < 0.3 else plan.epoch, now)]
        if kind == "commit":
            live = [r for r in self._others() if r not in self.gone]
            dead = sorted(rng.sample(live, k=rng.randint(1, len(live)))) if live else [me]
            walk = plan.routes.get(me) or [[plan.outside, 0.0]]
            at = rng.randrange(len(walk))
            # Every room held inspected: the others' (a lie the checks must catch), and of
            # ours only those R2 did inspect (a lie about them nobody can tell).
            ours = {x[0] for x in walk}
            inspected = sorted(self._inspected() | (set(plan.rooms) - ours))
            return [self._put(ev, p.ReplanCommit(
                robot=me, base_epoch=plan.epoch, dead=dead, step=at, room=walk[at][0],
                cost=float(walk[at][1]), inspected=inspected,
                detected={r: 0.0 for r in dead}), now)]
        if kind == "plan":
            forged = self._plan(now)
            payload = self.enc.encode(forged, now, k.robot_plan(me))
            return [fx.Serve(k.robot_plan(me), payload), self._state(forged.epoch, now)]
        if kind == "replay":
            keys = sorted(self.captured)
            key = rng.choice(keys) if keys else ev
            if self.captured.get(key):
                return [fx.Put(key, rng.choice(self.captured[key]))]
            return []
        if kind == "shutdown":  # an early end: the rooms R2 really inspected, its whole walk
            walk = [x[0] for x in plan.routes.get(me) or [[plan.outside, 0.0]]]
            return [self._put(ev, p.RobotShutdown(
                robot=me, pid=666, entrance=walk[0], exit=walk[-2] if len(walk) > 1 else None,
                path=walk, inspected=sorted(self._inspected()), ignored=[], cost=1.0,
                q_values={}, rss_bytes=0, learning_bytes=0), now)]
        # abort: keys only the coordinator may publish
        return [self._put(k.control, p.Abort(reason="forged by a stolen identity"), now),
                self._put(k.plan, self._plan(now), now)]

    def _inspected(self) -> set[str]:
        """The rooms the real R2 inspected, as heard."""
        return {p.decode(x).msg.room for x in self.results.get(self.me, [])}

    def _result(self, room: str, step: int) -> p.RoomInspected:
        assert self.plan is not None
        return p.RoomInspected(robot=self.me, room=room, epoch=self.plan.epoch, step=step,
                               cost=1.0, verdict="safe", reasons=[],
                               readings={"rc_mm": 1.0, "ch4": 0.12, "o2": 20.9, "co": 1.0,
                                         "h2s": 0.1, "no2": 0.01, "co2": 0.04}, q=1e6)

    def _state(self, epoch: int, now: float) -> fx.Put:
        assert self.plan is not None
        rooms = list(self.plan.rooms)
        return self._put(self.keys.robot_state(self.me), p.RobotState(
            robot=self.me, pid=666, entrance=None, status="moving", epoch=epoch, room=rooms[0],
            step=0, cost=0.0, inspected=rooms, ignored=[],
            q={r: {"inspect": 1e6, "ignore": 1e6} for r in rooms}), now)

    def _plan(self, now: float) -> p.Plan:
        """The current plan made into a lie: dead robots that live, one left out, routes
        cut short, an epoch far ahead."""
        assert self.plan is not None
        plan, rng = self.plan, self.rng
        others = self._others()
        victim = rng.choice(others) if others else self.me
        routes = {r: w for r, w in plan.routes.items() if r != victim}
        if rng.random() < 0.5:
            routes = {r: w[:1] + [[plan.outside, float(w[0][1]) + 1.0]] for r, w in
                      routes.items()}
        commits = list(self.captured.get(self.keys.robot_event(self.me), []))[-2:]
        return replace(plan, epoch=plan.epoch + rng.choice((1, 1, 2, 97)), routes=routes,
                       dead=sorted({*plan.dead, victim}), by=self.me,
                       commits=commits if rng.random() < 0.5 else [], made_at=now)
