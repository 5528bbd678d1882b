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
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

MAX_SEG = 3


def path_cost(D: np.ndarray, path: np.ndarray) -> float:
    return float(D[path[:-1], path[1:]].sum()) if len(path) > 1 else 0.0


def _sub(D: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """D[rows][:, cols]: two contiguous takes are much faster than one 2-D fancy gather, and
    every move below is then scored from slices of this block instead of further gathers."""
    return D.take(rows, axis=0).take(cols, axis=1)


def two_opt(D: np.ndarray, path: np.ndarray, eps: float) -> tuple[np.ndarray, bool]:
    """Best-improvement 2-opt on an open path with fixed ends; returns (path, improved)."""
    improved = False
    while len(path) >= 4:  # at least two visits
        M = _sub(D, path, path)
        w = np.diagonal(M, 1)
        delta = M[:-1, :-1] + M[1:, 1:] - w[:, None] - w[None, :]
        delta = np.triu(delta, k=2)  # edges t1 < t2 - 1; reversing path[t1+1 .. t2]
        idx = int(np.argmin(delta))
        if delta.flat[idx] >= -eps:
            break
        t1, t2 = divmod(idx, delta.shape[1])
        path = np.concatenate((path[: t1 + 1], path[t1 + 1 : t2 + 1][::-1], path[t2 + 1 :]))
        improved = True
    return path, improved


def _move_segment(path: np.ndarray, i: int, s: int, t: int, rev: bool) -> np.ndarray:
    """Move path[i:i+s] to sit after path[t] (t an edge index of the original path)."""
    seg = path[i : i + s]
    if rev:
        seg = seg[::-1]
    rest = np.concatenate((path[:i], path[i + s :]))
    pos = t if t < i else t - s
    return np.concatenate((rest[: pos + 1], seg, rest[pos + 1 :]))


def or_opt(D: np.ndarray, path: np.ndarray, eps: float) -> tuple[np.ndarray, bool]:
    """Best-improvement Or-opt (runs of 1-3 visits, both orientations); (path, improved).

    Run s starting at position i (visits i..i+s-1) goes between path[t] and path[t+1], for
    every edge t that does not touch the run.
    """
    improved = False
    while True:
        nv = len(path) - 2
        M = _sub(D, path, path)
        w = np.diagonal(M, 1)
        t = np.arange(nv + 1)
        best = (-eps, None)
        for s in range(1, min(MAX_SEG, nv - 1) + 1):
            i = np.arange(1, nv - s + 2)
            gain = w[i - 1] + w[i + s - 1] - np.diagonal(M, s + 1)
            first_l, first_r = M[1 : nv - s + 2, :-1], M[1 : nv - s + 2, 1:]
            last_l, last_r = M[s : nv + 1, :-1], M[s : nv + 1, 1:]
            fwd = first_l + last_r
            rev = last_l + first_r
            delta = np.minimum(fwd, rev) - w[None, :] - gain[:, None]
            bad = (t[None, :] >= (i - 1)[:, None]) & (t[None, :] <= (i + s - 1)[:, None])
            delta[bad] = np.inf
            idx = int(np.argmin(delta))
            r, c = divmod(idx, delta.shape[1])
            if delta[r, c] < best[0]:
                best = (float(delta[r, c]), (int(i[r]), s, int(c), bool(rev[r, c] < fwd[r, c])))
        if best[1] is None:
            return path, improved
        path = _move_segment(path, *best[1])
        improved = True


def optimize_route(D: np.ndarray, path: np.ndarray, eps: float) -> np.ndarray:
    """Alternate 2-opt and Or-opt until neither improves the route."""
    for _ in range(10 * len(path) + 10):
        path, a = two_opt(D, path, eps)
        path, b = or_opt(D, path, eps)
        if not (a or b):
            break
    return path


def _pick(
    new_a: np.ndarray, new_b: np.ndarray, ca: float, cb: np.ndarray, eps: float
) -> tuple[float, float, int] | None:
    """Lexicographically best (max, min) among improving candidates, with its flat index.

    new_a and new_b broadcast against each other to the candidate grid; cb (the receiving
    route's old cost) broadcasts along the last axis. A candidate improves when its (max, min)
    is lexicographically below the pair's old (ca, cb); A is critical, so ca >= cb up to eps.
    Fast path: if the smallest new max is clearly below ca, every candidate tying with it
    improves, and only those few need their min computed.
    """
    hi = np.maximum(new_a, new_b)
    top = float(hi.min())
    if top > ca + eps:
        return None
    if top < ca - eps:
        tie = np.flatnonzero(hi <= top + eps)
    else:  # the best new max equals ca: only a lower min improves
        lo = np.minimum(new_a, new_b)
        tie = np.flatnonzero((hi <= ca + eps) & (lo < cb - eps))
        if tie.size == 0:
            return None
    shape = hi.shape
    r, c = np.unravel_index(tie, shape)
    na = np.broadcast_to(new_a, shape)[r, c]
    nb = np.broadcast_to(new_b, shape)[r, c]
    lows = np.minimum(na, nb)
    k = int(np.argmin(lows))
    return float(max(na[k], nb[k])), float(lows[k]), int(tie[k])


class _Others:
    """The receiving routes laid end to end, with per-position bookkeeping, so that one matrix
    per move kind scores the moves from the donor into every receiver at once.

    Position x of P belongs to route `route[x]`; edge x joins P[x] and P[x+1] and is real only
    inside a route (`edge_ok`). Masks are folded into the per-position terms as +inf, so the
    candidate grids need no separate masking pass.
    """

    def __init__(
        self, D: np.ndarray, paths: list[np.ndarray], costs: np.ndarray, ids: list[int]
    ) -> None:
        self.ids = ids
        parts = [paths[b] for b in self.ids]
        self.P = np.concatenate(parts)
        sizes = np.array([len(q) for q in parts])
        self.offset = np.concatenate(([0], np.cumsum(sizes)[:-1]))
        self.sizes = sizes
        route = np.repeat(np.arange(len(parts)), sizes)
        self.route = route
        cost = costs[self.ids][route]  # cost of the route each position belongs to
        local = np.arange(len(self.P)) - self.offset[route]
        is_goal = local == sizes[route] - 1
        edge_ok = ~is_goal[:-1]
        w = np.where(edge_ok, D[self.P[:-1], self.P[1:]], 0.0)
        acc = np.concatenate(([0.0], np.cumsum(w)))
        pre = acc - acc[self.offset[route]]  # cost from the route's start to P[x]
        inf = np.inf
        self.cost_e = cost[:-1]  # receiving route's cost, per edge
        # relocate into edge x: new_b = cost + inner + insertion - w[x]
        self.reloc_base = np.where(edge_ok, cost[:-1] - w, inf)
        # swap at inner position y (1 .. len-2): new_b = cost - w[y-1] - w[y] + insertion
        inner = ~is_goal & (local > 0)
        self.cost_y = cost[1:-1]
        self.swap_base = np.where(inner[1:-1], cost[1:-1] - w[:-1] - w[1:], inf)
        # 2-opt* cutting after position y: B keeps pre[y], takes A's tail; A takes suf[y+1]
        self.cross_pre = np.where(edge_ok, pre[:-1], inf)
        self.suf = cost - pre

    def locate(self, x: int) -> tuple[int, int]:
        """Route id and position in that route of concatenated position x."""
        r = int(self.route[x])
        return self.ids[r], int(x - self.offset[r])


def _critical_moves(
    D: np.ndarray, pa: np.ndarray, ca: float, oth: _Others, eps: float
) -> list[tuple[float, float, int, tuple]]:
    """Best improving move of each kind out of critical route pa into any other route.

    MAP[x, y] is the distance from A's position x to the others' position y, and every
    candidate grid is built from slices of it: no gathers in the scoring. Each candidate is
    judged against its own pair (ca, cost of the receiving route).
    """
    out: list[tuple[float, float, int, tuple]] = []
    la = len(pa) - 2
    MAP = _sub(D, pa, oth.P)
    MA = _sub(D, pa, pa)
    wa = np.diagonal(MA, 1)
    pre_a = np.concatenate(([0.0], np.cumsum(wa)))
    for s in range(1, min(MAX_SEG, la) + 1):  # relocate the run pa[i .. i+s-1]
        i = np.arange(1, la - s + 2)
        inner = pre_a[i + s - 1] - pre_a[i]
        new_a = ca - (pre_a[i + s] - pre_a[i - 1]) + np.diagonal(MA, s + 1)
        fwd = MAP[1 : la - s + 2, :-1] + MAP[s : la + 1, 1:]
        if s > 1:
            rev = MAP[s : la + 1, :-1] + MAP[1 : la - s + 2, 1:]
            ins = np.minimum(fwd, rev)
        else:
            rev, ins = fwd, fwd
        new_b = ins + oth.reloc_base
        new_b += inner[:, None]
        got = _pick(new_a[:, None], new_b, ca, oth.cost_e, eps)
        if got is not None:
            r, c = divmod(got[2], new_b.shape[1])
            out.append((got[0], got[1], c, ("relocate", int(i[r]), s, bool(rev[r, c] < fwd[r, c]))))
    if la >= 1 and len(oth.P) >= 3:  # swap visit pa[i] with the visit at position y
        new_a = MAP[0:la, 1:-1] + MAP[2 : la + 2, 1:-1]
        new_a += (ca - wa[:-1] - wa[1:])[:, None]
        new_b = MAP[1 : la + 1, :-2] + MAP[1 : la + 1, 2:]
        new_b += oth.swap_base
        got = _pick(new_a, new_b, ca, oth.cost_y, eps)
        if got is not None:
            r, c = divmod(got[2], new_a.shape[1])
            out.append((got[0], got[1], c + 1, ("swap", r + 1)))
    # 2-opt*: A = pa[:i+1] + the tail after y, B = the head up to y + pa[i+1:]
    suf_a = ca - pre_a
    new_a = MAP[:-1, 1:] + oth.suf[1:]
    new_a += pre_a[:-1, None]
    new_b = MAP[1:, :-1] + oth.cross_pre
    new_b += suf_a[1:, None]
    got = _pick(new_a, new_b, ca, oth.cost_e, eps)
    if got is not None:
        r, c = divmod(got[2], new_a.shape[1])
        out.append((got[0], got[1], c, ("cross", r)))
    return out


def _granular_moves(
    D: np.ndarray, pa: np.ndarray, ca: float, oth: _Others, eps: float, knn: np.ndarray
) -> list[tuple[float, float, int, tuple]]:
    """`_critical_moves` pruned by candidate lists (granular neighbourhoods).

    A run of A is only inserted next to a k-nearest neighbour of one of its ends (or at the
    first or last edge of a receiver, so an empty route can still receive), a visit of A is
    only swapped with one of its neighbours, and 2-opt* only joins a node of A to one of its
    neighbours. Each kind is scored as one (rows x candidates) grid of gathers.
    """
    out: list[tuple[float, float, int, tuple]] = []
    la = len(pa) - 2
    if la < 1:
        return out
    P = oth.P
    L = len(P)
    pos = np.full(D.shape[0], -1, dtype=np.intp)
    pos[P] = np.arange(L)
    short = oth.sizes <= 3  # empty or one-visit receivers: their end edges are always tried
    ends = np.concatenate((oth.offset[short], oth.offset[short] + oth.sizes[short] - 2))
    n = D.shape[0]
    Df = D.reshape(-1)

    def g(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # D[a, b] broadcast, one flat take
        return Df.take(a * n + b)

    wa = D[pa[:-1], pa[1:]]
    pre_a = np.concatenate(([0.0], np.cumsum(wa)))
    nb_all = pos[knn[pa]]  # (la + 2, k): positions of each A node's neighbours, -1 if absent

    def edge_cols(nb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Candidate edges y (P[y] -> P[y+1]) touching the given neighbour positions, plus the
        receivers' end edges; returns (columns clamped into range, +inf where invalid)."""
        c = np.concatenate((nb, nb - 1, np.broadcast_to(ends, (nb.shape[0], ends.size))),
                           axis=1)
        bad = (c < 0) | (c > L - 2)
        c = np.where(bad, 0, c)
        return c, np.where(bad, np.inf, 0.0)

    for s in range(1, min(MAX_SEG, la) + 1):  # relocate the run pa[i .. i+s-1]
        i = np.arange(1, la - s + 2)
        first, last = pa[i], pa[i + s - 1]
        nb = nb_all[i] if s == 1 else np.concatenate((nb_all[i], nb_all[i + s - 1]), axis=1)
        C, bad = edge_cols(nb)
        Pl, Pr = P[C], P[C + 1]
        fwd = g(first[:, None], Pl) + g(last[:, None], Pr)
        rev = g(last[:, None], Pl) + g(first[:, None], Pr) if s > 1 else fwd
        ins = np.minimum(fwd, rev) if s > 1 else fwd
        inner = pre_a[i + s - 1] - pre_a[i]
        new_a = ca - (pre_a[i + s] - pre_a[i - 1]) + D[pa[i - 1], pa[i + s]]
        new_b = ins + oth.reloc_base[C] + bad
        new_b += inner[:, None]
        got = _pick(new_a[:, None], new_b, ca, oth.cost_e[C], eps)
        if got is not None:
            r, c = divmod(got[2], C.shape[1])
            out.append((got[0], got[1], int(C[r, c]),
                        ("relocate", int(i[r]), s, bool(rev[r, c] < fwd[r, c]))))
    if len(P) >= 3:  # swap visit pa[i] with a neighbour at position y
        i = np.arange(1, la + 1)
        Y = nb_all[i]
        bad = (Y < 1) | (Y > L - 2)
        Y = np.where(bad, 1, Y)
        base = oth.swap_base[Y - 1] + np.where(bad, np.inf, 0.0)
        PY = P[Y]
        new_a = g(pa[i - 1][:, None], PY) + g(pa[i + 1][:, None], PY)
        new_a += (ca - wa[i - 1] - wa[i])[:, None]
        new_b = g(pa[i][:, None], P[Y - 1]) + g(pa[i][:, None], P[Y + 1])
        new_b += base
        got = _pick(new_a, new_b, ca, oth.cost_y[Y - 1], eps)
        if got is not None:
            r, c = divmod(got[2], Y.shape[1])
            out.append((got[0], got[1], int(Y[r, c]), ("swap", int(i[r]))))
    # 2-opt*: A = pa[:i+1] + the tail after y, B = the head up to y + pa[i+1:]
    i = np.arange(0, la + 1)
    nb = np.concatenate((nb_all[i], nb_all[i + 1]), axis=1)
    C, bad = edge_cols(nb)  # y with P[y+1] a neighbour of pa[i], or P[y] one of pa[i+1]
    suf_a = ca - pre_a
    new_a = g(pa[i][:, None], P[C + 1]) + oth.suf[C + 1]
    new_a += pre_a[i][:, None]
    new_b = g(pa[i + 1][:, None], P[C]) + oth.cross_pre[C] + bad
    new_b += suf_a[i + 1][:, None]
    got = _pick(new_a, new_b, ca, oth.cost_e[C], eps)
    if got is not None:
        r, c = divmod(got[2], C.shape[1])
        out.append((got[0], got[1], int(C[r, c]), ("cross", int(i[r]))))
    return out


def _apply(
    pa: np.ndarray, pb: np.ndarray, move: tuple, y: int
) -> tuple[np.ndarray, np.ndarray]:
    """Carry out a move; y is the position in B (edge start for relocate and 2-opt*)."""
    kind = move[0]
    if kind == "relocate":
        _, i, s, rev = move
        seg = pa[i : i + s][::-1] if rev else pa[i : i + s]
        na = np.concatenate((pa[:i], pa[i + s :]))
        return na, np.concatenate((pb[: y + 1], seg, pb[y + 1 :]))
    if kind == "swap":
        i = move[1]
        na, nb = pa.copy(), pb.copy()
        na[i], nb[y] = pb[y], pa[i]
        return na, nb
    i = move[1]
    return np.concatenate((pa[: i + 1], pb[y + 1 :])), np.concatenate((pb[: y + 1], pa[i + 1 :]))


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


def _moves(D: np.ndarray, pa: np.ndarray, ca: float, oth: _Others, eps: float,
           near: _Near | None) -> list[tuple[float, float, int, tuple]]:
    if near is None:
        return _critical_moves(D, pa, ca, oth, eps)
    return _granular_moves(D, pa, ca, oth, eps, near.knn)


def _best_move(
    D: np.ndarray, paths: list[np.ndarray], costs: np.ndarray, eps: float, polish: bool,
    near: _Near | None = None,
) -> tuple[int, int, int, tuple] | None:
    """The move to make next, as (donor, receiver, position in receiver, move), or None.

    Donors are the critical routes, each scored against every other route (with candidate
    lists, every other route near it). With polish, when no critical route can improve, the
    other routes are tried as donors too, longest first, each against the routes no longer
    than itself (the pair criterion needs the donor to be the longer one); this lowers the
    shorter routes once the makespan is stuck.
    """
    m = len(paths)
    top = float(costs.max())
    order = np.argsort(-costs, kind="stable").tolist()
    critical = [a for a in order if costs[a] >= top - eps]
    best: tuple[float, float, int, int, int, tuple] | None = None
    if near is not None:
        near.refresh(paths)
    for a in critical:
        ids = _receivers(a, paths, m, near, [b for b in range(m) if b != a])
        oth = _Others(D, paths, costs, ids)
        for hi, lo, x, mv in _moves(D, paths[a], float(costs[a]), oth, eps, near):
            if best is None or _lex_better((hi, lo), (best[0], best[1]), eps):
                b, y = oth.locate(x)
                best = (hi, lo, a, b, y, mv)
    if best is None and polish:
        for a in order[len(critical) :]:
            ok = [b for b in range(m) if b != a and costs[b] <= costs[a] + eps]
            if not ok:
                continue
            oth = _Others(D, paths, costs, _receivers(a, paths, m, near, ok))
            for hi, lo, x, mv in _moves(D, paths[a], float(costs[a]), oth, eps, near):
                if best is None or _lex_better((hi, lo), (best[0], best[1]), eps):
                    b, y = oth.locate(x)
                    best = (hi, lo, a, b, y, mv)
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
    while moves < cap:
        touched: set[int] = set()
        while moves < cap:
            if stop is not None and stop():
                return paths
            found = _best_move(D, paths, costs, eps, polish, near)
            if found is None:
                break
            a, b, y, mv = found
            paths[a], paths[b] = _apply(paths[a], paths[b], mv, y)
            costs[a], costs[b] = path_cost(D, paths[a]), path_cost(D, paths[b])
            touched.update((a, b))
            moves += 1
        changed = False
        for r in sorted(touched):
            q = optimize_route(D, paths[r], eps)
            c = path_cost(D, q)
            if c < costs[r] - eps:
                paths[r], costs[r], changed = q, c, True
        if not changed:
            break
    return paths
