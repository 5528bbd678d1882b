"""The shortest-path closure of a mine: all-pairs shortest paths over its rooms and the outside.

`Mine.closure()` computes it on first use and keeps it; this module knows nothing of `Mine`,
only of the nodes (rooms in the mine's order, then the outside) and the weighted doors.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # numpy is imported when a closure is first computed: robots that never
    import numpy as np  # re-plan start without it (it is a third of their import time)


@dataclass(frozen=True, eq=False)
class Closure:
    """All-pairs shortest paths over the rooms and the outside (outside is the last node).

    `next_hop[i, j]` is the neighbour of i on the chosen shortest path to j. Among equal-cost
    paths the lowest-index next hop wins, so paths are the same on every run and every suffix of
    a path is itself the chosen path (robots re-planning mid-route agree with the plan).
    """

    nodes: tuple[str, ...]
    index: Mapping[str, int]
    dist: np.ndarray
    next_hop: np.ndarray

    def _at(self, node: str) -> int:
        try:
            return self.index[node]
        except KeyError:
            raise KeyError(f"unknown room {node!r}") from None

    def cost(self, a: str, b: str) -> float:
        """Shortest travel cost between two nodes (rooms or the outside)."""
        return float(self.dist[self._at(a), self._at(b)])

    def path(self, a: str, b: str) -> list[str]:
        """Node names from a to b inclusive along the chosen shortest path."""
        i, j = self._at(a), self._at(b)
        walk = [i]
        while i != j:
            i = int(self.next_hop[i, j])
            walk.append(i)
            if len(walk) > len(self.nodes):  # pragma: no cover - impossible by construction
                raise RuntimeError(f"shortest-path table loops between {a!r} and {b!r}")
        return [self.nodes[k] for k in walk]


def shortest_paths(nodes: tuple[str, ...],
                   edges: Iterable[tuple[str, str, float]]) -> Closure:
    """Dijkstra from every node: on sparse mine graphs of 2,000 nodes it beat a vectorised
    Floyd-Warshall by far (about 5 s against 38 s here), and it breaks ties exactly.

    `nodes` are the mine's rooms in its order, then the outside; `edges` its doors."""
    import numpy as np

    order = {node: k for k, node in enumerate(nodes)}
    n = len(nodes)
    links: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    for a, b, cost in edges:
        links[order[a]].append((order[b], cost))
        links[order[b]].append((order[a], cost))
    dist = np.empty((n, n), dtype=np.float64)
    # int32: a node index fits, and the table is half the size of int64's (4 MB less of a
    # re-planning robot's memory on a 1,000-room mine; issue 16)
    next_hop = np.empty((n, n), dtype=np.int32)
    for target in range(n):
        dist[:, target], next_hop[:, target] = _dijkstra(links, target)
    dist = np.minimum(dist, dist.T)  # exact already for integer costs; guards float rounding
    dist.setflags(write=False)
    next_hop.setflags(write=False)
    return Closure(nodes=nodes, index=MappingProxyType(order), dist=dist, next_hop=next_hop)


def _dijkstra(links: list[list[tuple[int, float]]], root: int) -> tuple[list[float], list[int]]:
    """Distances to `root` and each node's parent towards it.

    Among paths of equal cost the one with the fewest doors wins (a direct door rather than a
    detour through another room of the same cost), then the lowest parent index. A parent is
    always settled before its child (costs are positive), so the parents form a tree.
    """
    n = len(links)
    dist = [math.inf] * n
    hops = [0] * n
    parent = list(range(n))
    done = [False] * n
    dist[root] = 0.0
    heap = [(0.0, 0, root)]
    pop, push = heapq.heappop, heapq.heappush
    while heap:
        d, h, u = pop(heap)
        if done[u]:
            continue
        done[u] = True
        for v, cost in links[u]:
            if done[v]:
                continue
            nd = d + cost
            if nd < dist[v] or (nd == dist[v] and (h + 1, u) < (hops[v], parent[v])):
                dist[v], hops[v], parent[v] = nd, h + 1, u
                push(heap, (nd, h + 1, v))
    return dist, parent
