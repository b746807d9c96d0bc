"""The SLAM back end (not in the thesis): submaps, registration, the pose graph, and the mapping
pipeline that ties them to the elevation map. Pure: numpy, scipy, numba, gtsam, small_gicp; no
pydrake. docs/slam.md."""

from hexdrake.slam.pipeline import MappingPipeline, SlamState
from hexdrake.slam.submap import Submap, load_submap, save_submap

__all__ = ["MappingPipeline", "SlamState", "Submap", "load_submap", "save_submap"]
