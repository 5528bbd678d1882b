"""Ruin and recreate for min-max routes, and the greedy insertion that repairs a partial plan.

A plan is a list of paths (start, visits..., goal) in local indices. One LNS step removes a few
visits that lie close together (a seed visit and its nearest planned neighbours, so the cut
runs across the borders between routes, where min-max plans are won or lost) and inserts them
again one at a time, each where it raises the makespan least and, among those, where it costs
least. Every insertion scores every position of every route at once (one numpy expression
over the routes laid end to end); the only Python loop is over the removed visits.

The same insertion completes a warm start: the routes a caller hands in (the survivors' rest
of the current plan) receive the visits nobody holds (the dead robot's rooms).
"""

from __future__ import annotations

import numpy as np

# Excess of a route over the target makespan weighs this much more than extra distance.
OVER = 1e3


def neighbour_lists(D: np.ndarray, pool: np.ndarray, k: int) -> np.ndarray:
    """(n, k') array: for every node its k' = min(k, |pool| - 1) nearest pool nodes (itself
    excluded), nearest first, ties by index. Empty second axis if the pool has < 2 nodes."""
    idx = np.flatnonzero(pool)
    n = D.shape[0]
    k = min(k, idx.size - 1)
    if k <= 0:
        return np.empty((n, 0), dtype=np.intp)
    sub = D[:, idx].copy()
    rows = np.flatnonzero(pool)
    sub[rows, np.arange(idx.size)] = np.inf  # a pool node is not its own neighbour
    part = np.argpartition(sub, k - 1, axis=1)[:, :k] if k < idx.size else np.tile(
        np.arange(idx.size), (n, 1))
    # exact order inside the k: by distance, then index (stable sort on index-sorted input)
    part.sort(axis=1)
    dd = np.take_along_axis(sub, part, axis=1)
    order = np.argsort(dd, axis=1, kind="stable")
    return idx[np.take_along_axis(part, order, axis=1)][:, :k]


def _layout(D: np.ndarray, paths: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The routes end to end: P, route of every edge start (-1 across a route boundary), the
    weight of every edge."""
    P = np.concatenate(paths)
    sizes = np.fromiter((len(p) for p in paths), dtype=np.intp, count=len(paths))
    route = np.repeat(np.arange(len(paths)), sizes)
    ends = np.cumsum(sizes) - 1
    er = route[:-1].copy()
    er[ends[:-1]] = -1
    w = D[P[:-1], P[1:]]
    return P, er, w


def insert_visits(
    D: np.ndarray,
    paths: list[np.ndarray],
    costs: np.ndarray,
    visits: np.ndarray,
    target: float,
    rng: np.random.Generator | None = None,
    noise: float = 0.0,
) -> tuple[list[np.ndarray], np.ndarray]:
    """Insert `visits` one by one, in the given order; returns (paths, costs).

    Each goes to the position with the least score OVER * max(0, new route cost - target) +
    extra distance * (1 + noise * u), u uniform in [0, 1) per position (noise 0: no draw):
    first never push a route past the target makespan if it can be helped, then cheapest.
    Ties go to the first position in route order.
    """
    paths = list(paths)
    costs = costs.astype(np.float64, copy=True)
    if len(visits) == 0:
        return paths, costs
    P, er, w = _layout(D, paths)
    cext = np.append(costs, np.inf)  # an edge across a route boundary (er = -1) costs inf
    offs = np.concatenate(([0], np.cumsum([len(p) for p in paths])[:-1]))
    draws = (rng.random((len(visits), P.size + len(visits))) * noise + 1.0
             if noise > 0 and rng is not None else None)
    for t, v in enumerate(np.asarray(visits, dtype=np.intp).tolist()):
        row = D[v]
        extra = row[P[:-1]]
        extra += row[P[1:]]
        extra -= w
        new = cext[er] + extra
        score = np.maximum(new - target, 0.0)
        score *= OVER
        if draws is not None:
            score += extra * draws[t, : extra.size]
        else:
            score += extra
        x = int(np.argmin(score))
        r = int(er[x])
        y = x - int(offs[r])
        p = paths[r]
        paths[r] = np.concatenate((p[: y + 1], [v], p[y + 1 :]))
        cext[r] = float(new[x])
        # splice the layout instead of rebuilding it
        P = np.concatenate((P[: x + 1], [v], P[x + 1 :]))
        er = np.concatenate((er[: x + 1], [r], er[x + 1 :]))
        w = np.concatenate((w[:x], [row[P[x]], row[P[x + 2]]], w[x + 1 :]))
        offs[r + 1 :] += 1
    costs[:] = cext[:-1]
    return paths, costs


def ruin(
    paths: list[np.ndarray],
    costs: np.ndarray,
    knn: np.ndarray,
    q: int,
    rng: np.random.Generator,
    eps: float,
) -> tuple[list[np.ndarray], np.ndarray, set[int]]:
    """Remove a seed visit and its nearest planned neighbours, q visits in all.

    The seed is a visit of a critical (longest) route half of the time, else any visit.
    Returns (paths without the removed visits, the removed visits, the routes touched).
    """
    all_visits = np.concatenate([p[1:-1] for p in paths])
    top = float(costs.max())
    crit = [k for k in range(len(paths)) if costs[k] >= top - eps and len(paths[k]) > 2]
    if crit and rng.random() < 0.5:
        k = crit[int(rng.integers(len(crit)))]
        seed = int(paths[k][1 + int(rng.integers(len(paths[k]) - 2))])
    else:
        seed = int(all_visits[int(rng.integers(all_visits.size))])
    q = min(q, all_visits.size)
    near = knn[seed]
    planned = np.zeros(knn.shape[0], dtype=bool)
    planned[all_visits] = True
    near = near[planned[near]][: q - 1]
    removed = np.concatenate(([seed], near)).astype(np.intp)
    gone = np.zeros(knn.shape[0], dtype=bool)
    gone[removed] = True
    out: list[np.ndarray] = []
    touched: set[int] = set()
    for k, p in enumerate(paths):
        keep = ~gone[p]
        keep[0] = keep[-1] = True
        if not keep.all():
            touched.add(k)
            out.append(p[keep])
        else:
            out.append(p)
    return out, removed, touched
