"""What a robot knows and how it decides, without any bus: the plan, the others' progress, the
shared Q-values, the rule that makes "who inspects a room" deterministic, and the re-plan rounds
that hand a dead robot's rooms to the survivors.

The rule. Every robot's route is public (it is in the plan), so every visit of a room has a key
(arrival cost, robot id, step). A robot standing in a room that nobody has inspected inspects it
only when no live robot still has an undecided visit of that room with a smaller key; otherwise it
waits for that robot to decide. Ties are therefore broken on travelled cost, then robot id, never
on wall-clock order, and a room is inspected exactly once on a healthy network whatever the
machine's load. Waiting cannot deadlock: a robot only ever waits for visits with smaller keys.
A dead robot is never waited for.

Re-plan rounds hand a dead robot's rooms to the survivors (`robot_agent.rounds`).

Suspect sensors (`qlacs_kernel.trust`). The ignore rule never skips a room awaiting
re-inspection. A robot with a suspect sensor clears no room while a healthy robot lives: it
passes rooms nobody inspected (no Q update, the room stays to be inspected). Rooms no healthy
robot is planned to visit open a re-plan round as a death does; its plan gives them to the
healthy robots and walks the suspect ones out.

Disputed rooms (two robots' results disagree, `qlacs_kernel.trust.Dispute`). A disputant never
re-inspects a room it disputes: it passes it. Such a room is an orphan only if
`trust.third_robots` lets a round give it to a robot that disputes nothing, and only that robot's
visits to come count; with no such robot alive the room stays disputed and opens no round.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from qlacs_kernel import protocol as p
from qlacs_kernel.keys import natural_key
from qlacs_kernel.trust import Result, Trust, third_robots
from robot_agent.qlearning import IGNORE, INSPECT, SHUTDOWN, QTable, decide
from robot_agent.rounds import _HEARD, Round, Rounds, Walk

#: A robot with a suspect sensor at a room nobody has cleared: decided without a Q update.
PASS = "pass"


@dataclass(frozen=True, slots=True)
class Visit:
    robot: str
    step: int
    room: str
    cost: float

    def key(self) -> tuple:
        return (round(self.cost, 9), natural_key(self.robot), self.step)


@dataclass
class Brain(Rounds):
    """One robot's view of the mission."""

    robot: str
    outside: str
    epoch: int = 0
    routes: dict[str, Walk] = field(default_factory=dict)
    rooms: list[str] = field(default_factory=list)
    progress: dict[str, int] = field(default_factory=dict)  # visits each robot has decided
    moved: set[str] = field(default_factory=set)  # robots whose progress changed (`_stuck`)
    dead: set[str] = field(default_factory=set)
    plan_dead: set[str] = field(default_factory=set)  # dead robots the current plan leaves out
    done: set[str] = field(default_factory=set)  # robots that shut down (their work is over)
    detected: dict[str, float] = field(default_factory=dict)  # robot -> when we learnt it died
    shared_q: dict[str, float] = field(default_factory=dict)
    inspected_by: dict[str, str] = field(default_factory=dict)
    #: Rooms whose result we hold (we inspected them, or heard the result itself), and rooms
    #: the store acknowledged: a room counts as done for a re-plan only if one of these holds
    #: or the robot that inspected it lives (it re-sends its result until stored).
    results: set[str] = field(default_factory=set)
    stored: set[str] = field(default_factory=set)
    lost: set[str] = field(default_factory=set)  # rooms whose result died with its robot
    #: `qlacs_kernel.replan.replan`, or the simulator's memoised copy of it.
    replanner: Callable | None = None
    table: QTable = field(default_factory=QTable)
    round: Round | None = None
    commits: dict[str, p.ReplanCommit] = field(default_factory=dict)  # latest per robot
    trust: Trust = field(default_factory=Trust)
    _visits: dict[str, list[Visit]] = field(default_factory=dict)

    # -- learning what the others do ---------------------------------------------------------

    def set_plan(self, epoch: int, routes: dict[str, Walk], dead: set[str] | None = None,
                 rooms: list[str] | None = None) -> bool:
        """Adopt a plan with a larger epoch; returns False for a stale or repeated one."""
        if epoch <= self.epoch:
            return False
        self.epoch = epoch
        self.routes = {r: [(str(room), float(cost)) for room, cost in walk]
                       for r, walk in routes.items()}
        if rooms is not None:
            self.rooms = list(rooms)
        self.plan_dead = set(dead or ())
        self.dead |= self.plan_dead
        self.round = None
        self.commits = {r: c for r, c in self.commits.items() if c.base_epoch == epoch}
        self._visits = {}
        for r, walk in self.routes.items():
            for step, (room, cost) in enumerate(walk):
                self._visits.setdefault(room, []).append(Visit(r, step, room, cost))
        return True

    def heard_progress(self, robot: str, step: int, visit: bool = False) -> None:
        """`robot` decided its visits before `step` (`visit`: we heard the one at step - 1)."""
        if step > self.progress.get(robot, 0):
            self.progress[robot] = step
            self.moved.add(robot)

    def heard_q(self, robot: str, room: str, q: float, inspected: bool) -> None:
        """A broadcast Q-value: the shared Q of a room is the largest any robot reported. (A
        room whose result was lost stays to be inspected whatever Q-values come: `lost`.)"""
        if q > self.shared_q.get(room, 0.0):
            self.shared_q[room] = q
        if inspected and room not in self.lost:
            self.inspected_by.setdefault(room, robot)

    def heard_result(self, room: str) -> None:
        self.results.add(room)
        self.lost.discard(room)

    def heard_inspection(self, msg: p.RoomInspected) -> None:
        """A result (ours or another robot's), for trust: suspects and re-inspections."""
        self.trust.add(msg.room, Result(msg.robot, msg.step, dict(msg.readings),
                                        tuple(msg.untrusted), msg.recheck))

    def heard_trust(self, msg: p.RobotState) -> None:
        """What a robot's state says of its own results (before the results may come)."""
        self.trust.heard_state(msg.robot, msg.untrusted, msg.rechecked)

    def own_trust(self) -> dict:
        """Our results as `heard_trust` takes them, for our state."""
        return self.trust.state_of(self.robot)

    def heard_stored(self, rooms, robot: str) -> bool:
        """The store acknowledged these results of `robot`: the rooms are inspected (one may
        be a dead robot's whose result we refused, having seen it die first). Whether news."""
        news = False
        for room in rooms:  # (an ack lists all it holds of its robot: most is known already)
            if room in self.stored and room in self.inspected_by and room not in self.lost:
                continue  # nothing would change (shared Q-values only grow)
            news = news or room not in self.inspected_by or room in self.lost
            self.stored.add(room)
            self.lost.discard(room)
            self.inspected_by.setdefault(room, robot)
            self.shared_q[room] = max(self.shared_q.get(room, 0.0), _HEARD)
        return news

    def heard_disputes(self, disputed: dict[str, list[str]]) -> bool:
        """Rooms the coordinator holds disputed (its acks): whether that is news."""
        return bool(disputed) and self.trust.merge({}, disputed, (), disputed, by="coordinator")

    def heard_dead(self, robot: str, at: float) -> None:
        if robot != self.robot and robot not in self.dead and robot not in self.done:
            self.dead.add(robot)
            self.detected.setdefault(robot, at)
            # A room it inspected whose result neither we hold nor the store has is known
            # inspected only from its broadcast Q-values: the result died with it, so the
            # room is inspected again (found by the simulator: with messages lost, a room
            # was known inspected, never stored, and planned for no one).
            for room, who in list(self.inspected_by.items()):
                if who == robot and room not in self.results and room not in self.stored:
                    del self.inspected_by[room]
                    self.lost.add(room)

    def heard_alive(self, robot: str) -> None:
        """A robot counted dead is there after all (our link was cut), unless a plan left it out."""
        if robot in self.dead and robot not in self.plan_dead:
            self.dead.discard(robot)
            self.detected.pop(robot, None)

    def heard_done(self, robot: str, inspected=(), recalled: bool = False) -> None:
        """A robot shut down: its work is over. Its token's withdrawal (after its final ack)
        can come before its shutdown (each subscription has its own thread into the inbox): a
        death counted from that is taken back with its rooms, unless a plan already left it
        out or it was `recalled` (declared dead, back, its walk not done: its rooms still need
        a re-plan; found by the simulator)."""
        self.done.add(robot)
        if robot in self.dead and robot not in self.plan_dead and not recalled:
            self.heard_alive(robot)
            for room in inspected:
                self.inspected_by.setdefault(room, robot)
                self.lost.discard(room)

    def heard_commit(self, c: p.ReplanCommit, at: float) -> None:
        """Another robot's commit: keep it, and believe the deaths it reports."""
        if c.robot in self.dead or c.base_epoch < self.epoch:
            return
        self.commits[c.robot] = c
        self.trust.merge(c.suspect, c.recheck, c.rechecked, c.disputed, by=c.robot)
        for r in c.dead:
            if r == self.robot:
                continue  # they think we died: `declared_dead` tells the agent
            self.done.discard(r)  # seen gone (vetting), done or not: so that rounds agree
            self.heard_dead(r, at)

    def declared_dead(self) -> bool:
        """Whether the others have left us out: a plan or a commit counts us among the dead,
        or a re-plan has no route for us."""
        if self.epoch > 1 and self.robot not in self.routes:
            return True
        return self.robot in self.plan_dead or any(
            self.robot in c.dead and c.base_epoch >= self.epoch for c in self.commits.values())

    # -- deciding -----------------------------------------------------------------------------

    @property
    def route(self) -> Walk:
        return self.routes.get(self.robot, [])

    def all_inspected(self) -> bool:
        """Every room inspected, and none awaits re-inspection while a healthy robot lives."""
        if not self.rooms or not all(r in self.inspected_by for r in self.rooms):
            return False
        pending = self.trust.pending_set()
        if not pending:
            return True
        healthy = self._healthy_set()
        if not healthy:
            return True
        disputed = self.trust.disputed()
        _, plannable = third_robots(healthy, disputed)
        return not any(room not in disputed or room in plannable for room in pending)

    def healthy(self) -> list[str]:
        """Participants none of whose sensors is suspect: the robots that can clear rooms."""
        return sorted(self._healthy_set(), key=natural_key)

    def _healthy_set(self) -> set[str]:  # `healthy` unordered: asked after every event
        return {r for r in self.routes if r not in self.dead and r not in self.done
                and not self.trust.is_suspect(r)}

    def _orphans(self) -> list[str]:
        """Rooms to inspect (or re-inspect) that no healthy robot is planned to visit yet,
        while sensors are in doubt (without doubt, deaths alone open rounds, as ever)."""
        pending = self.trust.pending_set()
        if not (pending or self.trust.suspect) or self.epoch == 0:
            return []
        healthy = self._healthy_set()
        disputed = self.trust.disputed()
        able, plannable = third_robots(healthy, disputed) if disputed else (healthy, set())
        # A healthy robot never passes a room: one that decided its visit inspected it or saw
        # it inspected (its result may not have reached us yet: found by the simulator, a
        # round opened for a room whose result was lost on the way, and nobody joined). A room
        # awaiting re-inspection needs a visit still to come.
        # A disputed room counts only while a robot that disputes nothing may take it, and
        # only such a robot's visits.
        return [room for room in self.rooms
                if (room not in self.inspected_by or room in self.lost or room in pending)
                and (room not in disputed or room in plannable)
                and not any(v.robot in (able if room in disputed else healthy) and (
                    room not in pending or self.progress.get(v.robot, 0) <= v.step)
                    for v in self._visits.get(room, ()))]

    def asked_to_round(self) -> bool:
        """Another participant committed to a round on our plan: join it (a round for sensors
        in doubt is opened on what one robot knows, and every participant must commit)."""
        return any(c.base_epoch == self.epoch and r != self.robot and r in self.routes
                   and r not in self.dead and r not in self.done for r, c in self.commits.items())

    def blockers(self, step: int) -> list[Visit]:
        """Undecided visits by live robots that must be decided before ours at `step`."""
        room, cost = self.route[step]
        mine = Visit(self.robot, step, room, cost).key()
        return [v for v in self._visits.get(room, ())
                if v.robot != self.robot and v.robot not in self.dead
                and v.key() < mine and self.progress.get(v.robot, 0) <= v.step]

    def next_action(self, step: int) -> str | None:
        """The action at `step` of our route, or None while we must wait (another robot must
        decide first, or a re-plan round is open, or the plan no longer has this visit for us:
        we were left out)."""
        if step >= len(self.route):
            return None
        room, _ = self.route[step]
        if room == self.outside:
            return SHUTDOWN
        if self.round is not None:
            return None
        pending = self.trust.awaits(room)
        if pending and self.robot in self.trust.disputants(room):
            return PASS  # a third robot decides it, or it stays disputed
        undone = pending or room in self.lost or room not in self.inspected_by
        if self.trust.is_suspect(self.robot) and undone and self._healthy_set():
            return PASS  # a healthy robot clears it (planned for one by a re-plan round)
        recheck = pending and not self.trust.is_suspect(self.robot)
        shared = 0.0 if room in self.lost or recheck else self.shared_q.get(room, 0.0)
        if shared == 0 and self.blockers(step):
            return None
        return decide(shared, at_goal=False)

    def passed(self, step: int) -> None:
        """Our visit at `step` decided without inspecting or ignoring (`PASS`)."""
        self.progress[self.robot] = max(self.progress.get(self.robot, 0), step + 1)

    def act(self, step: int, action: str) -> float:
        """Apply eqs 9-10 for `action` at `step`; our own broadcast counts in the shared Q."""
        room, _ = self.route[step]
        nxt = self.route[step + 1][0] if step + 1 < len(self.route) else None
        value = self.table.update(room, action, nxt)
        if action == INSPECT:
            self.heard_result(room)
        if action in (INSPECT, IGNORE):
            self.heard_q(self.robot, room, value, inspected=action == INSPECT)
        self.progress[self.robot] = max(self.progress.get(self.robot, 0), step + 1)
        return value
