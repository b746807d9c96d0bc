"""MapRegistrationSystem: scan-to-map drift correction between localization and the map users.

At the map rate it places the depth image's cloud with the corrected pose, registers it against
the elevation map's last snapshot (hexdrake.localization.map_registration) and updates the
correction; between updates it applies the correction to every pose of the localization source.
Its `pose_estimate` is what the mapper, the explorer and the follower use, so the robot plans and
walks in the frame its map is built in. Not in the thesis (DESIGN.md: the map is built with the
T265 pose); `localization.map_registration.enabled: false` restores that.

Inputs: depth_image (ImageDepth32F), pose_estimate (RigidTransform, the source's), map
(MapSnapshot). Outputs: pose_estimate (corrected RigidTransform), correction [yaw, tx, ty, tz].
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.sensors import CameraInfo, ImageDepth32F

from hexdrake.localization.map_registration import (
    DriftCorrection,
    MapRegistrationParams,
    register_scan,
)
from hexdrake.mapping import MapParams
from hexdrake.mapping.depth import depth_to_points_C, transform_points
from hexdrake.mapping.layers import MapSnapshot
from hexdrake.systems.elevation_mapper_system import pinhole

STATE_SIZE = DriftCorrection.STATE_SIZE


class MapRegistrationSystem(LeafSystem):
    def __init__(
        self,
        params: MapRegistrationParams,
        map_params: MapParams,
        camera_info: CameraInfo,
        X_BC: RigidTransform,
        *,
        period_s: float = 0.2,
        min_depth: float = 0.2,
    ):
        super().__init__()
        self.params = params
        self.map_params = map_params
        self._intrinsics = pinhole(camera_info)
        self._X_BC = RigidTransform(X_BC)
        self._min_depth = min_depth
        self.last_result = None  # the last scan's RegistrationResult (diagnostics)
        self.DeclareAbstractInputPort("depth_image", AbstractValue.Make(ImageDepth32F()))
        self.DeclareAbstractInputPort("pose_estimate", AbstractValue.Make(RigidTransform()))
        self.DeclareAbstractInputPort("map", AbstractValue.Make(MapSnapshot(_no_layers())))
        self._state = self.DeclareDiscreteState(BasicVector(np.zeros(STATE_SIZE)))
        self.DeclareAbstractOutputPort(
            "pose_estimate",
            lambda: AbstractValue.Make(RigidTransform()),
            self._calc_pose,
            prerequisites_of_calc={
                self.input_port_ticket(self.get_input_port(1).get_index()),
                self.discrete_state_ticket(self._state),
            },
        )
        self.DeclareStateOutputPort("correction", self._state)  # first 4: yaw, tx, ty, tz
        if params.enabled:
            self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)

    def _correction(self, x) -> DriftCorrection:
        c = DriftCorrection(self.params)
        c.set_state(x)
        return c

    def _apply(self, x, X_raw: RigidTransform) -> RigidTransform:
        c = self._correction(x)
        p, R = c.apply(X_raw.translation(), X_raw.rotation().matrix())
        return RigidTransform(RotationMatrix(_orthonormal(R)), p)

    def correction_offset(self, context, X_source: RigidTransform) -> np.ndarray:
        """corrected - source position of a source pose under the current correction (m)."""
        x = context.get_discrete_state(self._state).get_value()
        return self._apply(x, X_source).translation() - X_source.translation()

    def _calc_pose(self, context, output) -> None:
        x = context.get_discrete_state(self._state).get_value()
        output.set_value(self._apply(x, self.get_input_port(1).Eval(context)))

    def _update(self, context, discrete_state) -> None:
        x = np.array(context.get_discrete_state(self._state).get_value())
        X_raw = self.get_input_port(1).Eval(context)
        corr = self._correction(x)
        X_WB = self._apply(x, X_raw)
        p_WB = np.array(X_WB.translation())
        corr.predict(p_WB)
        depth_port, map_port = self.get_input_port(0), self.get_input_port(2)
        if depth_port.HasValue(context) and map_port.HasValue(context):
            layers = map_port.Eval(context).layers
            if layers.elevation.size:
                result = self._register(depth_port.Eval(context).data, X_WB, layers)
                self.last_result = result
                corr.update(result, p_WB)
        discrete_state.get_mutable_vector(self._state).SetFromVector(corr.state())

    def _register(self, depth, X_WB: RigidTransform, layers):
        mp = self.map_params
        fx, fy, cx, cy = self._intrinsics
        p_C, rows = depth_to_points_C(
            depth, fx, fy, cx, cy, min_depth=self._min_depth, max_depth=mp.sensor_range,
            stride=self.params.stride, return_rows=True,
        )  # fmt: skip
        X_WC = X_WB @ self._X_BC
        p_W = transform_points(X_WC.rotation().matrix(), X_WC.translation(), p_C)
        clipped = rows < self.params.top_margin_px
        # the map window around the robot: sensor range plus the search
        res = layers.resolution
        half = mp.sensor_range + self.params.search_xy + res
        lo = np.floor((X_WB.translation()[:2] - half - layers.origin) / res).astype(int)
        hi = np.ceil((X_WB.translation()[:2] + half - layers.origin) / res).astype(int)
        lo = np.clip(lo, 0, layers.shape)
        hi = np.clip(hi, 0, layers.shape)
        s = (slice(lo[0], hi[0]), slice(lo[1], hi[1]))
        return register_scan(
            p_W.astype(np.float64), X_WC.translation(), X_WB.translation(),
            layers.elevation[s], layers.variance[s], layers.origin + lo * res, res, self.params,
            sensor_range=mp.sensor_range, body_radius=mp.body_radius, body_height=mp.body_height,
            clipped=clipped,
        )  # fmt: skip


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ vt


def _no_layers():
    from hexdrake.mapping.layers import DenseLayers

    z = np.zeros((0, 0))
    return DenseLayers(z, z, z.astype(np.uint8), z, np.zeros(2), 1.0)
