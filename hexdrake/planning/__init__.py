"""Planning (thesis 4.1, 4.3.5, 4.4): A* with the distance cost, path smoothing, goal selection
with a blacklist, the exploration policy and the path-following P-laws. Pure numpy/scipy/numba;
imports no pydrake."""

from hexdrake.planning.astar import GridPlanner, PlanResult, path_cost, plan_path, warmup
from hexdrake.planning.exploration import (
    ExplorationMode,
    ExplorationState,
    Explorer,
    OperatorRequest,
)
from hexdrake.planning.follower import PathFollower, follow_step, p_law, wrap_angle
from hexdrake.planning.goals import Blacklist, BlacklistEntry, GoalChoice, select_goal
from hexdrake.planning.params import FollowerParams, PlannerParams
from hexdrake.planning.smoothing import path_is_valid, smooth_path

__all__ = [
    "Blacklist",
    "BlacklistEntry",
    "ExplorationMode",
    "ExplorationState",
    "Explorer",
    "FollowerParams",
    "GoalChoice",
    "GridPlanner",
    "OperatorRequest",
    "PathFollower",
    "PlanResult",
    "PlannerParams",
    "follow_step",
    "p_law",
    "path_cost",
    "path_is_valid",
    "plan_path",
    "select_goal",
    "smooth_path",
    "warmup",
    "wrap_angle",
]
