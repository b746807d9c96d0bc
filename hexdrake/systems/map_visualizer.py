"""MapVisualizer: draws the elevation map snapshot, waypoints, the planned path and the travelled
paths (true and estimated) in Meshcat, in the colours of thesis Fig. 4 (DESIGN.md conventions).

It publishes at the map rate; drawing happens in a publish event, so it never changes the
simulation and costs one point-cloud upload per map update.

For a replay, start_history() also keeps keyframes: every few seconds a copy of the map (a hidden
point cloud), of the planned path and of the trail segments walked since the last keyframe;
finish_history() then records in the Meshcat animation when each is visible, so scrubbing the
replay shows the map growing and the paths drawn up to that time (a Meshcat animation records
transforms and properties, not geometry, hence hidden objects made visible at their time).
"""

from dataclasses import dataclass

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
HISTORY_BUDGET_POINTS = 250_000  # map cells kept over all keyframes (~40 bytes each in the html)


@dataclass
class KeyFrame:
    """One replay keyframe: the Meshcat paths drawn at `time` and the known cells of its map."""

    time: float  # s, simulated
    map_path: str | None
    known_cells: int
    planned_path: str | None
    trail_paths: list  # this keyframe's segments of the true and estimated trails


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
        self.history: list[KeyFrame] | None = None  # replay keyframes, after start_history()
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
        if self.history is not None and snap.time - self._last_key_t >= self._key_period - 1e-9:
            self._keyframe(context, snap)

    # -- replay keyframes ----------------------------------------------------------------------
    def start_history(self, key_period_s: float = 5.0, budget_points=HISTORY_BUDGET_POINTS):
        """Keeps a keyframe at least every key_period_s of simulated time; the period doubles
        as the kept cells approach budget_points, so a long run's replay stays bounded."""
        self.history = []
        self._key_period = float(key_period_s)
        self._budget = int(budget_points)
        self._next_doubling = self._budget // 2
        self._points = 0
        self._last_key_t = -np.inf
        self._trail_marks = [0, 0]

    def _keyframe(self, context, snap: MapSnapshot) -> None:
        k = len(self.history)
        root = f"{self._prefix}/replay"
        cloud = map_point_cloud(snap)
        map_path = None
        n = 0
        if cloud is not None:
            map_path = f"{root}/map/{k}"
            n = cloud.size()
            self._meshcat.SetObject(map_path, cloud, point_size=float(snap.layers.resolution))
            self._meshcat.SetProperty(map_path, "visible", False)
        planned = None
        if self.get_input_port(1).HasValue(context):
            path = np.asarray(self.get_input_port(1).Eval(context))
            if len(path) >= 2:
                planned = f"{root}/planned_path/{k}"
                z = self._path_height(context, path)
                self._meshcat.SetLine(planned, np.vstack([path.T, z]), 4.0, PATH_RGBA)
                self._meshcat.SetProperty(planned, "visible", False)
        trails = []
        for m, (trail, name, rgba) in enumerate(
            (
                (self._true, "true_path", TRUE_PATH_RGBA),
                (self._est, "estimated_path", EST_PATH_RGBA),
            )
        ):
            seg = trail[max(0, self._trail_marks[m] - 1) :]  # joined to the previous segment
            if len(seg) >= 2:
                p = f"{root}/{name}/{k}"
                self._meshcat.SetLine(p, np.array(seg).T, 3.0, rgba)
                self._meshcat.SetProperty(p, "visible", False)
                trails.append(p)
            self._trail_marks[m] = len(trail)
        self.history.append(KeyFrame(float(snap.time), map_path, n, planned, trails))
        self._last_key_t = float(snap.time)
        self._points += n
        if self._points > self._next_doubling:
            self._key_period *= 2
            self._next_doubling += (self._budget - self._next_doubling) // 2

    def finish_history(self, t_end: float) -> None:
        """Records the keyframes' visibility in the Meshcat animation (call before
        StopRecording): map copy and planned path k from their time to the next keyframe's,
        trail segments from their time on, and the live objects (the final map, waypoints and
        whole paths) only at t_end. The scene left after the calls is the final one."""
        if not self.history:
            return
        m, root = self._meshcat, self._prefix
        times = [kf.time for kf in self.history] + [float(t_end)]
        for k, kf in enumerate(self.history):
            for p in filter(None, (kf.map_path, kf.planned_path)):
                m.SetProperty(p, "visible", False, 0.0)
                m.SetProperty(p, "visible", True, kf.time)
                m.SetProperty(p, "visible", False, times[k + 1])
            for p in kf.trail_paths:
                m.SetProperty(p, "visible", False, 0.0)
                m.SetProperty(p, "visible", True, kf.time)
                m.SetProperty(p, "visible", False, float(t_end))
        for name in ("map", "waypoints", "true_path", "estimated_path", "planned_path"):
            m.SetProperty(f"{root}/{name}", "visible", False, 0.0)
            m.SetProperty(f"{root}/{name}", "visible", True, float(t_end))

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


def _css(rgba: Rgba) -> str:
    return f"rgb({rgba.r() * 255:.0f}, {rgba.g() * 255:.0f}, {rgba.b() * 255:.0f})"


def with_path_legend(html: str) -> str:
    """A Meshcat page (StaticHtml) with a small fixed legend of the path and cell colours."""
    rows = [(_css(c), name) for c, name in (
        (PATH_RGBA, "planned path"), (EST_PATH_RGBA, "estimated path"),
        (TRUE_PATH_RGBA, "true path"), (WAYPOINT_RGBA, "frontier waypoints"),
    )]  # fmt: skip
    cells = [
        (f"rgb({r * 255:.0f}, {g * 255:.0f}, {b * 255:.0f})", c.name.lower())
        for c, (r, g, b) in zip(CellClass, CLASS_RGB, strict=True)
        if c != CellClass.UNKNOWN
    ]
    items = "".join(
        f"<div><span style='display:inline-block;width:1.6em;height:{h};background:{col};"
        f"vertical-align:middle;margin-right:.4em'></span>{name}</div>"
        for (col, name), h in [(r, "0.25em") for r in rows] + [(c, "0.8em") for c in cells]
    )
    legend = (
        "<div id='hexdrake-legend' style='position:fixed;left:10px;bottom:10px;z-index:10;"
        "background:rgba(255,255,255,.85);padding:6px 10px;border-radius:6px;"
        f"font:12px sans-serif;color:#222'>{items}</div>"
    )
    i = html.rfind("</body>")
    return html[:i] + legend + html[i:] if i >= 0 else html + legend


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
