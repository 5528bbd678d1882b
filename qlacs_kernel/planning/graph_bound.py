"""A lower bound on the min-max makespan from the mine's own graph (issue 16): the walking every
plan must do across the mine's bridges, on top of a tree that reaches every room.

`bounds.lower_bound` sees only the shortest-path closure; on SubT's tunnels, whose corridors
are long dead ends off a few loops, its best part, MST / m, counts each dead end once, while
every robot that goes down one must come back. Here, over the graph itself (every walk of a
plan is a walk in it):

- A bridge e (an edge whose removal cuts the graph in two) with the goal on one side and F the
  other is crossed, over all the robots' walks together, at least c(e) times: once by each of
  the k robots that start in F (each must reach the goal), and, if none does but F holds a
  room to visit, twice (someone goes in and comes back): c(e) = k if k else 2 [F holds one].
- The walks together are a connected multigraph through every terminal (the rooms, the
  starts, the goal), so they contain a Steiner tree of the terminals, which uses each bridge
  that separates terminals exactly once. So the walking in all is at least the Steiner tree's
  weight plus, for each such bridge, (c(e) - 1) x w(e) more.
- When every node is a terminal (a mine's nodes are its rooms and the outside) the Steiner
  tree is a minimum spanning tree of the graph: `total = MST + sum (c(e) - 1) w(e)`. Otherwise
  only the bridges are certain: `total = sum c(e) w(e)`.

And the slowest robot walks at least the average: `bound = total / m`. On a tree with every
robot at the goal this is exact double coverage, 2 x (tree weight) / m. It never exceeds the
optimal makespan; `tests/test_graph_bound.py` holds it against brute force on small mines.
Pure (no I/O).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def graph_bound(nodes: Sequence[str], edges: Iterable[tuple[str, str, float]],
                starts: Sequence[str], goal: str, required: Iterable[str]) -> float:
    """The bound for `len(starts)` robots (see the module): walks over `edges` (undirected,
    costs >= 0) from each start to `goal` visiting every `required` node. Nodes not connected
    to the goal are left out (no walk reaches them)."""
    edges = list(edges)
    adj: dict[str, list[tuple[str, int]]] = {n: [] for n in nodes}
    for i, (a, b, _) in enumerate(edges):
        adj[a].append((b, i))
        adj[b].append((a, i))
    need = set(required)
    order, parent_edge, low = _dfs(goal, adj)
    reach = set(order)
    # Per node, how many starts and rooms to visit lie in its DFS subtree (children first).
    starts_in = {n: 0 for n in order}
    for s in starts:
        if s in starts_in:
            starts_in[s] += 1
    need_in = {n: int(n in need) for n in order}
    disc = {n: i for i, n in enumerate(order)}
    total_bridges = excess = 0.0
    for n in reversed(order[1:]):
        i = parent_edge[n]
        a, b, w = edges[i]
        up = a if b == n else b
        starts_in[up] += starts_in[n]
        need_in[up] += need_in[n]
        if low[n] > disc[up]:  # the edge to its parent is a bridge; its subtree is F
            k = starts_in[n]
            c = k if k else (2 if need_in[n] else 0)
            total_bridges += c * w
            if k or need_in[n]:
                excess += (c - 1) * w
    terminals = need | set(starts) | {goal}
    if reach <= terminals:
        total = _mst(reach, [e for e in edges if e[0] in reach and e[1] in reach]) + excess
    else:
        total = total_bridges
    return total / max(len(starts), 1)


def _dfs(root: str, adj: dict[str, list[tuple[str, int]]]
         ) -> tuple[list[str], dict[str, int], dict[str, int]]:
    """Iterative DFS from `root`: the nodes in discovery order, each node's tree edge to its
    parent, and Tarjan's low-link (over edge ids, so a doubled edge is no bridge)."""
    order, parent_edge, disc, low = [root], {}, {root: 0}, {root: 0}
    stack = [(root, -1, iter(adj[root]))]
    while stack:
        u, via, it = stack[-1]
        for v, eid in it:
            if eid == via:
                continue
            if v not in disc:
                disc[v] = low[v] = len(order)
                order.append(v)
                parent_edge[v] = eid
                stack.append((v, eid, iter(adj[v])))
                break
            low[u] = min(low[u], disc[v])
        else:
            stack.pop()
            if stack:
                p = stack[-1][0]
                low[p] = min(low[p], low[u])
    return order, parent_edge, low


def _mst(nodes: set[str], edges: list[tuple[str, str, float]]) -> float:
    """Kruskal's minimum spanning tree weight of a connected graph."""
    parent = {n: n for n in nodes}

    def find(x: str) -> str:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    total = 0.0
    for a, b, w in sorted(edges, key=lambda e: (e[2], e[0], e[1])):
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            total += w
    return total
