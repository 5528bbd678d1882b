"""One robot's mission as a sans-IO state machine (`qlacs_kernel.effects`): events in, actions
out, the time passed in. The Zenoh process (`robot_agent.agent`) and the simulator
(`deploy.sim`) run this same code.

Phases: ``join`` (announce ourselves until a plan arrives), then for each visit of our route
``travel`` (an edge of cost c takes c x time_scale seconds, or simulated seconds on the
simulated clock), ``decide`` (the rule of `brain`: wait for robots with an earlier visit of the
room), ``read`` (claim, then query both sensors, retrying each), and between visits ``move``,
which is also where we wait in reserve at the outside until every room is inspected (a robot
that dies later may leave rooms for us). Then ``final``: report and re-send until the
coordinator has stored every result.

Failures (`robot_agent.recovery`): when robots die we take part in a re-plan round and serve
the plan we follow on ``robot/<id>/plan``. If we were frozen or cut off long enough to be
declared dead, we find out (a plan or a commit lists us dead), inspect nothing more, hand over
the results we hold and shut down as `recalled`.
"""

from __future__ import annotations

from collections.abc import Callable

import msgpack

from qlacs_kernel import effects as fx
from qlacs_kernel import protocol as p
from qlacs_kernel.auth import Auth
from qlacs_kernel.errors import ProtocolError, Tally
from qlacs_kernel.keys import Keys
from qlacs_kernel.simclock import SIM, SIM_DIGITS
from robot_agent.brain import PASS
from robot_agent.contact import Contact
from robot_agent.durable import Durable
from robot_agent.duties import Duties
from robot_agent.forward import Forward
from robot_agent.hearing import Hearing
from robot_agent.outbox import Outbox
from robot_agent.qlearning import IGNORE, INSPECT
from robot_agent.reading import Reading
from robot_agent.recovery import Recovery
from robot_agent.relays import Relays
from robot_agent.state import DECIDE, DONE, FINAL, JOIN, MOVE, READ, TRAVEL, RobotSettings, Run
from robot_agent.vetting import Vetting

EXIT_OK, EXIT_FAILED, EXIT_NOT_IN_PLAN, EXIT_ABORTED = 0, 1, 3, 4
FINAL_RESEND_S = 0.5  # how often the final account is sent again until it is acknowledged
JOIN_ANNOUNCE_S = 0.25  # how often a robot announces itself while it waits for a plan,
JOIN_CALM_AFTER_S = 2.0  # for this long; after that
JOIN_CALM_S = 1.0  # this often


class RobotCore(Hearing, Contact, Reading, Recovery, Forward, Durable, Duties, Vetting, Relays):
    """One robot. `handle` every event with the time now; `wake_at` says when to look in."""

    def __init__(self, s: RobotSettings, *, wall0: float = 0.0, pid: int = 0, host: str = "",
                 rss: Callable[[], int] = lambda: 0,
                 refused: Callable[[], dict[str, int]] | None = None,
                 auth: Auth | None = None, stored: dict[str, bytes] | None = None) -> None:
        self.s = s
        self.keys = Keys(s.mission)
        self._echoes = frozenset((self.keys.robot_state(s.robot), self.keys.robot_event(s.robot)))
        self.wall0 = wall0
        self.pid, self.host, self._rss = pid, host, rss
        self.auth = auth if auth is not None else Auth(s.mission)  # signs, checks: `auth`
        self.out = Outbox(s.robot, wall0, self.auth)
        self.run = Run()
        self.rejected = Tally(f"robot {s.robot}", refused)
        self.phase = JOIN
        self.code: int | None = None
        self.wake_at: float | None = None
        self.now = 0.0
        self.sim = s.clock == SIM
        self.entrance = s.entrance
        self.plan: p.Plan | None = None
        self.plan_payload: bytes | None = None  # the plan as it came (served, kept)
        self.mine = None  # built from the first plan, for re-planning
        #: Results other robots published that the store has not acknowledged yet, as they
        #: were sent: robot -> room -> payload. Relayed to the store if their robot dies.
        self.held: dict[str, dict[str, bytes]] = {}
        self.ahead_of: dict[str, int] = {}  # robot -> the newer plan epoch it said it follows
        self._states: dict[str, p.RobotState] = {}  # robot -> the last state it announced
        self.coordinator_up = self.sensors_up = False  # their liveliness tokens are there
        self.sensors_ids: set[str] = set()  # the sensors processes whose token is there
        self._interrupted = False
        self.quiet = False  # the event changed nothing a decision reads (`Hearing`): no step
        self._last_state = self._last_resend = self._last_relay = -1e18
        self._join_until = self._join_next = 0.0
        self._join_started = 0.0
        self._travel: tuple[int, float] | None = None  # (step, arrival time)
        self._final: tuple[p.RobotShutdown, float, float] | None = None  # (it, next, deadline)
        self._tags = 0
        self._queries: dict[str, str] = {}  # tag -> what it asks (plan, sensor, reach, alive)
        # The simulated clock (--clock sim): the last tick, what we wait for, what we tell it.
        self.sim_now, self._seen = 0.0, 0
        self._heard: dict[str, int] = {}  # robot -> visits of its route we know it decided
        self.gone: set[str] = set()  # robots whose liveliness we saw vanish
        self.seen_up: set[str] = set()  # robots whose liveliness we ever saw
        self.up: set[str] = set()  # robots whose token is up now
        self._told: tuple | None = None
        self._last_told = -1e18
        for mixin in (Reading, Recovery, Contact, Forward, Vetting, Relays):  # their own state
            mixin.__init__(self)
        Durable.__init__(self, stored)  # `stored`: what its durable store held, on restart

    # -- the effects protocol --------------------------------------------------------------

    def start(self, now: float) -> list:
        k, me = self.keys, self.s.robot
        self.now = now
        self._join_started, self._join_until = now, now + self.s.join_timeout_s
        self.run.status = "waiting"
        acts: list = [fx.Declare(k.alive("robot", me))]
        acts += [fx.Subscribe(key, latest=key == k.robot_states) for key in (  # states: full
            k.plan, k.robot_events, k.robot_states, k.acks, k.control, k.fault(me))]
        if self.sim:
            acts.append(fx.Subscribe(k.clock_tick))
        acts += [fx.Watch(k.alive_all(role)) for role in ("robot", "coordinator", "sensors")]
        acts += [fx.Offer(k.robot_plan(me), fixed=True)]
        self.restore(now)
        self._step(now)
        return acts + self.out.take()

    def handle(self, event: fx.Event, now: float) -> list:
        if self.code is not None:
            return []
        self.now = max(self.now, now)
        if type(event) is fx.Received and event.key in self._echoes:
            return []  # our own put back from the bus: nothing to learn, so nothing to do
        self.quiet = False
        try:
            self._take(event, now)
        except ProtocolError as err:
            self.reject(err, getattr(event, "key", ""))
        if not self.quiet or self.out.actions:
            self._step(now)
        return self.out.take()

    def reject(self, err: ProtocolError, key: str) -> None:
        line = self.rejected.add(err, key)
        if line:
            self.warn(line)

    def _step(self, now: float) -> None:
        """After each event: the periodic duties, the mission as far as it can go, then what
        the simulated clock must know, and when to look in next."""
        if self.code is None and self.brain.epoch > 0:
            self.housekeeping(now)
        if self.code is None:
            self._advance(now)
        if self.code is None and self.sim and self.brain.epoch > 0:
            self._tell_clock(now)
        self.wake_at = None if self.code is not None else self._next_wake(now)

    # -- logging and queries ----------------------------------------------------------------

    def info(self, text: str) -> None:
        self.out.actions.append(fx.info(text))

    def warn(self, text: str) -> None:
        self.out.actions.append(fx.warning(text))

    def error(self, text: str) -> None:
        self.out.actions.append(fx.error(text))

    def ask(self, what: str, key: str, timeout_s: float, params: tuple = (),
            liveliness: bool = False) -> str:
        """Send a query; its replies come back under the returned tag."""
        self._tags += 1
        tag = f"{what}:{self._tags}"
        self._queries[tag] = what
        if what == "plan":
            self.fetch_started(tag)
        self.out.actions.append(fx.Query(tag, key, timeout_s, params, liveliness))
        return tag

    # -- the mission ------------------------------------------------------------------------

    def t(self) -> float | None:
        """The simulated time to stamp on what we publish (None on the wall clock)."""
        return self.sim_now if self.sim else None

    def exit(self, code: int) -> None:
        self.code = code
        self.phase = DONE
        self.out.actions.append(fx.Exit(code))

    def _advance(self, now: float) -> None:
        """Go on with the mission as far as it can go now."""
        while self.code is None:
            if self.phase == FINAL:
                self._final_wait(now)
                return
            if self._interrupted or self.run.aborted:
                self.exit(EXIT_ABORTED)
                return
            if self.phase == JOIN:
                if not self._join(now):
                    return
            elif self.phase == MOVE:
                if not self._move(now):
                    return
            elif self.phase == TRAVEL:
                if not self._arrive(now):
                    return
            elif self.phase == DECIDE:
                if not self._decide(now):
                    return
            else:  # READ: the replies move it on (`Reading`)
                return

    def _join(self, now: float) -> bool:
        """Announce ourselves until a plan arrives (fetching it too, in case we came late)."""
        if self.brain.epoch > 0:
            if self.s.robot not in self.brain.routes:
                self.error(f"robot {self.s.robot} is not part of the plan of mission "
                           f"{self.s.mission} (planned: "
                           f"{', '.join(self.brain.routes) or 'none'})")
                self.exit(EXIT_NOT_IN_PLAN)
                return False
            self.run.status = "moving"
            self.phase = MOVE
            return True
        if now > self._join_until:
            self.error(f"no plan for mission {self.s.mission} within "
                       f"{self.s.join_timeout_s:.0f} s: is the coordinator running and "
                       "reachable?")
            self.exit(EXIT_FAILED)
            return False
        if now >= self._join_next:
            # Often at first (a small mission plans in milliseconds), then calmly, more so with
            # more robots per core: dozens asking 4 times a second would starve the planner.
            calm = now - self._join_started > JOIN_CALM_AFTER_S
            self._join_next = now + (JOIN_CALM_S * self.s.repeat_scale if calm
                                     else JOIN_ANNOUNCE_S)
            self.publish_state(now)
            self.fetch_plans(now, coordinator_only=True)
        return False

    def _move(self, now: float) -> bool:
        """Between visits: on to the next one, or in reserve at the outside, or the end."""
        b, r = self.brain, self.run
        if b.declared_dead():
            self.recall()
        if r.recalled:
            self._shutdown(now)
            return True
        step = r.step
        if step < len(b.route):
            if len(r.path) > step:
                self.phase = DECIDE  # already there (a decision was interrupted)
            else:
                room, arrival = b.route[step]
                if self.sim:
                    # Step 0 waits for the first tick (every robot starts at simulated time 0).
                    until = 0.0 if step == 0 else round(self.sim_now + (
                        arrival - b.route[step - 1][1]) * self.s.time_scale, SIM_DIGITS)
                else:
                    until = now if step == 0 else now + (
                        arrival - b.route[step - 1][1]) * self.s.time_scale
                self._travel = (step, until)
                self.phase = TRAVEL
            return True
        if self.reserve_over():
            self._shutdown(now)
            return True
        r.status = "reserve"
        return False

    def _arrive(self, now: float) -> bool:
        """Move along the edge into the room of the step we travel to. The route may change
        meanwhile (a re-plan keeps the visit we are walking to)."""
        assert self._travel is not None
        step, until = self._travel
        if self.run.recalled or step >= len(self.brain.route):
            self.phase = MOVE  # recalled, or a plan that cut our walk short (_decide's rule)
            return True
        if self.sim:
            if not (self._seen >= 1 and self.sim_now >= until):
                return False
        elif now < until:
            return False
        if self.suspect_until:
            return False  # frozen on the way: find out before deciding anything here
        room, arrival = self.brain.route[step]
        self.leaving(self.run.path[-1] if self.run.path else self.entrance, room, now)
        self.run.path.append(room)
        self.run.cost = arrival
        self._travel = None
        self.phase = DECIDE
        return True

    def _decide(self, now: float) -> bool:
        b, r = self.brain, self.run
        step = r.step
        if r.recalled or step >= len(b.route):
            self.phase = MOVE  # the plan changed on the way: we were left out (recalled)
            return True
        room, cost = b.route[step]
        r.status = "deciding"
        action = None if self.suspect_until else b.next_action(step)
        if action is None:
            r.status = "replanning" if b.round else "deciding"
            return False
        if room == b.outside and step < len(b.route) - 1:
            # Back from the reserve: passing the outside on the way in is no decision.
            self._decided(step, now)
            return True
        if action == PASS:  # our sensor is suspect: a healthy robot clears this room
            b.passed(step)
            self._decided(step, now)
            return True
        if action == INSPECT:
            self.out.send(self.keys.robot_event(self.s.robot), p.RoomClaimed(
                robot=self.s.robot, room=room, epoch=b.epoch, step=step, cost=cost,
                t=self.t()), now)
            self.start_reading(step, room, now)
            self.phase = READ
            return False
        q = b.act(step, action)
        if action == IGNORE:
            if room not in r.ignored and room not in r.inspected:
                r.ignored.append(room)
            self.out.send(self.keys.robot_event(self.s.robot), p.RoomIgnored(
                robot=self.s.robot, room=room, epoch=b.epoch, step=step, cost=cost, q=q,
                t=self.t()), now)
        self._decided(step, now)
        return True

    def inspected(self, step: int, room: str, cost: float, reading, now: float) -> None:
        """The reading of the room at `step` is complete (`Reading`): publish it."""
        b, r = self.brain, self.run
        verdict = reading.verdict
        if step < len(b.route) and b.route[step][0] == room:
            q = b.act(step, INSPECT)
        else:
            # A plan that came while we read left us out (we are about to be recalled): the
            # reading is real, so it is reported all the same.
            q = b.table.update(room, INSPECT, None)
            b.heard_q(self.s.robot, room, q, inspected=True)
        r.inspected.append(room)
        msg = p.RoomInspected(robot=self.s.robot, room=room, epoch=b.epoch, step=step,
                              cost=cost, verdict=verdict.verdict, reasons=list(verdict.reasons),
                              readings=reading.values, q=q, t=self.t(),
                              untrusted=list(reading.untrusted), inspected_at=self.stamp(now),
                              recheck=b.trust.awaits(room))
        b.heard_inspection(msg)
        self.out.send(self.keys.robot_event(self.s.robot), msg, now)
        r.unacked[room] = msg
        self._last_resend = now
        self.info(f"inspected {room} at cost {cost:g}: {verdict.verdict}")
        for kind, why in b.trust.suspect.get(self.s.robot, {}).items():
            if why.step == step and why.room == room:
                self.warn(f"{kind} sensor suspect: {why.why}; not trusted from now on")
        self._decided(step, now)

    def _decided(self, step: int, now: float) -> None:
        r = self.run
        r.step = step + 1
        r.status = "moving" if r.step < len(self.brain.route) else "reserve"
        self.phase = MOVE
        self.publish_state(now)

    def _shutdown(self, now: float) -> None:
        """At the outside (or recalled): report, then re-send until the store has it all."""
        r = self.run
        r.status = "recalled" if r.recalled else "shutdown"
        outside = self.brain.outside
        exit_room = r.path[-2] if len(r.path) >= 2 and r.path[-1] == outside else None
        final = p.RobotShutdown(
            robot=self.s.robot, pid=self.pid, entrance=r.path[0] if r.path else "",
            exit=exit_room, path=list(r.path), inspected=list(r.inspected),
            ignored=list(r.ignored), cost=r.cost, q_values=self.brain.table.q,
            rss_bytes=self._rss(), learning_bytes=len(msgpack.packb(self.brain.table.q)),
            status=r.status, rejected=dict(self.rejected.counts), t=self.t())
        self.out.send(self.keys.robot_event(self.s.robot), final, now)
        self.publish_state(now)
        self._final = (final, now + self.s.every(FINAL_RESEND_S), now + self.s.ack_timeout_s)
        self._last_relay = now  # the others' results get a resend period to be acknowledged
        self.phase = FINAL

    def _final_wait(self, now: float) -> None:
        r = self.run
        assert self._final is not None
        final, next_send, deadline = self._final
        if (r.final_acked and not r.unacked and not self.holding()) or (
                self._interrupted):
            rooms = ','.join(r.inspected) or 'nothing'
            self.info(f"recalled after cost {r.cost:g}: inspected {rooms}, every result handed "
                      "over" if r.recalled else "shut down at the outside via "
                      f"{r.path[-2] if len(r.path) > 1 else '?'} after cost {r.cost:g}: "
                      f"inspected {rooms}")
            self.exit(EXIT_OK)
        elif now > deadline:
            self.warn(f"the coordinator did not confirm our results within "
                      f"{self.s.ack_timeout_s:.0f} s; {len(r.unacked)} result(s) unconfirmed")
            self.exit(EXIT_FAILED)
        elif now >= next_send:
            self._final = (final, now + self.s.every(FINAL_RESEND_S), deadline)
            self.out.send(self.keys.robot_event(self.s.robot), final, now)
