"""Route planning for the QLACS fleet: the paper's ACS planner and a min-max ACS planner.

Pure code (numpy only, no I/O). Plans are over the shortest-path closure of the mine: entries of
a tour need not be adjacent rooms; the caller expands them into door-by-door walks.
"""

from __future__ import annotations

from .acs import select_next, transition_probabilities
from .bounds import lower_bound, mst_weight, validate_plan
from .minmax import plan_minmax
from .paper import plan_paper
from .problem import AcsParams, PlanningProblem, PlanResult, tour_cost

__all__ = [
    "AcsParams",
    "PlanResult",
    "PlanningProblem",
    "lower_bound",
    "mst_weight",
    "plan_minmax",
    "plan_paper",
    "select_next",
    "tour_cost",
    "transition_probabilities",
    "validate_plan",
]
