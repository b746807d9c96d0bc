"""RadioLinkSystem: the team's simulated radio (issue 14), a thin wrapper of
hexdrake.team.link.RadioLink. Per robot an input `tx_<name>` (Mailbox of its packets) and
`X_WB_<name>` (its true pose: range and line of sight are the world's, not the estimate's), and
an output `rx_<name>` (Mailbox of the packets delivered to it); `link_stats` a dict of the
counts. Every link_period_s it takes the new packets, charges each sender's cap and delivers
what is due."""

import copy

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hexdrake.team.link import Mailbox, RadioLink
from hexdrake.team.params import LinkParams


class _State:
    def __init__(self, link: RadioLink, seen: dict, rx: dict):
        self.link, self.seen, self.rx = link, seen, rx

    def __deepcopy__(self, memo):
        link = copy.copy(self.link)  # the world grids are shared, never written
        link.buckets = copy.deepcopy(self.link.buckets, memo)
        link.rng = copy.deepcopy(self.link.rng, memo)
        link.queue = list(self.link.queue)
        link.stats = copy.copy(self.link.stats)
        link.per_robot = {k: dict(v) for k, v in self.link.per_robot.items()}
        link.bytes_per_s = {k: dict(v) for k, v in self.link.bytes_per_s.items()}
        return _State(link, dict(self.seen), dict(self.rx))


class RadioLinkSystem(LeafSystem):
    def __init__(self, names, params: LinkParams, heightfield=None, ceiling=None):
        super().__init__()
        self.names = list(names)
        self.params = params.validate()
        link = RadioLink(self.names, params, heightfield, ceiling)
        self._tx = {n: self.DeclareAbstractInputPort(f"tx_{n}", AbstractValue.Make(Mailbox()))
                    for n in self.names}  # fmt: skip
        self._X = {n: self.DeclareAbstractInputPort(f"X_WB_{n}",
                                                    AbstractValue.Make(RigidTransform()))
                   for n in self.names}  # fmt: skip
        st = _State(link, dict.fromkeys(self.names, 0), {n: Mailbox() for n in self.names})
        self._state = self.DeclareAbstractState(AbstractValue.Make(st))
        deps = {self.abstract_state_ticket(self._state)}
        for n in self.names:
            self.DeclareAbstractOutputPort(
                f"rx_{n}", lambda: AbstractValue.Make(Mailbox()),
                lambda context, output, n=n: output.set_value(self.link_state(context).rx[n]),
                deps,
            )  # fmt: skip
        self.DeclareAbstractOutputPort(
            "link_stats", lambda: AbstractValue.Make(dict()), self._calc_stats, deps
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(params.period_s, 0.0, self._update)

    def link_state(self, context) -> _State:
        return context.get_abstract_state(self._state).get_value()

    def link(self, context) -> RadioLink:
        return self.link_state(context).link

    def _update(self, context, state) -> None:
        st = state.get_mutable_abstract_state(self._state).get_mutable_value()
        now = context.get_time()
        h = np.array([0.0, 0.0, self.params.antenna_height_m])
        positions = {n: self._X[n].Eval(context).translation() + h for n in self.names}
        for n in self.names:
            if not self._tx[n].HasValue(context):
                continue
            box = self._tx[n].Eval(context)
            for pkt in box.since(st.seen[n]):
                st.link.send(pkt, now)
            st.seen[n] = box.end
        for n, pkts in st.link.deliver(now, positions).items():
            if pkts:
                st.rx[n] = st.rx[n].appended(pkts)

    def _calc_stats(self, context, output) -> None:
        link = self.link(context)
        output.set_value({"total": dict(vars(link.stats)), "per_robot": link.per_robot})
