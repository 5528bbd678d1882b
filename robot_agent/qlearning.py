"""The paper's Q-learning rule (eqs 9-11), per robot. Pure: no I/O, no clock.

- eq 9:  gamma = 0.5 / (1 + Frequency(s, a)), where Frequency(s, a) is how many times this robot
  has taken action a in state s *before* this update (the paper leaves it undefined; this is the
  natural reading, see DESIGN.md).
- eq 10: Q(s, a) = R(s, a) + gamma * max_a' Q(s', a'), with s' the next room on the robot's
  route (nothing after the outside: max Q = 0). The max is over this robot's own table, so a
  robot's Q-values do not depend on when other robots' broadcasts happen to arrive.
- eq 11: the decision on reaching a room uses the *shared* Q of that room, the largest Q any
  robot has broadcast for it: 0 -> inspect, > 0 -> ignore (someone already inspected it),
  the goal (outside) -> shutdown.
Rewards (Table 3): inspect 50, ignore 100, shutdown 150.
"""

from __future__ import annotations

from dataclasses import dataclass, field

INSPECT, IGNORE, SHUTDOWN = "inspect", "ignore", "shutdown"
ACTIONS = (INSPECT, IGNORE, SHUTDOWN)
REWARD = {INSPECT: 50.0, IGNORE: 100.0, SHUTDOWN: 150.0}


def gamma(frequency: int) -> float:
    """Eq 9: the learning rate after `frequency` earlier uses of (s, a)."""
    return 0.5 / (1 + frequency)


@dataclass
class QTable:
    """One robot's Q-values and action frequencies (state = room name, the outside included)."""

    q: dict[str, dict[str, float]] = field(default_factory=dict)
    frequency: dict[tuple[str, str], int] = field(default_factory=dict)

    def value(self, state: str, action: str) -> float:
        return self.q.get(state, {}).get(action, 0.0)

    def best(self, state: str | None) -> float:
        """max_a Q(state, a); 0 for no state (after the goal) or an unseen one."""
        if state is None:
            return 0.0
        return max(self.q.get(state, {}).values(), default=0.0)

    def update(self, state: str, action: str, next_state: str | None) -> float:
        """Eqs 9-10 for taking `action` in `state`, the route going on to `next_state`."""
        n = self.frequency.get((state, action), 0)
        value = REWARD[action] + gamma(n) * self.best(next_state)
        self.q.setdefault(state, {})[action] = value
        self.frequency[(state, action)] = n + 1
        return value


def decide(shared_q: float, at_goal: bool) -> str:
    """Eq 11: the action for a room whose shared Q-value is `shared_q`."""
    if at_goal:
        return SHUTDOWN
    return INSPECT if shared_q == 0 else IGNORE
