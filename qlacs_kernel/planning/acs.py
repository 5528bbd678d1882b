"""Ant Colony System machinery shared by both planners: the paper's eqs 2-8 plus ACS's rules.

- eq 2: eta = 1 / D (`heuristic`).
- eq 5: P(i, j) = tau^alpha eta^beta / sum over feasible j' (`transition_probabilities`).
- eqs 6-8: roulette wheel over the cumulative probabilities (`select_next`).
- ACS pseudo-random proportional rule: with probability q0 take the argmax of tau^alpha eta^beta
  instead of spinning the wheel; q0 = 0 is exactly eq 5 (`select_next`).
- ACS local update tau = (1 - xi) tau + xi tau0 after each step (`Pheromone.local`).
- eq 4 as a global update on given edges: tau = (1 - rho) tau + delta (`Pheromone.deposit`);
  the caller chooses delta (eq 3's Q / L for the paper planner).

Ants are built in parallel, one step for every ant at a time, as in Dorigo and Gambardella's ACS
description; this is what lets the choice of the next node be vectorised over ants and
candidates (no Python loop over candidates). The same constructor builds one route (the paper
planner) or m routes at once (min-max): at each step every ant extends its route whose
completion cost (cost so far plus the way out to the goal) is currently smallest.
"""

from __future__ import annotations

import numpy as np

# Added to every eq-5 numerator: keeps a feasible node choosable even if its weight underflows
# (the choice then becomes uniform), and is far below any real weight otherwise.
TINY = 1e-300


def heuristic(D: np.ndarray) -> np.ndarray:
    """eta = 1 / D (eq 2), with the diagonal 0 (never a candidate).

    A zero distance between two distinct nodes (zero-cost door) would divide by zero; it is
    replaced by a floor a thousand times below the smallest positive distance, so such a
    neighbour is strongly preferred but the numbers stay finite.
    """
    n = D.shape[0]
    off = ~np.eye(n, dtype=bool)
    pos = D[off & (D > 0)]
    floor = float(pos.min()) * 1e-3 if pos.size else 1.0
    eta = 1.0 / np.maximum(D, floor)
    np.fill_diagonal(eta, 0.0)
    return eta


def transition_probabilities(
    tau_rows: np.ndarray, eta_beta_rows: np.ndarray, feasible: np.ndarray, alpha: float
) -> np.ndarray:
    """Eq 5 for a batch of ants: row a gives P(cur_a, j) over the feasible nodes j, 0 elsewhere.

    tau_rows, eta_beta_rows: (A, n) rows of tau and of eta**beta at each ant's current node.
    If every feasible weight underflows to 0 the row falls back to uniform over the feasible
    nodes, so an ant can always move.
    """
    t = tau_rows if alpha == 1.0 else np.power(tau_rows, alpha)
    w = np.where(feasible, t * eta_beta_rows, 0.0)
    total = w.sum(axis=1, keepdims=True)
    probs = np.divide(w, total, out=np.zeros_like(w), where=total > 0)
    bad = (total[:, 0] <= 0) & feasible.any(axis=1)
    if bad.any():
        f = feasible[bad].astype(np.float64)
        probs[bad] = f / f.sum(axis=1, keepdims=True)
    return probs


def _choose(weights: np.ndarray, greedy: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Core of the choice rule for a batch of ants, given their draws.

    weights: (A, n) eq-5 numerators (or probabilities: the wheel is scale-free per row), 0 on
    infeasible nodes. greedy[a]: take the argmax. Otherwise the roulette wheel: cumulative
    weights (eq 6), threshold u[a] times the row total, the first node whose cumulative weight
    exceeds it (fitness-proportional selection, eqs 7-8). The threshold is below the row total,
    so the wheel never runs off its end, and a node with weight 0 is never chosen. The wheel is
    spun only for the ants that need it (about one in ten with q0 = 0.9).
    """
    pick = weights.argmax(axis=1)
    if greedy.all():
        return pick
    spin = (~greedy).nonzero()[0]
    if spin.size <= 4:  # the usual case with q0 = 0.9: cheaper one row at a time
        for a in spin.tolist():
            cum = weights[a].cumsum()  # eq 6
            if cum[-1] > 0:
                pick[a] = cum.searchsorted(u[a] * cum[-1], side="right")
        return pick
    cum = np.cumsum(weights[spin], axis=1)  # eq 6, all spinning ants at once
    total = cum[:, -1]
    hit = np.argmax(cum > (u[spin] * total)[:, None], axis=1)
    pick[spin] = np.where(total > 0, hit, pick[spin])
    return pick


def select_next(probs: np.ndarray, q0: float, rng: np.random.Generator | None) -> np.ndarray:
    """Pick one node per ant: greedy with probability q0, else the roulette wheel (eqs 6-8).

    Two draws per ant (greedy or not, wheel position), taken whatever q0 is, so the random
    stream does not depend on the branch. rng=None means purely greedy. `construct` uses the
    same `_choose` on draws it takes once per iteration in the same order.
    """
    if rng is None:
        return np.argmax(probs, axis=1)
    a = probs.shape[0]
    greedy = rng.random(a) < q0
    u = rng.random(a)
    return _choose(probs, greedy, u)


class Pheromone:
    """The pheromone matrix tau and, kept in step with it, the eq-5 numerators
    weight = tau^alpha eta^beta + TINY, so that an ant's step reads one row instead of
    recomputing it. tau stays symmetric; every update touches both (i, j) and (j, i).
    """

    def __init__(self, eta_beta: np.ndarray, tau0: float, alpha: float) -> None:
        self.n = eta_beta.shape[0]
        self.eta_beta = eta_beta
        self.alpha = alpha
        self.tau0 = tau0
        self.tau = np.full(eta_beta.shape, float(tau0))
        self.weight = self._numerator(self.tau, eta_beta)
        self._flat_tau = self.tau.reshape(-1)
        self._flat_w = self.weight.reshape(-1)
        self._flat_eb = eta_beta.reshape(-1)

    def _numerator(self, tau: np.ndarray, eb: np.ndarray) -> np.ndarray:
        t = tau if self.alpha == 1.0 else np.power(tau, self.alpha)
        return t * eb + TINY

    def _set(self, a: np.ndarray, b: np.ndarray, v: np.ndarray) -> None:
        """tau at flat indices a (and their transposes b) := v, numerators refreshed."""
        self._flat_tau[a] = v
        self._flat_tau[b] = v
        wv = self._numerator(v, self._flat_eb[a])
        self._flat_w[a] = wv
        self._flat_w[b] = wv

    def local(self, i: np.ndarray, j: np.ndarray, powers: np.ndarray) -> None:
        """ACS local update on edges (i, j) crossed in one parallel step (no self-loops).

        One edge may be crossed by c ants in the same step; applying the rule c times gives
        tau0 + (tau - tau0)(1 - xi)^c, what sequential ants would have produced.
        powers[c] = (1 - xi)^c. Edge (i, j) has flat index i*n + j; min(i*n + j, j*n + i)
        names it whichever way it was crossed.
        """
        n = self.n
        a = i * n
        a += j
        b = j * n
        b += i
        ids = np.minimum(a, b)
        if ids.size <= 64:
            counts = (ids[:, None] == ids).sum(axis=1)
        else:  # a pairwise comparison would be quadratic in the number of ants
            _, inv, cnt = np.unique(ids, return_inverse=True, return_counts=True)
            counts = cnt[inv]
        v = self._flat_tau[a]
        v -= self.tau0
        v *= powers[counts]
        v += self.tau0
        self._set(a, b, v)

    def local_general(self, i: np.ndarray, j: np.ndarray, xi: float) -> None:
        """`local` for arbitrary edges: self-loops (a robot whose start is the goal) skipped."""
        keep = i != j
        if keep.any():
            self.local(i[keep], j[keep], (1.0 - xi) ** np.arange(int(keep.sum()) + 1))

    def deposit(self, i: np.ndarray, j: np.ndarray, rho: float, delta: float) -> None:
        """Eq 4 on the given edges, each once: tau = (1 - rho) tau + delta.

        Only the edges of the best-so-far solution are passed, as in ACS: evaporating every
        edge (Ant System) would push the untried edges below tau0 and stall the search.
        """
        keep = i != j
        if not keep.any():
            return
        n = self.n
        ids = np.unique(np.minimum(i[keep], j[keep]) * n + np.maximum(i[keep], j[keep]))
        lo, hi = np.divmod(ids, n)
        a, b = lo * n + hi, hi * n + lo
        v = (1.0 - rho) * self._flat_tau[a] + delta
        self._set(a, b, v)


def path_edges(paths: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """All consecutive pairs of the given paths, as two index arrays."""
    if not paths:
        return np.empty(0, np.intp), np.empty(0, np.intp)
    a = np.concatenate([p[:-1] for p in paths])
    b = np.concatenate([p[1:] for p in paths])
    return a, b


def construct(
    D: np.ndarray,
    pher: Pheromone,
    starts: np.ndarray,
    pool: np.ndarray,
    goal: int,
    n_ants: int,
    q0: float,
    rng: np.random.Generator | None,
    *,
    xi: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Build n_ants solutions in parallel; each distributes every pool node over the m routes.

    At each step each ant extends the route with the smallest completion cost (cost so far plus
    D[last, goal]; ties to the lowest robot index), choosing the next node with the rule of
    `select_next` on the eq-5 numerators. With one start this is the ordinary single-tour ACS
    construction. With rng=None every choice is greedy (a nearest-neighbour build when tau is
    uniform). If xi > 0 the ACS local update follows every step and the final legs to the goal.

    Returns (nodes, robots, costs): nodes[a, s] is the node ant a added at step s to route
    robots[a, s]; costs[a, k] is route k's full cost, goal leg included.
    """
    a_n = n_ants
    m = len(starts)
    steps = int(pool.sum())
    ar = np.arange(a_n)
    last = np.tile(np.asarray(starts, dtype=np.intp), (a_n, 1))
    cost = np.zeros((a_n, m))
    to_goal = D[:, goal]
    comp = to_goal[last]  # completion cost of every route: cost so far + way out
    feasible = np.tile(pool.astype(np.float64), (a_n, 1))
    nodes = np.empty((a_n, steps), dtype=np.intp)
    robots = np.zeros((a_n, steps), dtype=np.intp)
    powers = (1.0 - xi) ** np.arange(a_n + 1)
    draws = rng.random((steps, 2, a_n)) if rng is not None else None
    weight = pher.weight
    k = robots[:, 0]
    cur = last[:, 0]
    w = np.empty((a_n, D.shape[0]))
    for step in range(steps):
        if m > 1:
            k = comp.argmin(axis=1)
            cur = last[ar, k]
        np.multiply(weight[cur], feasible, out=w)
        if draws is None:
            nxt = w.argmax(axis=1)
        else:
            nxt = _choose(w, draws[step, 0] < q0, draws[step, 1])
        if xi > 0:
            pher.local(cur, nxt, powers)
        feasible[ar, nxt] = 0.0
        nodes[:, step] = nxt
        if m > 1:
            c = cost[ar, k] + D[cur, nxt]
            cost[ar, k] = c
            comp[ar, k] = c + to_goal[nxt]
            last[ar, k] = nxt
            robots[:, step] = k
        else:
            cost[:, 0] += D[cur, nxt]
            last[:, 0] = nxt
            cur = nxt
    cost += to_goal[last]
    if xi > 0:
        flat = last.ravel()
        pher.local_general(flat, np.full_like(flat, goal), xi)
    return nodes, robots, cost


def ant_paths(
    nodes: np.ndarray, robots: np.ndarray, ant: int, starts: np.ndarray, goal: int
) -> list[np.ndarray]:
    """Full paths (start, visits..., goal) of one ant's routes."""
    m = len(starts)
    seq = nodes[ant]
    who = robots[ant]
    return [
        np.concatenate(([starts[k]], seq[who == k], [goal])).astype(np.intp) for k in range(m)
    ]


def sorted_key(costs: np.ndarray | list[float]) -> np.ndarray:
    """Route costs sorted from the largest down: the min-max objective, compared lexicographically.

    Lexicographic order on this vector first minimises the makespan, then the second-longest
    route, and so on; it is a strict order, so any move that lowers it keeps the search finite.
    """
    return np.sort(np.asarray(costs, dtype=np.float64))[::-1]


def lex_less(x: np.ndarray, y: np.ndarray, eps: float) -> bool:
    """x < y lexicographically, entries within eps counting as equal."""
    for a, b in zip(x.tolist(), y.tolist()):
        if a < b - eps:
            return True
        if a > b + eps:
            return False
    return False


def best_ant(costs: np.ndarray) -> int:
    """Index of the ant whose sorted cost vector is lexicographically smallest (ties: lowest)."""
    keys = -np.sort(-costs, axis=1)  # descending per ant
    order = np.lexsort(keys.T[::-1])
    return int(order[0])
