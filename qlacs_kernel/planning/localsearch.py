"""Local search for multi-depot min-max open routes over a metric closure.

A route is a path array (start, visits..., goal); start and goal never move. Moves:

- within a route: 2-opt (reverse a stretch of visits) and Or-opt (move a run of 1-3 visits
  elsewhere in the route, either way round), best improvement, until neither helps;
- between routes, from a donor A to a receiver B: relocate a run of 1-3 visits from A into B
  (either orientation), swap one visit of A with one of B, and 2-opt* (A keeps its head and
  takes B's tail, B keeps its head and takes A's tail; valid because every route ends at the
  same goal). The donor is a critical route (cost within eps of the makespan) and B any other;
  in the final polish, once no critical move is left, shorter routes donate too, each to the
  routes no longer than itself.

Every candidate move of a kind, into every receiver, is scored at once with numpy broadcasting.
A move between A and B is accepted when it lowers the pair (max, min) of their costs
lexicographically (the donor is always the longer of the two); because the other routes do not
change, that is the same as lowering the whole cost vector sorted from the largest down
(`acs.sorted_key`): the makespan first, then the next-longest route. The order is strict, so
the search ends; a move cap guards against float noise anyway.

The moves within a route are in `intraroute`, the scoring of the moves between routes in
`interroute`; this module chooses which move to make next and drives the rounds.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from .interroute import Others, apply_move, critical_moves, granular_moves
from .intraroute import optimize_route, path_cost


def _lex_better(x: tuple[float, float], y: tuple[float, float], eps: float) -> bool:
    if x[0] < y[0] - eps:
        return True
    return x[0] <= y[0] + eps and x[1] < y[1] - eps


def _receivers(a: int, paths: list[np.ndarray], m: int, near: _Near | None,
               ok: list[int]) -> list[int]:
    """The routes worth scoring moves from donor a into: all of `ok`, or with candidate lists
    only those holding one of the k nearest neighbours of a visit of a (all of `ok` if none)."""
    if near is None or len(ok) <= 2:
        return ok
    visits = paths[a][1:-1]
    if visits.size == 0:
        return ok
    owners = near.owner[near.knn[visits].ravel()]
    hit = np.zeros(m, dtype=bool)
    hit[owners[owners >= 0]] = True
    ids = [b for b in ok if hit[b]]
    return ids or ok


class _Near:
    """Candidate lists for the inter-route moves: knn[v] are v's nearest required nodes, and
    owner[v] the route currently holding v (-1 for nodes no route visits)."""

    def __init__(self, knn: np.ndarray, n: int) -> None:
        self.knn = knn
        self.owner = np.full(n, -1, dtype=np.intp)

    def refresh(self, paths: list[np.ndarray]) -> None:
        self.owner[:] = -1
        for k, p in enumerate(paths):
            self.owner[p[1:-1]] = k

    def moved(self, paths: list[np.ndarray], a: int, b: int) -> None:
        """After a move between routes a and b: the visits it moved changed hands, no other."""
        self.owner[paths[a][1:-1]] = a
        self.owner[paths[b][1:-1]] = b


def _moves(D: np.ndarray, pa: np.ndarray, ca: float, oth: Others, eps: float,
           near: _Near | None) -> list[tuple[float, float, int, tuple]]:
    if near is None:
        return critical_moves(D, pa, ca, oth, eps)
    return granular_moves(D, pa, ca, oth, eps, near.knn)


class _Quiet:
    """Donors known to have no improving move, each with what that depended on: its route's
    version and its receivers' (a move's score depends only on the donor's route and the
    receivers' routes). A donor whose signature is unchanged is skipped: the same moves would
    be scored to the same nothing, so the search makes the very same moves, only without
    scoring again the routes a move did not touch (the polish of a 64-route plan spent 90 %
    of its time so; issue 16)."""

    def __init__(self, m: int) -> None:
        self.version = [0] * m  # bumped whenever a route changes
        self._none: dict[int, tuple] = {}  # donor -> signature when it had no move

    def touch(self, r: int) -> None:
        self.version[r] += 1

    def signature(self, a: int, ids: list[int]) -> tuple:
        return (self.version[a], tuple(ids), tuple(self.version[b] for b in ids))

    def known(self, a: int, sig: tuple) -> bool:
        return self._none.get(a) == sig

    def note(self, a: int, sig: tuple) -> None:
        self._none[a] = sig


class _Routes:
    """The routes under search, their costs, and what follows each move: the candidate lists'
    owners, the quiet donors' versions, the routes touched and the moves made."""

    def __init__(self, D: np.ndarray, paths: list[np.ndarray], near: _Near | None) -> None:
        self.D, self.paths, self.near = D, paths, near
        self.costs = np.array([path_cost(D, p) for p in paths])
        self.quiet = _Quiet(len(paths))
        self.touched: set[int] = set()
        self.moves = 0
        if near is not None:
            near.refresh(paths)

    def make(self, a: int, b: int, y: int, mv: tuple) -> None:
        paths, costs = self.paths, self.costs
        paths[a], paths[b] = apply_move(paths[a], paths[b], mv, y)
        costs[a], costs[b] = path_cost(self.D, paths[a]), path_cost(self.D, paths[b])
        if self.near is not None:
            self.near.moved(paths, a, b)
        self.quiet.touch(a)
        self.quiet.touch(b)
        self.touched.update((a, b))
        self.moves += 1

    def donor_move(self, a: int, ids: list[int],
                   eps: float) -> tuple[float, float, int, int, tuple] | None:
        """Donor a's best move into the routes `ids`, as (max, min, receiver, position in the
        receiver, move), or None; skipped when a and `ids` are as they were the last time it
        found nothing."""
        quiet = self.quiet
        sig = quiet.signature(a, ids)
        if quiet.known(a, sig):
            return None
        oth = Others(self.D, self.paths, self.costs, ids)
        best: tuple[float, float, int, int, tuple] | None = None
        for hi, lo, x, mv in _moves(self.D, self.paths[a], float(self.costs[a]), oth, eps,
                                    self.near):
            if best is None or _lex_better((hi, lo), (best[0], best[1]), eps):
                b, y = oth.locate(x)
                best = (hi, lo, b, y, mv)
        if best is None:
            quiet.note(a, sig)
        return best


def _best_move(rs: _Routes, eps: float) -> tuple[int, int, int, tuple] | None:
    """The best move out of a critical route (cost within eps of the makespan), as (donor,
    receiver, position in receiver, move), or None. Each critical route is scored against
    every other route (with candidate lists, every other route near it)."""
    costs, m = rs.costs, len(rs.paths)
    top = float(costs.max())
    critical = [a for a in np.argsort(-costs, kind="stable").tolist()
                if costs[a] >= top - eps]
    best: tuple[float, float, int, int, int, tuple] | None = None
    for a in critical:
        ids = _receivers(a, rs.paths, m, rs.near, [b for b in range(m) if b != a])
        found = rs.donor_move(a, ids, eps)
        if found is not None and (best is None or _lex_better(found[:2], best[:2], eps)):
            best = (found[0], found[1], a, *found[2:])
    return None if best is None else best[2:]


def _critical_moves(rs: _Routes, eps: float, cap: int) -> None:
    while rs.moves < cap and (found := _best_move(rs, eps)) is not None:
        rs.make(*found)


def _polish_pass(rs: _Routes, eps: float, cap: int, stop: Callable[[], bool] | None,
                 bound: float) -> bool:
    """Once no critical route can improve: every other route, longest first, donates to the
    routes no longer than itself (the pair criterion needs the donor to be the longer one),
    its best move each time until it has none, and then the critical routes make the moves
    that opened for them (unless the makespan is at `bound`, below which it cannot go); this
    lowers the shorter routes once the makespan is stuck. Returns False when `stop` said to
    stop.

    Each donor is drained before the next is scored, so a move costs about one scoring, not
    one for every longer donor whose receivers it touched (issue 16: the 64-route polish of a
    1,000-room plan scored ~10 donors per move and took 90 % of the plan's time)."""
    costs, m = rs.costs, len(rs.paths)
    top = float(costs.max())
    for a in np.argsort(-costs, kind="stable").tolist():
        if costs[a] >= top - eps:
            continue  # critical: `_best_move`'s
        made = rs.moves
        while rs.moves < cap:
            if stop is not None and stop():
                return False
            ok = [b for b in range(m) if b != a and costs[b] <= costs[a] + eps]
            if not ok:
                break
            found = rs.donor_move(a, _receivers(a, rs.paths, m, rs.near, ok), eps)
            if found is None:
                break
            rs.make(a, *found[2:])
        if rs.moves > made and top > bound + eps:
            _critical_moves(rs, eps, cap)
            top = float(costs.max())
    return True


def local_search(
    D: np.ndarray,
    paths: list[np.ndarray],
    eps: float,
    *,
    polish: bool = False,
    dirty: Iterable[int] | None = None,
    stop: Callable[[], bool] | None = None,
    knn: np.ndarray | None = None,
    bound: float = 0.0,
) -> list[np.ndarray]:
    """Improve a set of routes for min-max until no move helps.

    Rounds of: make every route 2-opt / Or-opt optimal, then apply the best move out of a
    critical route into any other route as long as one improves (relocation and swaps already
    insert at the best place, so the routes are not re-optimised after each move). The search
    ends when a round's inter-route phase finds nothing and the intra-route phase then changes
    nothing. polish=True also improves the non-critical routes (see `_polish_pass`); it is
    used once on the final plan, where it shortens the walks of the robots that finish early.

    dirty: the routes to re-optimise first (default all; the others are known to be 2-opt and
    Or-opt optimal). stop: polled between moves; when it returns True the routes are returned
    as they are (every intermediate state is a valid plan). knn: candidate lists, (n, k)
    nearest required nodes of every node; moves out of a route are then scored only into the
    routes holding a neighbour of one of its visits. bound: a lower bound on the makespan.
    """
    m = len(paths)
    todo = range(m) if dirty is None else sorted(set(dirty))
    paths = list(paths)
    for r in todo:
        paths[r] = optimize_route(D, paths[r], eps)
    if m < 2:
        return paths
    rs = _Routes(D, paths, None if knn is None else _Near(knn, D.shape[0]))
    cap = 50 * (sum(len(p) for p in paths) + m)
    while rs.moves < cap:
        rs.touched = set()
        while rs.moves < cap:
            if stop is not None and stop():
                return paths
            found = _best_move(rs, eps)
            if found is not None:
                rs.make(*found)
                continue
            if not polish:
                break
            before = rs.moves
            if not _polish_pass(rs, eps, cap, stop, bound):
                return paths
            if rs.moves == before:
                break
        changed = False
        for r in sorted(rs.touched):
            q = optimize_route(D, paths[r], eps)
            c = path_cost(D, q)
            if c < rs.costs[r] - eps:
                paths[r], rs.costs[r], changed = q, c, True
                rs.quiet.touch(r)
        if not changed:
            break
    return paths
