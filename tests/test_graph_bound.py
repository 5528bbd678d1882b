"""The plan-quality bench's certified bounds (issue 16), `graph_bound.graph_bound` and
`bounds.pigeonhole_bound`: never above the optimal min-max makespan (brute force on small
random mines, trees and loops), exact on a star, and stronger than `lower_bound` where each
is meant to be."""

from __future__ import annotations

import itertools
import random

import numpy as np
import pytest
from conftest import SUBT, needs_shared

from qlacs_kernel.fleet import resolve_entrances, robot_ids
from qlacs_kernel.mine_io import load_mine
from qlacs_kernel.planning import PlanningProblem
from qlacs_kernel.planning.bounds import pigeonhole_bound
from qlacs_kernel.planning.graph_bound import graph_bound


def _all_pairs(nodes, edges) -> dict[str, dict[str, float]]:
    d = {a: {b: 0.0 if a == b else float("inf") for b in nodes} for a in nodes}
    for a, b, w in edges:
        d[a][b] = d[b][a] = min(d[a][b], w)
    for k in nodes:  # Floyd-Warshall: a few nodes
        for i in nodes:
            for j in nodes:
                d[i][j] = min(d[i][j], d[i][k] + d[k][j])
    return d


def _optimum(nodes, edges, starts, goal, rooms) -> float:
    """The optimal makespan by brute force: every split of the rooms among the robots, each
    robot's rooms in every order, walked over shortest paths (a start counts as visited)."""
    d = _all_pairs(nodes, edges)
    rooms = [r for r in rooms if r not in starts]
    best = float("inf")
    for owner in itertools.product(range(len(starts)), repeat=len(rooms)):
        worst = 0.0
        for k, s in enumerate(starts):
            mine = [r for r, o in zip(rooms, owner) if o == k]
            cost = min((sum(d[a][b] for a, b in zip((s, *p), (*p, goal)))
                        for p in itertools.permutations(mine)), default=d[s][goal])
            worst = max(worst, cost)
            if worst >= best:
                break
        best = min(best, worst)
    return best


def _mine(rng: random.Random, n: int, loops: int):
    rooms = [f"r{i}" for i in range(n)]
    nodes = ["H", *rooms]
    edges = [("H", "r0", float(rng.randint(1, 4)))]
    for i in range(1, n):  # a random tree, then a few loops
        edges.append((f"r{rng.randrange(i)}", f"r{i}", float(rng.randint(1, 5))))
    for _ in range(loops):
        a, b = rng.sample(rooms, 2)
        edges.append((a, b, float(rng.randint(1, 5))))
    return nodes, edges, rooms


@pytest.mark.parametrize("seed", range(80))
def test_never_above_the_optimum_on_small_mines(seed):
    rng = random.Random(seed)
    nodes, edges, rooms = _mine(rng, rng.randint(3, 6), loops=rng.choice([0, 0, 1, 2]))
    m = rng.randint(1, 3)
    starts = [rng.choice(["r0", *rng.sample(rooms, 1)]) for _ in range(m)]
    best = _optimum(nodes, edges, starts, "H", rooms)
    assert graph_bound(nodes, edges, starts, "H", rooms) <= best + 1e-9
    # And the pigeonhole bound over the closure (`bounds.pigeonhole_bound`).
    d = _all_pairs(nodes, edges)
    index = {n: i for i, n in enumerate(nodes)}
    problem = PlanningProblem(dist=np.array([[d[a][b] for b in nodes] for a in nodes]),
                              goal=index["H"], starts=tuple(index[x] for x in starts),
                              required=tuple(index[r] for r in rooms))
    assert pigeonhole_bound(problem) <= best + 1e-9


def test_exact_on_a_star_of_equal_arms():
    # H - E, then from E three arms of two rooms, each door 2: one robot an arm, each walks
    # 2 x 4 + 1 = 9. The bound: a spanning tree 13, each arm's doors once more (12), H - E
    # twice more (three robots cross it): 27, over 3 robots: 9.
    edges = [("H", "E", 1.0)]
    for arm in "abc":
        edges += [("E", f"{arm}1", 2.0), (f"{arm}1", f"{arm}2", 2.0)]
    nodes = sorted({x for e in edges for x in e[:2]})
    rooms = [n for n in nodes if n != "H"]
    assert graph_bound(nodes, edges, ["E"] * 3, "H", rooms) == 9.0
    assert _optimum(nodes, edges, ["E"] * 3, "H", rooms) == 9.0


def test_a_doubled_door_is_no_bridge_and_an_unreachable_room_is_left_out():
    edges = [("H", "A", 1.0), ("A", "B", 3.0), ("A", "B", 3.0), ("C", "D", 1.0)]
    # Without the doubled door's twin, B hangs off A: in and back out (3 twice), then H.
    single = graph_bound(["H", "A", "B"], edges[:2], ["A"], "H", ["A", "B"])
    double = graph_bound(["H", "A", "B", "C", "D"], edges, ["A"], "H", ["A", "B"])
    assert single == 1.0 + 2 * 3.0  # out to A once (the robot starts there), B and back
    assert double == 1.0 + 3.0  # two doors to B: no bridge, only a spanning tree (weaker)


@needs_shared
def test_stronger_than_the_closure_bound_on_subt_tunnels():
    from coordinator.routes import mission_problem
    from qlacs_kernel.planning import lower_bound

    for name, want in (("tunnel_circuit_practice_01", 471.0), ("finals_practice_01", 341.0)):
        mine = load_mine(SUBT / f"{name}.dot", skip_unreachable=True)
        ent = resolve_entrances(mine, robot_ids(4))
        starts = [ent[r] for r in sorted(ent)]
        got = graph_bound([mine.outside, *mine.rooms], mine.edges, starts, mine.outside,
                          mine.rooms)
        assert got == want
        assert got > lower_bound(mission_problem(mine, ent)[1])


@needs_shared
def test_the_pigeonhole_bound_is_stronger_on_a_cave_for_two_robots():
    from coordinator.routes import mission_problem
    from qlacs_kernel.planning import lower_bound

    mine = load_mine(SUBT / "cave_circuit_practice_03.dot", skip_unreachable=True)
    problem = mission_problem(mine, resolve_entrances(mine, robot_ids(2)))[1]
    assert pigeonhole_bound(problem) == 549.0 > lower_bound(problem) == 461.0


@needs_shared
def test_qlacs_plan_states_the_certified_bound(qlacs):
    """`qlacs plan` gives its gap against the best of the three bounds (the plan's own
    `lower_bound` beside it in the JSON)."""
    import json

    mine = str(SUBT / "tunnel_circuit_practice_01.dot")
    data = json.loads(qlacs.call("plan", "--mine", mine, "--robots", "4", "--time-budget",
                                 "0.5", "--json").stdout)
    assert data["certified_bound"] == 471.0 and data["lower_bound"] == 352.25
    text = qlacs.call("plan", "--mine", mine, "--robots", "4", "--time-budget", "0.5").stdout
    assert "lower bound 471 (" in text and "% above)" in text  # (a budget: its makespan)
