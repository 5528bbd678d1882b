"""Where things go on a picture of a mine: each room (the mine's own coordinates when it has
them for every room, else a layout computed from the doors alone), the drawn length of a door
(the unit of every offset and marker) and a walk's line moved aside from its doors. No randomness
at all, so the same mine always gives the same picture and the plots' SVGs stay byte-identical.

Split from `deploy.plots`, which re-exports `layout`. Nothing here draws: matplotlib is never
imported, and numpy only inside the functions, because the `qlacs` command imports `deploy` at
start-up and must stay fast.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from qlacs_kernel.mine import Mine

#: Computed layouts are spring-refined up to this many rooms (each step is O(n^2) in numpy).
SPRING_ROOMS = 600


def layout(mine: Mine) -> dict[str, tuple[float, float]]:
    """Coordinates for every room and the outside.

    The mine's own coordinates when it has them for every room (the outside, if it has none,
    is put one door beyond the exits). Else a layout from the doors alone, with no randomness
    at all so the same mine always gives the same picture: rooms in layers by the number of
    doors from the outside, each layer ordered by its neighbours in the layer before (linear
    time), then spring-refined on mines of up to `SPRING_ROOMS` rooms.
    """
    import numpy as np

    coords = mine.coords
    if not mine.rooms or not all(r in coords for r in mine.rooms):
        return _computed_layout(mine)
    pos = {r: (float(coords[r][0]), float(coords[r][1])) for r in mine.rooms}
    if mine.outside in coords:
        pos[mine.outside] = (float(coords[mine.outside][0]), float(coords[mine.outside][1]))
        return pos
    gate = np.array([pos[r] for r in mine.exits]).mean(axis=0)
    away = gate - np.array(list(pos.values())).mean(axis=0)
    size = float(np.hypot(*away))
    away = away / size if size > 1e-9 else np.array([0.0, -1.0])
    x, y = gate + away * door_length(pos, mine.edges)
    pos[mine.outside] = (float(x), float(y))
    return pos


def _computed_layout(mine: Mine) -> dict[str, tuple[float, float]]:
    import numpy as np

    nodes = [*mine.rooms, mine.outside]
    index = {node: k for k, node in enumerate(nodes)}
    links: list[list[int]] = [[] for _ in nodes]
    for a, b, _ in mine.edges:
        links[index[a]].append(index[b])
        links[index[b]].append(index[a])
    hop, todo = {len(nodes) - 1: 0}, deque([len(nodes) - 1])
    while todo:  # breadth first from the outside: a room's layer is its doors to walk out
        u = todo.popleft()
        for v in links[u]:
            if v not in hop:
                hop[v] = hop[u] + 1
                todo.append(v)
    layers: list[list[int]] = [[] for _ in range(max(hop.values()) + 1)]
    for v, depth in hop.items():
        layers[depth].append(v)
    xy = np.zeros((len(nodes), 2))
    for depth, layer in enumerate(layers):
        if depth:  # by the mean height of the neighbours one layer nearer the outside
            layer.sort(key=lambda v: (statistics.fmean(
                xy[u, 1] for u in links[v] if hop[u] == depth - 1), v))
        xy[layer, 0] = depth
        xy[layer, 1] = np.arange(len(layer)) - (len(layer) - 1) / 2
    if len(mine.rooms) <= SPRING_ROOMS:
        xy = _spring(xy, np.array([(index[a], index[b]) for a, b, _ in mine.edges]))
    return {node: (float(xy[k, 0]), float(xy[k, 1])) for k, node in enumerate(nodes)}


def _spring(xy: np.ndarray, pairs: np.ndarray, steps: int = 80) -> np.ndarray:
    """Fruchterman-Reingold from the given start rather than a random one, so deterministic:
    every pair repels, doors pull, and each step moves a node at most a cooling distance."""
    import numpy as np

    xy = xy.astype(np.float64)
    heat = 0.1 * max(float(np.ptp(xy[:, 0])), float(np.ptp(xy[:, 1])), 1.0)
    cool = heat / (steps + 1)
    i, j = pairs[:, 0], pairs[:, 1]
    for _ in range(steps):  # two n x n arrays: ten times faster here than one n x n x 2
        dx, dy = xy[:, 0, None] - xy[:, 0], xy[:, 1, None] - xy[:, 1]
        inv = np.reciprocal(np.maximum(dx * dx + dy * dy, 1e-4))
        move = np.column_stack([np.einsum("ij,ij->i", dx, inv), np.einsum("ij,ij->i", dy, inv)])
        pull = (xy[i] - xy[j]) * np.hypot(*(xy[i] - xy[j]).T)[:, None]
        np.subtract.at(move, i, pull)
        np.add.at(move, j, pull)
        length = np.maximum(np.hypot(move[:, 0], move[:, 1]), 1e-9)
        xy += move * (np.minimum(length, heat) / length)[:, None]
        heat -= cool
    return xy


def door_length(pos: dict[str, tuple[float, float]], edges: Any) -> float:
    """The median drawn length of a door: the unit for offsets, markers and the outside."""
    lengths = [d for a, b, _ in edges
               if a in pos and b in pos and (d := math.dist(pos[a], pos[b])) > 1e-9]
    return statistics.median(lengths) if lengths else 1.0


def offset(xy: np.ndarray, shift: float) -> np.ndarray:
    """The polyline moved `shift` to its left, mitred at bends (at a U-turn it changes sides),
    so robots sharing a drift, or one robot coming back along it, show as parallel lines."""
    import numpy as np

    if len(xy) < 2 or shift == 0:
        return xy
    seg = np.diff(xy, axis=0)
    normal = np.column_stack([-seg[:, 1], seg[:, 0]])
    normal /= np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-12)[:, None]
    before, after = np.vstack([normal[:1], normal]), np.vstack([normal, normal[-1:]])
    mid = before + after
    size2 = (mid ** 2).sum(axis=1)
    mitre = np.where((size2 > 1.0)[:, None], 2 * mid / np.maximum(size2, 1e-12)[:, None], before)
    return xy + shift * mitre
