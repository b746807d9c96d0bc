"""PathFollowerSystem: the path-following P-laws of thesis 4.4 at 20 Hz, with the tilt guard.

A thin LeafSystem around hexdrake.planning.follower and hexdrake.planning.tilt_guard: the command
[v, w] is discrete state, the follower (path and waypoint index) and the guard abstract state,
all set by one periodic unrestricted update.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import Context, LeafSystem, State

from hexdrake.mapping.layers import CellClass, DenseLayers, empty_snapshot
from hexdrake.planning import FollowerParams, PathFollower
from hexdrake.planning.follower import limit_rates
from hexdrake.planning.tilt_guard import TiltGuard


def yaw_of(X_WB: RigidTransform) -> float:
    """Heading of the body x axis projected on the world xy plane (robust to roll/pitch)."""
    R = X_WB.rotation().matrix()
    return float(np.arctan2(R[1, 0], R[0, 0]))


class PathFollowerSystem(LeafSystem):
    """Inputs `path` ((K, 2) array, world m), `pose_estimate` (RigidTransform X_WB), the
    optional `map` (MapSnapshot, for slowing down near obstacles) and the optional
    `localization_lost` (1 while the localization source has stopped delivering: the robot
    brakes to a stop and holds its path rather than drive on a frozen pose; the run reports the
    time as metrics.json `localization_lost_s`). Outputs `velocity_command`
    [v_forward, w_yaw] and `tilt_alarm` ([x, y, goal x, goal y] while the tilt guard refuses
    the path's goal, else empty; the explorer blacklists that goal). A path that differs from
    the last one restarts waypoint popping.

    layers_cost: a fixed DenseLayers whose `cost` slows the robot when `map` is not connected.
    """

    def __init__(
        self, params: FollowerParams | None = None, layers_cost: DenseLayers | None = None
    ):
        super().__init__()
        self._params = (params or FollowerParams()).validate()
        if layers_cost is not None and not isinstance(layers_cost, DenseLayers):
            raise ValueError(f"layers_cost must be a DenseLayers or None, got {type(layers_cost)}")
        self._layers_cost = layers_cost
        self._path = self.DeclareAbstractInputPort("path", AbstractValue.Make(np.zeros((0, 2))))
        self._pose = self.DeclareAbstractInputPort(
            "pose_estimate", AbstractValue.Make(RigidTransform())
        )
        self._map = self.DeclareAbstractInputPort("map", AbstractValue.Make(empty_snapshot()))
        self._lost = self.DeclareVectorInputPort("localization_lost", 1)
        self._command = self.DeclareDiscreteState(2)
        self._follower = self.DeclareAbstractState(AbstractValue.Make(PathFollower(self._params)))
        self._guard = self.DeclareAbstractState(AbstractValue.Make(TiltGuard(self._params)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._params.period_s, 0.0, self._update)
        self.DeclareStateOutputPort("velocity_command", self._command)
        self.DeclareAbstractOutputPort(
            "tilt_alarm",
            lambda: AbstractValue.Make(np.zeros(0)),
            lambda context, out: out.set_value(self.tilt_guard(context).alarm.copy()),
            {self.abstract_state_ticket(self._guard)},
        )

    def follower(self, context: Context) -> PathFollower:
        """The follower state (path, waypoint index), for logs and tests."""
        return context.get_abstract_state(self._follower).get_value()

    def tilt_guard(self, context: Context) -> TiltGuard:
        """The tilt guard's state (mode, trail, alarm), for logs and tests."""
        return context.get_abstract_state(self._guard).get_value()

    def _cost_at(self, context: Context, p_W: np.ndarray) -> float:
        layers = self._layers_cost
        if self._map.HasValue(context):
            snap = self._map.Eval(context)
            if 0 not in snap.layers.shape:
                layers = snap.layers
        if layers is None:
            return 0.0
        ij = layers.world_to_index(p_W)
        return float(layers.cost[ij[0], ij[1]]) if layers.contains_index(ij) else 0.0

    def _turn_free(self, context: Context, p_W: np.ndarray) -> bool:
        """No UNTRAVERSABLE cell of the map within turn_radius of p_W (always with
        turn_radius 0 or no map)."""
        r = self._params.turn_radius
        if r <= 0 or not self._map.HasValue(context):
            return True
        layers = self._map.Eval(context).layers
        if 0 in layers.shape:
            return True
        res = layers.resolution
        lo = np.floor((p_W - r - layers.origin) / res).astype(int)
        hi = np.floor((p_W + r - layers.origin) / res).astype(int) + 1
        lo, hi = np.maximum(lo, 0), np.minimum(hi, layers.shape)
        if np.any(hi <= lo):
            return True
        c = layers.cell_class[lo[0] : hi[0], lo[1] : hi[1]]
        i, j = np.meshgrid(np.arange(lo[0], hi[0]), np.arange(lo[1], hi[1]), indexing="ij")
        centre = layers.origin + (np.stack([i, j], -1) + 0.5) * res
        near = np.linalg.norm(centre - p_W, axis=-1) <= r
        return not np.any(near & (c == CellClass.UNTRAVERSABLE))

    def _back_free(self, context: Context, p_W: np.ndarray, yaw: float) -> bool:
        """The ground a turn_radius behind the robot centre, across 0.6 turn_radius either
        side, is known and not untraversable (it may back off onto it)."""
        r = self._params.turn_radius
        if r <= 0 or not self._map.HasValue(context):
            return True
        layers = self._map.Eval(context).layers
        if 0 in layers.shape:
            return False
        back = -np.array([np.cos(yaw), np.sin(yaw)])
        side = np.array([-back[1], back[0]])
        pts = [p_W + (r + 0.05) * back + s * 0.6 * r * side for s in np.linspace(-1, 1, 7)]
        ij = layers.world_to_index(np.array(pts))
        inside = np.all((ij >= 0) & (ij < np.array(layers.shape)), axis=1)
        if not inside.all():
            return False
        c = layers.cell_class[ij[:, 0], ij[:, 1]]
        return not np.any((c == CellClass.UNTRAVERSABLE) | (c == CellClass.UNKNOWN))

    def _update(self, context: Context, state: State) -> None:
        follower = PathFollower(**vars(self.follower(context)))  # a copy, not the context's
        follower.path = follower.path.copy()
        if self._path.HasValue(context):
            follower.set_path(self._path.Eval(context))
        else:
            follower.set_path(np.zeros((0, 2)))
        guard = self.tilt_guard(context).copy()
        lost = self._lost.HasValue(context) and self._lost.Eval(context)[0] > 0.5
        if self._pose.HasValue(context) and not lost:
            X_WB = self._pose.Eval(context)
            p_W = X_WB.translation()[:2]
            v0, w0 = follower.v, follower.w
            dt = self._params.period_s
            yaw = yaw_of(X_WB)
            follower.update(p_W, yaw, dt, self._cost_at(context, p_W),
                            self._turn_free(context, p_W), self._back_free(context, p_W, yaw))  # fmt: skip
            roll, pitch, _ = RollPitchYaw(X_WB.rotation()).vector()
            override = guard.update(p_W, yaw_of(X_WB), roll, pitch, follower.path, v0, w0, dt)
            if override is not None:
                follower.v, follower.w = override
                follower.reset_stall(unstick=True)  # the guard moves it, not the turn
        else:  # no pose, or one not to be trusted: brake within the acceleration limits
            follower.v, follower.w = limit_rates(
                0.0, 0.0, follower.v, follower.w, self._params.period_s, self._params
            )
        state.get_mutable_abstract_state(self._follower).set_value(follower)
        state.get_mutable_abstract_state(self._guard).set_value(guard)
        state.get_mutable_discrete_state(self._command).SetFromVector([follower.v, follower.w])
