"""The operator station in Meshcat: the station's map in the DESIGN.md colours, the robot's pose,
its path (pink) and goal, a goal marker set with two sliders, the status and the last
acknowledgement as control-panel labels, and the buttons Go, Pause, Resume, Save map, Clear map,
Return to start (issue 13). Meshcat binds 127.0.0.1."""

import numpy as np
from pydrake.geometry import Box, MeshcatParams, Rgba, Sphere
from pydrake.math import RigidTransform

from hexdrake.mapping.layers import MapSnapshot
from hexdrake.systems.map_visualizer import PATH_RGBA, map_point_cloud

BUTTONS = {
    "Go": ("goal", True),
    "Pause": ("pause", False),
    "Resume": ("resume", False),
    "Save map": ("save_map", False),
    "Clear map": ("clear_map", False),
    "Return to start": ("return_to_start", False),
}
GOAL_RGBA = Rgba(1.0, 0.0, 1.0, 0.9)
ROBOT_RGBA = Rgba(0.2, 0.2, 0.2, 1.0)


class StationView:
    def __init__(self, port: int | None = None, meshcat=None, extent=(-30.0, 30.0)):
        if meshcat is None:
            from pydrake.geometry import Meshcat

            params = MeshcatParams()
            params.host = "127.0.0.1"
            params.port = port
            meshcat = Meshcat(params)
        self.meshcat = meshcat
        self.url = meshcat.web_url()
        lo, hi = extent
        meshcat.AddSlider("goal x [m]", lo, hi, 0.05, 0.0)
        meshcat.AddSlider("goal y [m]", lo, hi, 0.05, 0.0)
        for name in BUTTONS:
            meshcat.AddButton(name)
        self._clicks = dict.fromkeys(BUTTONS, 0)
        self._labels: dict[str, str] = {}
        meshcat.SetObject("station/goal_marker", Sphere(0.08), GOAL_RGBA)
        meshcat.SetObject("station/robot", Box(0.18, 0.10, 0.06), ROBOT_RGBA)
        self._map_time = None
        self._framed = False
        self._label("status", "status: waiting for the robot")
        self._label("ack", "ack: -")

    def _label(self, slot: str, text: str) -> None:
        """A text line in the control panel (a button that does nothing)."""
        old = self._labels.get(slot)
        if old == text:
            return
        if old is not None:
            self.meshcat.DeleteButton(old)
        self.meshcat.AddButton(text)
        self._labels[slot] = text

    def goal(self) -> list[float]:
        return [
            self.meshcat.GetSliderValue("goal x [m]"),
            self.meshcat.GetSliderValue("goal y [m]"),
        ]

    def pressed(self) -> list[tuple[str, dict]]:
        """Commands of the buttons pressed since the last call."""
        out = []
        for name, (kind, needs_goal) in BUTTONS.items():
            n = self.meshcat.GetButtonClicks(name)
            for _ in range(n - self._clicks[name]):
                out.append((kind, {"goal": self.goal()} if needs_goal else {}))
            self._clicks[name] = n
        return out

    def show_ack(self, a) -> None:
        state = "" if a.accepted else "REFUSED "
        self._label("ack", f"ack {a.command_id} {a.kind}: {state}{a.detail}"[:90])

    def draw(self, station) -> None:
        m = self.meshcat
        gx, gy = self.goal()
        z = 0.0
        if station.pose is not None:
            p = np.asarray(station.pose.position, dtype=float)
            w, x, y, qz = station.pose.quaternion
            from pydrake.common.eigen_geometry import Quaternion

            m.SetTransform("station/robot", RigidTransform(Quaternion(w, x, y, qz), p))
            z = float(p[2]) - 0.1
            if not self._framed:  # look at the robot from above and behind, once
                m.SetCameraPose(p + np.array([-2.5, -3.5, 4.0]), p)
                m.SetSliderValue("goal x [m]", float(p[0]))  # the marker starts at the robot
                m.SetSliderValue("goal y [m]", float(p[1]))
                gx, gy = self.goal()
                self._framed = True
        m.SetTransform("station/goal_marker", RigidTransform([gx, gy, z + 0.1]))
        if station.path is not None and station.path.n_points >= 2:
            pts = np.asarray(station.path.points, dtype=float).T
            m.SetLine("station/path", np.vstack([pts, np.full(pts.shape[1], z)]), 4.0, PATH_RGBA)
        elif station.path is not None:
            m.Delete("station/path")
        r = station.receiver
        if r.map_time != self._map_time and r.tile_count:
            self._map_time = r.map_time
            sm = r.to_map()
            snap = MapSnapshot(sm.dense_all(), sm.waypoints, sm.time)
            cloud = map_point_cloud(snap)
            if cloud is not None:
                m.SetObject("station/map", cloud, point_size=float(r.resolution))
        elif r.tile_count == 0:
            m.Delete("station/map")
        s = station.status
        if s is not None and np.all(np.isfinite(s.goal)):  # the robot's own goal, pink
            m.SetObject("station/robot_goal", Sphere(0.05), PATH_RGBA)
            m.SetTransform("station/robot_goal", RigidTransform([s.goal[0], s.goal[1], z + 0.05]))
        elif s is not None:
            m.Delete("station/robot_goal")
        if s is not None:
            area = f"{s.explored_area_m2:.1f} m2"
            goal = "" if np.isnan(s.goal[0]) else f" goal ({s.goal[0]:.2f}, {s.goal[1]:.2f})"
            res = f" [{s.operator_result}]" if s.operator_result else ""
            self._label("status", f"status: {s.mode}{goal} {area}{res}"[:90])
