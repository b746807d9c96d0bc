"""TeamMapperSystem: the mapping stage of a team's robot (issue 14): ElevationMapperSystem (the
single robot's stage, SLAM back end included) that also masks its teammates' known footprints
out of its depth cloud (so a teammate is not mapped as a wall) and merges the teammates' map
tiles it receives into its own map (hexdrake.team.merge). Extra inputs: `teammates` ((M, 3)
positions heard over the link) and `team_tiles` (a Mailbox of hexdrake.team.comms.
ReceivedTiles). The tiles received are kept, and merged again after a re-fusion of the SLAM back
end rebuilt tiles of the map (which drops what was merged there)."""

import numpy as np
from pydrake.common.value import AbstractValue

from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem
from hexdrake.team.link import Mailbox
from hexdrake.team.merge import mask_teammates, merge_received

REMERGE_UPDATES = 10  # map updates (2 s) between merges of all the tiles kept


class _MergeState:
    def __init__(self, seen=0, tiles=None, refusions=0, cells=0, own=None, updates=0):
        self.updates = updates
        self.seen = seen  # team_tiles messages merged so far
        # (src, ti, tj) -> (q of one tile, step, the sender's frame in the robot's or None)
        self.tiles = tiles if tiles is not None else {}
        self.refusions = refusions
        self.cells = cells  # cells filled from teammates
        self.own = own  # (I, J) bool over the bounds' box: cells this robot's own cloud hit

    def __deepcopy__(self, memo):
        own = None if self.own is None else self.own.copy()
        return _MergeState(self.seen, dict(self.tiles), self.refusions, self.cells, own,
                           self.updates)  # fmt: skip


class TeamMapperSystem(ElevationMapperSystem):
    def __init__(self, *args, multi=None, **kwargs):
        super().__init__(*args, **kwargs)
        from hexdrake.team.params import MultiConfig

        self.multi = multi or MultiConfig()
        self._mates = self.DeclareAbstractInputPort(
            "teammates", AbstractValue.Make(np.zeros((0, 4)))
        )
        self._tiles_in = self.DeclareAbstractInputPort("team_tiles", AbstractValue.Make(Mailbox()))
        # the cells the robot's own cloud hit (the team's overlap figure), on the lattice over
        # the exploration bounds' box
        res = self.params.resolution
        own = None
        self._own_origin = np.zeros(2)
        b = kwargs.get("bounds")
        if b is not None:
            b = np.asarray(b, dtype=float).reshape(-1, 2)
            lo = np.floor(b.min(axis=0) / res).astype(int)
            hi = np.ceil(b.max(axis=0) / res).astype(int)
            self._own_origin = lo * res
            own = np.zeros(tuple(hi - lo), dtype=bool)
        self._merge_index = self.DeclareAbstractState(AbstractValue.Make(_MergeState(own=own)))
        self._hit: np.ndarray | None = None  # the cells of the cloud being inserted (transient)

    def merge_state(self, context) -> _MergeState:
        return context.get_abstract_state(self._merge_index).get_value()

    def _update(self, context, state) -> None:
        ms = state.get_mutable_abstract_state(self._merge_index).get_mutable_value()
        st = state.get_mutable_abstract_state(self._state_index).get_mutable_value().state
        if self._tiles_in.HasValue(context):
            box = self._tiles_in.Eval(context)
            new = box.since(ms.seen)
            ms.seen = box.end
            refusions = int(st.counts.get("refusions", 0))
            ms.updates += 1
            # everything kept is merged again after the back end rebuilt tiles, and every
            # REMERGE_UPDATES updates (cells left out under the robot's footprint then)
            if refusions != ms.refusions or ms.updates % REMERGE_UPDATES == 0:
                ms.refusions = refusions
                new = [*self._kept(ms), *new]
            keep_out = None
            if self.GetInputPort("pose_estimate").HasValue(context):
                p = self.GetInputPort("pose_estimate").Eval(context).translation()
                keep_out = (p[0], p[1], self.multi.mask_radius_m)
            for rt in new:
                ms.cells += merge_received(st.map, rt.q, rt.height_step, keep_out, rt.X)
                for k in range(len(rt.q)):
                    key = (rt.src, int(rt.q.coords[k, 0]), int(rt.q.coords[k, 1]))
                    ms.tiles[key] = (rt.q.take([k]), rt.height_step, rt.X)
        self._hit = None
        super()._update(context, state)
        if self._hit is not None and ms.own is not None and len(self._hit):
            ij = self._hit - np.rint(self._own_origin / self.params.resolution).astype(int)
            ok = np.all((ij >= 0) & (ij < ms.own.shape), axis=1)
            ms.own[ij[ok, 0], ij[ok, 1]] = True
        self._hit = None

    def own_cells(self, context):
        """(grid (I, J) bool of the cells this robot's own cloud hit, its origin (2,) m), or
        None without bounds."""
        own = self.merge_state(context).own
        return None if own is None else (own, self._own_origin)

    @staticmethod
    def _kept(ms: _MergeState):
        from hexdrake.team.comms import ReceivedTiles

        return [ReceivedTiles(src, q, step, X) for (src, _, _), (q, step, X) in ms.tiles.items()]

    def _points_C(self, context):
        p_C, sensor = super()._points_C(context)
        if len(p_C) == 0:
            return p_C, sensor
        X_WC = self.GetInputPort("pose_estimate").Eval(context).GetAsMatrix4() @ (
            self._X_BC.GetAsMatrix4()
        )
        R, t = X_WC[:3, :3].astype(p_C.dtype), X_WC[:3, 3].astype(p_C.dtype)
        mates = np.zeros((0, 3))
        if self._mates.HasValue(context):
            mates = np.asarray(self._mates.Eval(context), dtype=float).reshape(-1, 4)[:, :3]
        if len(mates):
            p_W = p_C @ R.T + t
            keep = mask_teammates(p_W, mates, self.multi.mask_radius_m, self.multi.mask_height_m)
            p_C = p_C[keep]
        # the cells of this robot's own cloud (every 4th point: the cells are far coarser)
        sub = p_C[::4] @ R.T + t
        self._hit = np.floor(sub[:, :2] / self.params.resolution).astype(np.int64)
        return p_C, sensor


class TeamCloudMapperSystem(TeamMapperSystem):
    """The team's mapper fed by a deskewed LIDAR sweep (the tracked robot's; CloudMapperSystem's
    constructor): teammates masked out of the sweep, received tiles merged."""

    def __init__(self, params, X_BC, *, period_s: float = 0.2, **kwargs):
        from pydrake.systems.sensors import CameraInfo

        super().__init__(params, CameraInfo(2, 2, 1.0), X_BC, period_s=period_s, **kwargs)


def team_mapper_for(mapper_system: type) -> type:
    """The team's mapper class for a platform's single-robot mapper class."""
    from hexdrake.systems.cloud_mapper_system import CloudMapperSystem

    if issubclass(mapper_system, CloudMapperSystem):
        return TeamCloudMapperSystem
    return TeamMapperSystem
