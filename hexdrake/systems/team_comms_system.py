"""TeamCommsSystem: one robot's messages to and from its teammates (issue 14), a thin wrapper of
hexdrake.team.comms.TeamComms. Inputs `elevation_map` (the robot's live map), `pose_estimate`,
`goal` (the explorer's, its claim) and `rx` (a Mailbox of the link's packets for it); outputs
`tx` (a Mailbox of its packets for the link), `team_tiles` (a Mailbox of the teammates' map
tiles to merge), `teammates` ((M, 4) [x, y, z, going] of those heard within 3 s) and `claims` ((M, 2) their
claimed goals), `higher` ((K, 7) the teammates listed before it that are going somewhere: position,
heading, claimed goal; hexdrake.team.comms.TeamComms.higher_now). The state (sender, receivers, what was heard) lives in the Context."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.team.comms import TeamComms
from hexdrake.team.link import Mailbox


class _State:
    def __init__(self, comms, tx=None, tiles=None, rx_seen=0):
        self.comms = comms
        self.tx = tx or Mailbox()
        self.tiles = tiles or Mailbox()
        self.rx_seen = rx_seen

    def __deepcopy__(self, memo):
        import copy

        return _State(copy.deepcopy(self.comms, memo), self.tx, self.tiles, self.rx_seen)


class TeamCommsSystem(LeafSystem):
    def __init__(self, comms: TeamComms, period_s: float = 0.1):
        super().__init__()
        self.comms = comms
        self._map = self.DeclareAbstractInputPort("elevation_map", AbstractValue.Make(object()))
        self._pose = self.DeclareAbstractInputPort(
            "pose_estimate", AbstractValue.Make(RigidTransform())
        )
        self._goal = self.DeclareVectorInputPort("goal", 2)
        # the explorer's path (optional): its next metres go with the claim
        self._path = self.DeclareAbstractInputPort("path", AbstractValue.Make(np.zeros((0, 2))))
        self._rx = self.DeclareAbstractInputPort("rx", AbstractValue.Make(Mailbox()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_State(comms.initial_state())))
        deps = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "tx", lambda: AbstractValue.Make(Mailbox()), self._calc_tx, deps
        )
        self.DeclareAbstractOutputPort(
            "team_tiles", lambda: AbstractValue.Make(Mailbox()), self._calc_tiles, deps
        )
        self.DeclareAbstractOutputPort(
            "teammates", lambda: AbstractValue.Make(np.zeros((0, 4))), self._calc_mates, deps
        )
        self.DeclareAbstractOutputPort(
            "claims", lambda: AbstractValue.Make(np.zeros((0, 2))), self._calc_claims, deps
        )
        self.DeclareAbstractOutputPort(
            "higher", lambda: AbstractValue.Make(np.zeros((0, 7))), self._calc_higher, deps
        )
        # unknown start poses: the teammates listed before it heard whose frame is not found
        self.DeclareVectorOutputPort("frames_pending", 1, self._calc_pending, deps)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)

    def comms_state(self, context):
        return context.get_abstract_state(self._state).get_value().comms

    def _update(self, context, state) -> None:
        st = state.get_mutable_abstract_state(self._state).get_mutable_value()
        now = context.get_time()
        if self._rx.HasValue(context):
            box = self._rx.Eval(context)
            new = box.since(st.rx_seen)
            st.rx_seen = box.end
            tiles = self.comms.receive(st.comms, new, now)
            if tiles:
                st.tiles = st.tiles.appended(tiles, keep=500)
        m = self._map.Eval(context) if self._map.HasValue(context) else None
        X = self._pose.Eval(context) if self._pose.HasValue(context) else RigidTransform()
        goal = self._goal.Eval(context) if self._goal.HasValue(context) else np.full(2, np.nan)
        path = self._path.Eval(context) if self._path.HasValue(context) else None
        found = self.comms.register(st.comms, m, X.translation(), now)  # unknown start poses
        if found:
            st.tiles = st.tiles.appended(found, keep=500 + len(found))
        out = self.comms.send(st.comms, now, m, X.translation(), goal, path)
        if out:
            st.tx = st.tx.appended(out)

    def _calc_tx(self, context, output) -> None:
        output.set_value(context.get_abstract_state(self._state).get_value().tx)

    def _calc_tiles(self, context, output) -> None:
        output.set_value(context.get_abstract_state(self._state).get_value().tiles)

    def _calc_mates(self, context, output) -> None:
        output.set_value(self.comms.teammates_now(self.comms_state(context), context.get_time()))

    def _calc_claims(self, context, output) -> None:
        output.set_value(self.comms.claims_now(self.comms_state(context), context.get_time()))

    def _calc_pending(self, context, output) -> None:
        n = self.comms.pending_higher(self.comms_state(context), context.get_time())
        output.SetFromVector([float(n)])

    def _calc_higher(self, context, output) -> None:
        output.set_value(self.comms.higher_now(self.comms_state(context), context.get_time()))
