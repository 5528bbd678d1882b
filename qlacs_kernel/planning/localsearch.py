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


def _best_move(
    D: np.ndarray, paths: list[np.ndarray], costs: np.ndarray, eps: float, polish: bool,
    near: _Near | None = None, quiet: _Quiet | None = None,
) -> tuple[int, int, int, tuple] | None:
    """The move to make next, as (donor, receiver, position in receiver, move), or None.

    Donors are the critical routes, each scored against every other route (with candidate
    lists, every other route near it). With polish, when no critical route can improve, the
    other routes are tried as donors too, longest first, each against the routes no longer
    than itself (the pair criterion needs the donor to be the longer one); this lowers the
    shorter routes once the makespan is stuck. `quiet` skips donors whose moves were scored
    to nothing and whose routes and receivers have not changed since.
    """
    m = len(paths)
    top = float(costs.max())
    order = np.argsort(-costs, kind="stable").tolist()
    critical = [a for a in order if costs[a] >= top - eps]
    best: tuple[float, float, int, int, int, tuple] | None = None
    if near is not None:
        near.refresh(paths)

    def score(a: int, ids: list[int]) -> None:
        nonlocal best
        sig = quiet.signature(a, ids) if quiet is not None else None
        if sig is not None and quiet.known(a, sig):
            return
        oth = Others(D, paths, costs, ids)
        found = False
        for hi, lo, x, mv in _moves(D, paths[a], float(costs[a]), oth, eps, near):
            found = True
            if best is None or _lex_better((hi, lo), (best[0], best[1]), eps):
                b, y = oth.locate(x)
                best = (hi, lo, a, b, y, mv)
        if not found and sig is not None:
            quiet.note(a, sig)

    for a in critical:
        score(a, _receivers(a, paths, m, near, [b for b in range(m) if b != a]))
    if best is None and polish:
        for a in order[len(critical) :]:
            ok = [b for b in range(m) if b != a and costs[b] <= costs[a] + eps]
            if not ok:
                continue
            score(a, _receivers(a, paths, m, near, ok))
            if best is not None:
                break
    return None if best is None else best[2:]


def local_search(
    D: np.ndarray,
    paths: list[np.ndarray],
    eps: float,
    *,
    polish: bool = False,
    dirty: Iterable[int] | None = None,
    stop: Callable[[], bool] | None = None,
    knn: np.ndarray | None = None,
) -> list[np.ndarray]:
    """Improve a set of routes for min-max until no move helps.

    Rounds of: make every route 2-opt / Or-opt optimal, then apply the best move out of a
    critical route into any other route as long as one improves (relocation and swaps already
    insert at the best place, so the routes are not re-optimised after each move). The search
    ends when a round's inter-route phase finds nothing and the intra-route phase then changes
    nothing. polish=True also improves the non-critical routes (see `_best_move`); it is used
    once on the final plan, where it shortens the walks of the robots that finish early.

    dirty: the routes to re-optimise first (default all; the others are known to be 2-opt and
    Or-opt optimal). stop: polled between moves; when it returns True the routes are returned
    as they are (every intermediate state is a valid plan). knn: candidate lists, (n, k)
    nearest required nodes of every node; moves out of a route are then scored only into the
    routes holding a neighbour of one of its visits.
    """
    m = len(paths)
    todo = range(m) if dirty is None else sorted(set(dirty))
    paths = list(paths)
    for r in todo:
        paths[r] = optimize_route(D, paths[r], eps)
    if m < 2:
        return paths
    near = None if knn is None else _Near(knn, D.shape[0])
    costs = np.array([path_cost(D, p) for p in paths])
    cap = 50 * (sum(len(p) for p in paths) + m)
    moves = 0
    quiet = _Quiet(m)
    while moves < cap:
        touched: set[int] = set()
        while moves < cap:
            if stop is not None and stop():
                return paths
            found = _best_move(D, paths, costs, eps, polish, near, quiet)
            if found is None:
                break
            a, b, y, mv = found
            paths[a], paths[b] = apply_move(paths[a], paths[b], mv, y)
            costs[a], costs[b] = path_cost(D, paths[a]), path_cost(D, paths[b])
            quiet.touch(a)
            quiet.touch(b)
            touched.update((a, b))
            moves += 1
        changed = False
        for r in sorted(touched):
            q = optimize_route(D, paths[r], eps)
            c = path_cost(D, q)
            if c < costs[r] - eps:
                paths[r], costs[r], changed = q, c, True
                quiet.touch(r)
        if not changed:
            break
    return paths
