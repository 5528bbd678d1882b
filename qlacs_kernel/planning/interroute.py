"""Moves between routes, from a donor route A to receiving routes B: scoring and applying them.

Relocate a run of 1-3 visits from A into B (either orientation), swap one visit of A with one
of B, and 2-opt* (A keeps its head and takes B's tail, B keeps its head and takes A's tail;
valid because every route ends at the same goal). Every candidate move of a kind, into every
receiver, is scored at once with numpy broadcasting, either over all positions
(`critical_moves`) or only near each node's candidate list (`granular_moves`). A candidate is
kept when it lowers the pair (max, min) of A's and B's costs lexicographically; the search
that chooses among them is `localsearch`.
"""

from __future__ import annotations

import numpy as np

from .intraroute import MAX_SEG, submatrix


def _at(x: np.ndarray, shape: tuple[int, ...], r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """x broadcast to the candidate grid `shape`, at the cells (r, c)."""
    if x.shape == shape:
        return x[r, c]
    if x.shape == (shape[0], 1):
        return x[r, 0]
    return np.broadcast_to(x, shape)[r, c]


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
    na, nb = _at(new_a, shape, r, c), _at(new_b, shape, r, c)
    lows = np.minimum(na, nb)
    k = int(np.argmin(lows))
    return float(max(na[k], nb[k])), float(lows[k]), int(tie[k])


class Others:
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


def critical_moves(
    D: np.ndarray, pa: np.ndarray, ca: float, oth: Others, eps: float
) -> list[tuple[float, float, int, tuple]]:
    """Best improving move of each kind out of critical route pa into any other route.

    MAP[x, y] is the distance from A's position x to the others' position y, and every
    candidate grid is built from slices of it: no gathers in the scoring. Each candidate is
    judged against its own pair (ca, cost of the receiving route).
    """
    out: list[tuple[float, float, int, tuple]] = []
    la = len(pa) - 2
    MAP = submatrix(D, pa, oth.P)
    MA = submatrix(D, pa, pa)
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


def granular_moves(
    D: np.ndarray, pa: np.ndarray, ca: float, oth: Others, eps: float, knn: np.ndarray
) -> list[tuple[float, float, int, tuple]]:
    """`critical_moves` pruned by candidate lists (granular neighbourhoods).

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
        if ends.size:
            c = np.concatenate((nb, nb - 1, np.broadcast_to(ends, (nb.shape[0], ends.size))),
                               axis=1)
        else:
            c = np.concatenate((nb, nb - 1), axis=1)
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


def apply_move(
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
