"""TeamMapperSystem: the mapping stage of a team's robot (issue 14): ElevationMapperSystem (the
single robot's stage, SLAM back end included) that also masks its teammates' known footprints
out of its depth cloud (so a teammate is not mapped as a wall) and merges the teammates' map
tiles it receives into its own map (hexdrake.team.merge). Extra inputs: `teammates` ((M, 3)
positions heard over the link) and `team_tiles` (a Mailbox of hexdrake.team.comms.
ReceivedTiles). The tiles received are kept, and merged again after a re-fusion of the SLAM back
end rebuilt tiles of the map (which drops what was merged there)."""

import numpy as np
from pydrake.common.value import AbstractValue

from hexdrake.mapping.depth import transform_points
from hexdrake.systems.elevation_mapper_system import ElevationMapperSystem
from hexdrake.team.link import Mailbox
from hexdrake.team.merge import mask_teammates, merge_received


class _MergeState:
    def __init__(self, seen=0, tiles=None, refusions=0, cells=0, masked=0):
        self.seen = seen  # team_tiles messages merged so far
        self.tiles = tiles if tiles is not None else {}  # (src, ti, tj) -> (q of one tile, step)
        self.refusions = refusions
        self.cells = cells  # cells filled from teammates
        self.masked = masked  # points masked out

    def __deepcopy__(self, memo):
        return _MergeState(self.seen, dict(self.tiles), self.refusions, self.cells, self.masked)


class TeamMapperSystem(ElevationMapperSystem):
    def __init__(self, *args, multi=None, **kwargs):
        super().__init__(*args, **kwargs)
        from hexdrake.team.params import MultiConfig

        self.multi = multi or MultiConfig()
        self._mates = self.DeclareAbstractInputPort(
            "teammates", AbstractValue.Make(np.zeros((0, 3)))
        )
        self._tiles_in = self.DeclareAbstractInputPort("team_tiles", AbstractValue.Make(Mailbox()))
        self._merge_index = self.DeclareAbstractState(AbstractValue.Make(_MergeState()))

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
            if refusions != ms.refusions:  # the back end rebuilt tiles: merge everything again
                ms.refusions = refusions
                new = [*self._kept(ms), *new]
            for rt in new:
                ms.cells += merge_received(st.map, rt.q, rt.height_step)
                for k in range(len(rt.q)):
                    key = (rt.src, int(rt.q.coords[k, 0]), int(rt.q.coords[k, 1]))
                    ms.tiles[key] = (rt.q.take([k]), rt.height_step)
        super()._update(context, state)

    @staticmethod
    def _kept(ms: _MergeState):
        from hexdrake.team.comms import ReceivedTiles

        return [ReceivedTiles(src, q, step) for (src, _, _), (q, step) in ms.tiles.items()]

    def _points_C(self, context) -> np.ndarray:
        p_C = super()._points_C(context)
        if len(p_C) == 0 or not self._mates.HasValue(context):
            return p_C
        mates = np.asarray(self._mates.Eval(context), dtype=float).reshape(-1, 3)
        if len(mates) == 0:
            return p_C
        X_WC = self.GetInputPort("pose_estimate").Eval(context).GetAsMatrix4() @ (
            self._X_BC.GetAsMatrix4()
        )
        p_W = transform_points(X_WC[:3, :3], X_WC[:3, 3], p_C)
        keep = mask_teammates(p_W, mates, self.multi.footprint_radius_m + 0.1,
                              self.multi.mask_height_m)  # fmt: skip
        return p_C[keep]
