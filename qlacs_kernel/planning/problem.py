"""The planning problem, the plan, the ACS parameters, and the reduced matrix the planners share.

Everything here is plain data. A `PlanningProblem` is checked once when it is built, so the
planners can trust it: indices in range, the goal not among the required nodes, and the part of
the matrix the plan can touch (starts, required nodes, goal: the *terminals*) finite, symmetric,
non-negative, with a zero diagonal. The triangle inequality is not checked (O(n^3)); it holds by
contract because `dist` is a shortest-path closure, and the lower bound relies on it.
"""

from __future__ import annotations

import operator
import time
from dataclasses import dataclass

import numpy as np


def _as_index(value: object, n: int, what: str) -> int:
    """Turn an int-like (including numpy integers, excluding bool) into a checked node index."""
    if isinstance(value, bool | np.bool_):
        raise ValueError(f"{what}: a node index must be an integer, got {value!r}")
    try:
        idx = operator.index(value)  # type: ignore[arg-type]
    except TypeError:
        raise ValueError(f"{what}: a node index must be an integer, got {value!r}") from None
    if not 0 <= idx < n:
        raise ValueError(f"{what}: node index {idx} out of range 0..{n - 1}")
    return idx


@dataclass(frozen=True, eq=False)
class PlanningProblem:
    """One planning request over a metric closure.

    dist: (n, n) float64 all-pairs shortest-path costs (metric closure), symmetric, 0 diagonal.
    goal: index of the outside node H; every route ends there.
    starts: start node per robot; robot k stands there at cost 0 (robots may share a start).
    required: nodes every plan must visit (the rooms); never the goal. Duplicates are dropped,
    first occurrence kept.

    `dist` is copied into a read-only float64 array so a caller cannot change a problem after
    it was checked. `eq=False` because comparing numpy arrays with `==` is ambiguous; compare
    problems field by field if needed.
    """

    dist: np.ndarray
    goal: int
    starts: tuple[int, ...]
    required: tuple[int, ...]

    def __post_init__(self) -> None:
        d = np.array(self.dist, dtype=np.float64, copy=True)
        if d.ndim != 2 or d.shape[0] != d.shape[1] or d.shape[0] == 0:
            raise ValueError(f"dist must be a non-empty square matrix, got shape {d.shape}")
        n = d.shape[0]
        d.setflags(write=False)
        goal = _as_index(self.goal, n, "goal")
        starts = tuple(_as_index(s, n, "start") for s in self.starts)
        if not starts:
            raise ValueError("at least one robot (one start) is needed")
        required = tuple(dict.fromkeys(_as_index(r, n, "required") for r in self.required))
        if goal in required:
            raise ValueError(f"the goal {goal} cannot be a required node")
        terms = np.array(sorted({goal, *starts, *required}), dtype=np.intp)
        sub = d[np.ix_(terms, terms)]
        if not np.all(np.isfinite(sub)):
            raise ValueError("dist is not finite between the terminals: a node is unreachable")
        if np.any(sub < 0):
            raise ValueError("dist has negative entries between the terminals")
        if np.any(np.diag(sub) != 0):
            raise ValueError("dist must have a zero diagonal")
        if not np.allclose(sub, sub.T, rtol=1e-9, atol=1e-12):
            raise ValueError("dist must be symmetric")
        object.__setattr__(self, "dist", d)
        object.__setattr__(self, "goal", goal)
        object.__setattr__(self, "starts", starts)
        object.__setattr__(self, "required", required)

    @property
    def n_robots(self) -> int:
        return len(self.starts)

    @property
    def terminals(self) -> tuple[int, ...]:
        """Sorted node indices a plan may need: the starts, the required nodes and the goal."""
        return tuple(sorted({self.goal, *self.starts, *self.required}))


@dataclass(frozen=True)
class PlanResult:
    """A plan: one tour per robot over the closure, with its costs and bound.

    tours[k] = (starts[k], planned visits in order..., goal). costs[k] is the sum of dist along
    tours[k]; makespan = max(costs). iterations counts ACS iterations (for `plan_paper`, summed
    over the robots' independent colonies).
    """

    planner: str
    tours: tuple[tuple[int, ...], ...]
    costs: tuple[float, ...]
    makespan: float
    lower_bound: float
    planning_time_s: float
    iterations: int

    @classmethod
    def of(cls, planner: str, problem: PlanningProblem, tours: tuple[tuple[int, ...], ...],
           lower_bound: float, started: float, iterations: int) -> PlanResult:
        """The result for `tours`, costed on the problem's own matrix; `started` is the
        `time.perf_counter()` the planner began at."""
        costs = tuple(tour_cost(problem.dist, t) for t in tours)
        return cls(planner=planner, tours=tours, costs=costs, makespan=max(costs),
                   lower_bound=lower_bound, planning_time_s=time.perf_counter() - started,
                   iterations=iterations)


@dataclass(frozen=True)
class AcsParams:
    """Ant Colony System parameters; defaults from Dorigo and Gambardella (1997).

    The paper gives no values, so ACS's published defaults are used: m = 10 ants, alpha = 1,
    beta = 2, q0 = 0.9 (probability of the greedy pseudo-random-proportional choice), rho = 0.1
    (global evaporation), xi = 0.1 (local update), tau0 = 1 / (n * L_nn) with L_nn the cost of a
    nearest-neighbour construction and n the number of terminals. q is the constant Q of the
    paper's eq 3 (delta-tau = Q / L). q0 = 0 turns the choice into the paper's eq 5 (the Ant
    System random-proportional rule with roulette-wheel selection, eqs 6-8).

    iterations bounds the run; stall stops it after that many iterations without a better
    best-so-far solution.

    The min-max planner also uses: acs_iterations, the most ACS iterations it runs (at most
    `iterations`, and fewer on large problems; 0 skips the colony) before its ruin-and-
    recreate phase; lns_iterations, the most ruin-and-recreate iterations without a time
    budget (None: 150000 / required nodes, clamped to 100..1000, so the work grows about
    linearly with the mine); lns_stall, the iterations without a better plan that end that
    phase (ten times as many under a budget, which otherwise runs until it is spent);
    ruin_min..ruin_max, how many visits one ruin removes; noise, the randomisation of
    insertion costs (0: none); accept, the threshold, as a fraction of the best makespan,
    within which a worse plan is still taken as the current one (it shrinks linearly to 0
    over the phase).
    """

    ants: int = 10
    alpha: float = 1.0
    beta: float = 2.0
    q0: float = 0.9
    rho: float = 0.1
    xi: float = 0.1
    q: float = 1.0
    iterations: int = 200
    stall: int = 50
    tau0: float | None = None
    acs_iterations: int = 10
    lns_iterations: int | None = None
    lns_stall: int = 300
    ruin_min: int = 3
    ruin_max: int = 25
    noise: float = 0.2
    accept: float = 0.005

    def __post_init__(self) -> None:
        if self.ants < 1:
            raise ValueError("ants must be >= 1")
        if self.iterations < 1 or self.stall < 1:
            raise ValueError("iterations and stall must be >= 1")
        if not 0.0 <= self.q0 <= 1.0:
            raise ValueError("q0 must be in [0, 1]")
        if not 0.0 < self.rho <= 1.0:
            raise ValueError("rho must be in (0, 1]")
        if not 0.0 <= self.xi <= 1.0:
            raise ValueError("xi must be in [0, 1]")
        if self.alpha < 0 or self.beta < 0:
            raise ValueError("alpha and beta must be >= 0")
        if not self.q > 0:
            raise ValueError("q must be > 0")
        if self.acs_iterations < 0 or self.lns_stall < 1:
            raise ValueError("acs_iterations must be >= 0 and lns_stall >= 1")
        if self.lns_iterations is not None and self.lns_iterations < 0:
            raise ValueError("lns_iterations must be >= 0 (or None)")
        if not 1 <= self.ruin_min <= self.ruin_max:
            raise ValueError("need 1 <= ruin_min <= ruin_max")
        if self.noise < 0 or self.accept < 0:
            raise ValueError("noise and accept must be >= 0")
        if self.tau0 is not None and not self.tau0 > 0:
            raise ValueError("tau0 must be > 0 (or None)")


def tour_cost(dist: np.ndarray, tour: tuple[int, ...] | list[int] | np.ndarray) -> float:
    """Sum of dist along consecutive entries of a tour (the start costs nothing to reach)."""
    t = np.asarray(tour, dtype=np.intp)
    if t.size < 2:
        return 0.0
    return float(sum(float(dist[a, b]) for a, b in zip(t[:-1].tolist(), t[1:].tolist())))


@dataclass(frozen=True, eq=False)
class Reduced:
    """The problem restricted to its terminals, in local indices 0..n-1.

    Planning on the terminal submatrix keeps the ants' arrays small when the closure also holds
    corridor nodes nobody needs to visit; by the triangle inequality skipping them loses nothing.
    """

    nodes: np.ndarray  # local index -> original index
    D: np.ndarray  # (n, n) submatrix
    goal: int
    starts: np.ndarray  # (m,) local indices
    pool: np.ndarray  # (n,) bool: required nodes no robot starts on (left to distribute)

    @property
    def n(self) -> int:
        return int(self.D.shape[0])

    def to_tour(self, path: np.ndarray | list[int]) -> tuple[int, ...]:
        return tuple(int(self.nodes[i]) for i in path)


def reduce_problem(problem: PlanningProblem, exclude: tuple[int, ...] | None = None) -> Reduced:
    """Restrict to the terminals; `exclude` (original indices) is removed from the pool.

    By default every start is excluded: a start counts as visited by whoever stands there.
    """
    nodes = np.array(problem.terminals, dtype=np.intp)
    local = {int(v): i for i, v in enumerate(nodes)}
    D = np.ascontiguousarray(problem.dist[np.ix_(nodes, nodes)])
    starts = np.array([local[s] for s in problem.starts], dtype=np.intp)
    pool = np.zeros(len(nodes), dtype=bool)
    pool[[local[r] for r in problem.required]] = True
    skip = problem.starts if exclude is None else exclude
    for s in skip:
        if s in local:
            pool[local[s]] = False
    return Reduced(nodes=nodes, D=D, goal=local[problem.goal], starts=starts, pool=pool)
