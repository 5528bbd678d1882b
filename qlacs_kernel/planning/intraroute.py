"""Moves within one route: 2-opt and Or-opt on an open path with fixed ends.

A route is a path array (start, visits..., goal) over a metric closure D; start and goal never
move. 2-opt reverses a stretch of visits, Or-opt moves a run of 1-3 visits elsewhere in the
route, either way round; both take the best improving move until none is left, every candidate
scored at once from one block of D.
"""

from __future__ import annotations

import numpy as np

MAX_SEG = 3


def path_cost(D: np.ndarray, path: np.ndarray) -> float:
    return float(D[path[:-1], path[1:]].sum()) if len(path) > 1 else 0.0


def submatrix(D: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """D[rows][:, cols]: two contiguous takes are much faster than one 2-D fancy gather, and
    every move (within or between routes) is then scored from slices of this block instead of
    further gathers."""
    return D.take(rows, axis=0).take(cols, axis=1)


def two_opt(D: np.ndarray, path: np.ndarray, eps: float) -> tuple[np.ndarray, bool]:
    """Best-improvement 2-opt on an open path with fixed ends; returns (path, improved)."""
    improved = False
    while len(path) >= 4:  # at least two visits
        M = submatrix(D, path, path)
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
        M = submatrix(D, path, path)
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
