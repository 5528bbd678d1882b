"""The problems plan-quality poses: the min-max mTSP instances (cities, best known values) as
closed tours, and mines (the SubT maps) as the problem a mission plans."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from qlacs_kernel.errors import ConfigError
from qlacs_kernel.fleet import resolve_entrances, robot_ids

if TYPE_CHECKING:  # numpy and the planner are imported when a suite runs, so that `qlacs run`
    import numpy as np  # (which registers the bench app) does not pay for them

    from qlacs_kernel.mine import Mine
    from qlacs_kernel.planning import PlanningProblem


def load_cities(path: Path) -> np.ndarray:
    """Coordinates from an mtsp `.tsv` (`id x y` a line, city 1 first, the depot)."""
    import numpy as np

    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    try:
        ids = [int(row[0]) for row in rows]
        xy = np.array([[float(row[1]), float(row[2])] for row in rows])
    except (ValueError, IndexError):
        raise ConfigError(f"{path}: every line must be 'id x y'") from None
    if ids != list(range(1, len(rows) + 1)):
        raise ConfigError(f"{path}: city ids must run 1..{len(rows)} in order")
    return xy


def load_bks(path: Path) -> dict[str, dict[int, tuple[float, bool]]]:
    """bks.json as instance -> robots -> (best known longest tour, certified optimal)."""
    table = json.loads(path.read_text())["instances"]
    out: dict[str, dict[int, tuple[float, bool]]] = {}
    for name, per_m in table.items():
        out[name] = {}
        for m, entry in per_m.items():
            if isinstance(entry, dict):
                out[name][int(m)] = (float(entry["value"]), bool(entry.get("certified")))
            else:
                out[name][int(m)] = (float(entry), False)
    return out


def closed_tour_problem(xy: np.ndarray, robots: int) -> PlanningProblem:
    """Min-max closed tours from depot 0 as an open-route problem for our planner.

    The planner's goal cannot be a required node and routes run from the starts to the goal,
    so the goal is a copy of the depot (node n, the same coordinates, distance 0 to it): every
    robot starts on the depot and ends on its copy, which makes each route a closed tour of
    exactly the same length. Distances are unrounded Euclidean, as in the literature.
    """
    import numpy as np

    from qlacs_kernel.planning import PlanningProblem

    points = np.vstack([xy, xy[:1]])
    dist = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(axis=2))
    return PlanningProblem(dist=dist, goal=len(xy), starts=(0,) * robots,
                           required=tuple(range(1, len(xy))))


def mine_problem(mine: Mine, robots: int) -> PlanningProblem:
    """The problem `make_plan` poses: robots from the exits in turn, routes out to H."""
    from coordinator.routes import mission_problem

    return mission_problem(mine, resolve_entrances(mine, robot_ids(robots)))[1]
