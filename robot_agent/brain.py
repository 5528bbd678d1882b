"""What a robot knows and how it decides, without any bus: the plan, the others' progress, the
shared Q-values, and the rule that makes "who inspects a room" deterministic.

The rule. Every robot's route is public (it is in the plan), so every visit of a room has a key
(arrival cost, robot id, step). A robot standing in a room that nobody has inspected inspects it
only when no live robot still has an undecided visit of that room with a smaller key; otherwise it
waits for that robot to decide. Ties are therefore broken on travelled cost, then robot id, never
on wall-clock order, and a room is inspected exactly once on a healthy network whatever the
machine's load. Waiting cannot deadlock: a robot only ever waits for visits with smaller keys.
A dead robot is never waited for.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from qlacs_kernel.keys import natural_key
from robot_agent.qlearning import IGNORE, INSPECT, SHUTDOWN, QTable, decide


@dataclass(frozen=True, slots=True)
class Visit:
    robot: str
    step: int
    room: str
    cost: float

    def key(self) -> tuple:
        return (round(self.cost, 9), natural_key(self.robot), self.step)


@dataclass
class Brain:
    """One robot's view of the mission."""

    robot: str
    outside: str
    epoch: int = 0
    routes: dict[str, list[tuple[str, float]]] = field(default_factory=dict)
    progress: dict[str, int] = field(default_factory=dict)  # visits each robot has decided
    dead: set[str] = field(default_factory=set)
    shared_q: dict[str, float] = field(default_factory=dict)
    inspected_by: dict[str, str] = field(default_factory=dict)
    table: QTable = field(default_factory=QTable)
    _visits: dict[str, list[Visit]] = field(default_factory=dict)

    # -- learning what the others do ---------------------------------------------------------

    def set_plan(self, epoch: int, routes: dict[str, list[tuple[str, float]]]) -> bool:
        """Adopt a plan with a larger epoch; returns False for a stale or repeated one."""
        if epoch <= self.epoch:
            return False
        self.epoch = epoch
        self.routes = {r: [(str(room), float(cost)) for room, cost in walk]
                       for r, walk in routes.items()}
        self._visits = {}
        for r, walk in self.routes.items():
            for step, (room, cost) in enumerate(walk):
                self._visits.setdefault(room, []).append(Visit(r, step, room, cost))
        return True

    def heard_progress(self, robot: str, step: int) -> None:
        if step > self.progress.get(robot, 0):
            self.progress[robot] = step

    def heard_q(self, robot: str, room: str, q: float, inspected: bool) -> None:
        """A broadcast Q-value: the shared Q of a room is the largest any robot reported."""
        if q > self.shared_q.get(room, 0.0):
            self.shared_q[room] = q
        if inspected:
            self.inspected_by.setdefault(room, robot)

    def heard_dead(self, robot: str) -> None:
        self.dead.add(robot)

    # -- deciding -----------------------------------------------------------------------------

    @property
    def route(self) -> list[tuple[str, float]]:
        return self.routes.get(self.robot, [])

    def blockers(self, step: int) -> list[Visit]:
        """Undecided visits by live robots that must be decided before ours at `step`."""
        room, cost = self.route[step]
        mine = Visit(self.robot, step, room, cost).key()
        return [v for v in self._visits.get(room, ())
                if v.robot != self.robot and v.robot not in self.dead
                and v.key() < mine and self.progress.get(v.robot, 0) <= v.step]

    def next_action(self, step: int) -> str | None:
        """The action at `step` of our route, or None while another robot must decide first."""
        room, _ = self.route[step]
        if room == self.outside:
            return SHUTDOWN
        shared = self.shared_q.get(room, 0.0)
        if shared == 0 and self.blockers(step):
            return None
        return decide(shared, at_goal=False)

    def act(self, step: int, action: str) -> float:
        """Apply eqs 9-10 for `action` at `step`; our own broadcast counts in the shared Q."""
        room, _ = self.route[step]
        nxt = self.route[step + 1][0] if step + 1 < len(self.route) else None
        value = self.table.update(room, action, nxt)
        if action in (INSPECT, IGNORE):
            self.heard_q(self.robot, room, value, inspected=action == INSPECT)
        self.progress[self.robot] = step + 1
        return value
