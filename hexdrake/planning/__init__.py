"""Planning (thesis 4.1, 4.3.5, 4.4): A* with the distance cost, path smoothing, goal selection
with a blacklist, the exploration policy and the path-following P-laws. Pure numpy/scipy/numba;
imports no pydrake."""

from hexdrake.planning.astar import PlanResult, path_cost, plan_path, warmup
from hexdrake.planning.params import FollowerParams, PlannerParams
from hexdrake.planning.smoothing import smooth_path

__all__ = [
    "FollowerParams",
    "PlanResult",
    "PlannerParams",
    "path_cost",
    "plan_path",
    "smooth_path",
    "warmup",
]
