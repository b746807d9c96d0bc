"""MapVisualizer: draws the elevation map snapshot, waypoints, the planned path and the travelled
paths (true and estimated) in Meshcat, in the colours of thesis Fig. 4 (DESIGN.md conventions).

It publishes at the map rate; drawing happens in a publish event, so it never changes the
simulation and costs one point-cloud upload per map update.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat, Rgba
from pydrake.math import RigidTransform
from pydrake.perception import BaseField, Fields, PointCloud
from pydrake.systems.framework import LeafSystem

from hexdrake.mapping.layers import CellClass, MapSnapshot

# RGB in [0, 1] per CellClass value (UNKNOWN is not drawn).
CLASS_RGB = np.array(
    [
        [1.0, 1.0, 1.0],  # UNKNOWN white
        [0.1, 0.75, 0.1],  # TRAVERSABLE green
        [0.9, 0.1, 0.1],  # UNTRAVERSABLE red
        [1.0, 0.55, 0.0],  # GROWN orange
        [0.1, 0.2, 0.95],  # FRONTIER blue
    ]
)
WAYPOINT_RGBA = Rgba(0.45, 0.8, 1.0, 1.0)  # light blue
PATH_RGBA = Rgba(1.0, 0.4, 0.75, 1.0)  # pink
TRUE_PATH_RGBA = Rgba(0.0, 0.0, 0.45, 1.0)  # dark blue
EST_PATH_RGBA = Rgba(0.6, 0.0, 0.8, 1.0)  # purple: estimated trajectory


class MapVisualizer(LeafSystem):
    def __init__(self, meshcat: Meshcat, *, period_s: float = 0.2, prefix: str = "exploration"):
        super().__init__()
        self._meshcat = meshcat
        self._prefix = prefix
        self.DeclareAbstractInputPort("map", AbstractValue.Make(MapSnapshot(_empty_layers())))
        self.DeclareAbstractInputPort("path", AbstractValue.Make(np.zeros((0, 2))))
        self.DeclareAbstractInputPort("X_WB_true", AbstractValue.Make(RigidTransform()))
        self.DeclareAbstractInputPort("pose_estimate", AbstractValue.Make(RigidTransform()))
        self._true: list[np.ndarray] = []
        self._est: list[np.ndarray] = []
        self._last_map_time = None
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _publish(self, context) -> None:
        for port, trail, path, rgba in (
            (self.get_input_port(2), self._true, "true_path", TRUE_PATH_RGBA),
            (self.get_input_port(3), self._est, "estimated_path", EST_PATH_RGBA),
        ):
            if port.HasValue(context):
                trail.append(port.Eval(context).translation().copy())
                if len(trail) >= 2:
                    pts = np.array(trail).T
                    self._meshcat.SetLine(f"{self._prefix}/{path}", pts, 3.0, rgba)
        if self.get_input_port(1).HasValue(context):
            path = np.asarray(self.get_input_port(1).Eval(context))
            if len(path) >= 2:
                z = self._path_height(context, path)
                self._meshcat.SetLine(
                    f"{self._prefix}/planned_path", np.vstack([path.T, z]), 4.0, PATH_RGBA
                )
        if not self.get_input_port(0).HasValue(context):
            return
        snap = self.get_input_port(0).Eval(context)
        if snap.time == self._last_map_time:
            return
        self._last_map_time = snap.time
        self.draw_map(snap)

    def _path_height(self, context, path):
        port = self.get_input_port(2)
        z0 = port.Eval(context).translation()[2] if port.HasValue(context) else 0.0
        return np.full(len(path), z0 - 0.05)

    def draw_map(self, snap: MapSnapshot) -> None:
        cloud = map_point_cloud(snap)
        if cloud is not None:
            self._meshcat.SetObject(
                f"{self._prefix}/map", cloud, point_size=float(snap.layers.resolution)
            )
        wp = np.asarray(snap.waypoints)
        if len(wp):
            L = snap.layers
            ij = L.world_to_index(wp)
            ok = L.contains_index(ij)
            z = np.zeros(len(wp))
            z[ok] = np.nan_to_num(L.elevation[ij[ok, 0], ij[ok, 1]])
            c = PointCloud(len(wp), Fields(BaseField.kXYZs))
            c.mutable_xyzs()[:] = np.vstack([wp.T, z + 0.05]).astype(np.float32)
            self._meshcat.SetObject(
                f"{self._prefix}/waypoints",
                c,
                point_size=float(2.5 * L.resolution),
                rgba=WAYPOINT_RGBA,
            )
        else:
            self._meshcat.Delete(f"{self._prefix}/waypoints")


def map_point_cloud(snap: MapSnapshot) -> PointCloud | None:
    """Known cells of a snapshot as a coloured point cloud at their estimated heights."""
    L = snap.layers
    known = L.cell_class != CellClass.UNKNOWN
    if not known.any():
        return None
    ii, jj = np.nonzero(known)
    xy = L.index_to_world(np.stack([ii, jj], axis=1))
    z = np.nan_to_num(L.elevation[ii, jj]) + 0.005
    cloud = PointCloud(len(ii), Fields(BaseField.kXYZs | BaseField.kRGBs))
    cloud.mutable_xyzs()[:] = np.vstack([xy.T, z]).astype(np.float32)
    cloud.mutable_rgbs()[:] = (CLASS_RGB[L.cell_class[ii, jj]] * 255).astype(np.uint8).T
    return cloud


def _empty_layers():
    from hexdrake.mapping.layers import DenseLayers

    z = np.zeros((0, 0))
    return DenseLayers(z, z, z.astype(np.uint8), z, np.zeros(2), 1.0)
