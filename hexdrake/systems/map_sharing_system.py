"""MapSharingSystem: the robot's messages for an operator station (issue 13) as output ports that
LcmPublisherSystems send: `map_update` (hexdrake.sharing.MapSender on the mapper's
`elevation_map`: changed tiles of the shared window, through the token bucket), `pose_message`,
`path_message` and `status_message`.

Its state (the sender: what was sent, sequence numbers, the bucket) lives in the Context. A new
map instance on `elevation_map` (a clear) starts a new epoch; RESEND and REFRESH commands on
`commands` ((serial, command_t), ... from an LcmQueueReceiver) queue the tiles asked for.
"""

import copy
import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.messages import command_t, map_update_t, path_t, pose_t, status_t
from hexdrake.sharing import MapSender, SharingParams


@dataclass
class _SharingState:
    sender: MapSender
    map_instance: int | None = None
    last_command: int = 0  # serial of the last command handled
    message: map_update_t | None = None
    explored_area_m2: float = 0.0

    def __deepcopy__(self, memo):
        return _SharingState(
            copy.deepcopy(self.sender, memo),
            self.map_instance,
            self.last_command,
            self.message,  # never modified once made
            self.explored_area_m2,
        )


class MapSharingSystem(LeafSystem):
    def __init__(self, params: SharingParams, resolution: float, tile_cells: int):
        super().__init__()
        self.params = params.validate()
        self._map = self.DeclareAbstractInputPort("elevation_map", AbstractValue.Make(object()))
        self._pose = self.DeclareAbstractInputPort(
            "pose_estimate", AbstractValue.Make(RigidTransform())
        )
        self._path = self.DeclareAbstractInputPort("path", AbstractValue.Make(np.zeros((0, 2))))
        self._goal = self.DeclareVectorInputPort("goal", 2)
        self._status = self.DeclareAbstractInputPort("exploration_status", AbstractValue.Make({}))
        self._commands = self.DeclareAbstractInputPort("commands", AbstractValue.Make(()))
        sender = MapSender(params, resolution, tile_cells)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_SharingState(sender)))
        deps = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "map_update", lambda: AbstractValue.Make(map_update_t()), self._calc_map, deps
        )
        self.DeclareAbstractOutputPort(
            "pose_message", lambda: AbstractValue.Make(pose_t()), self._calc_pose
        )
        self.DeclareAbstractOutputPort(
            "path_message", lambda: AbstractValue.Make(path_t()), self._calc_path
        )
        self.DeclareAbstractOutputPort(
            "status_message", lambda: AbstractValue.Make(status_t()), self._calc_status
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(params.map_period_s, 0.0, self._update)

    def sharing_state(self, context) -> _SharingState:
        return context.get_abstract_state(self._state).get_value()

    def mutable_sharing_state(self, context) -> _SharingState:
        """The state in `context` (this system's, mutable), for the end of a run's flush."""
        return context.get_mutable_abstract_state(self._state).get_mutable_value()

    def _update(self, context, state) -> None:
        st = state.get_mutable_abstract_state(self._state).get_mutable_value()
        now = context.get_time()
        if self._commands.HasValue(context):
            for serial, c in self._commands.Eval(context):
                if serial <= st.last_command:
                    continue
                st.last_command = serial
                if c.kind == command_t.RESEND:
                    st.sender.request_resend(c.seqs)
                elif c.kind == command_t.REFRESH:
                    st.sender.request_refresh()
        if not (self._map.HasValue(context) and self._pose.HasValue(context)):
            return
        m = self._map.Eval(context)
        if not hasattr(m, "read_tiles"):
            return  # a user's own map without tile access: nothing to share
        if st.map_instance is not None and m.instance != st.map_instance:
            st.sender.new_epoch()  # the map was cleared
        st.map_instance = m.instance
        p_W = self._pose.Eval(context).translation()
        msg = st.sender.update(m, p_W, now)
        if msg is not None:
            st.message = msg
        st.explored_area_m2 = _explored_area(m)

    def _calc_map(self, context, output) -> None:
        msg = self.sharing_state(context).message
        output.set_value(msg if msg is not None else _heartbeat(self.params))

    def _calc_pose(self, context, output) -> None:
        X = self._pose.Eval(context) if self._pose.HasValue(context) else RigidTransform()
        m = pose_t()
        m.utime = _utime(context)
        m.position = [float(v) for v in X.translation()]
        m.quaternion = [float(v) for v in X.rotation().ToQuaternion().wxyz()]
        output.set_value(m)

    def _calc_path(self, context, output) -> None:
        m = path_t()
        m.utime = _utime(context)
        path = np.asarray(self._path.Eval(context)) if self._path.HasValue(context) else ()
        m.n_points = len(path)
        m.points = [[float(a), float(b)] for a, b in np.asarray(path).reshape(-1, 2)]
        m.goal = _goal(self._goal.Eval(context)) if self._goal.HasValue(context) else [math.nan] * 2
        output.set_value(m)

    def _calc_status(self, context, output) -> None:
        st = self.sharing_state(context)
        s = self._status.Eval(context) if self._status.HasValue(context) else {}
        m = status_t()
        m.utime = _utime(context)
        m.mode = str(s.get("mode", "unknown"))
        m.event = str(s.get("event", ""))[:200]
        goal = s.get("goal")
        m.goal = [math.nan] * 2 if goal is None else [float(goal[0]), float(goal[1])]
        m.explored_area_m2 = float(st.explored_area_m2)
        m.map_epoch = st.sender.epoch
        m.map_seq = st.sender.seq - 1
        m.operator_command = int(s.get("operator_command", -1))
        m.operator_result = str(s.get("operator_result", ""))
        m.paused = bool(s.get("paused", False))
        output.set_value(m)


def _utime(context) -> int:
    return int(round(context.get_time() * 1e6))


def _goal(g) -> list[float]:
    g = np.asarray(g, dtype=float).reshape(-1)
    return [float(g[0]), float(g[1])] if np.all(np.isfinite(g[:2])) else [math.nan] * 2


def _heartbeat(params: SharingParams) -> map_update_t:
    """Before the first update: a map update of no tile that no receiver applies (seq -1 is
    refused by the codec), so LcmPublisherSystem has something to send."""
    m = map_update_t()
    m.seq = -1
    m.resolution, m.tile_cells, m.height_step = 1.0, 1, params.height_step_m
    return m


def _explored_area(m) -> float:
    """Known cells of the whole map, m^2."""
    b = m.known_bounds()
    if b is None:
        return 0.0
    T = m.params.tile_cells
    step = T * m.resolution
    t0 = [int(round(b[0] / step)), int(round(b[1] / step))]
    n = [int(round((b[2] - b[0]) / step)), int(round((b[3] - b[1]) / step))]
    _, elev, _, _, _ = m.read_tiles(t0[0], t0[1], n[0], n[1])
    return float(np.count_nonzero(np.isfinite(elev))) * m.resolution**2
