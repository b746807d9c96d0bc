"""LcmQueueReceiver: every message of one LCM channel, in order (Drake's LcmSubscriberSystem keeps
only the latest, so map updates and operator commands would be lost between two updates).

The handler queues the raw bytes as they are dispatched (by whoever pumps the DrakeLcm, and by
this system's own update); the periodic update decodes and checks each one
(hexdrake.messages.decode) and keeps the last `keep` good ones, each with a serial number, in
its abstract state: output `messages` ((serial, message), ...). A refused message is logged
with its reason (logger hexdrake.sharing) and, for a command whose id can be read, listed in
`rejected` ((serial, station, command id, kind, reason), ...) so it can be answered. For the
command channel, `operator_requests` gives the explorer's requests (OperatorRequest, id =
serial).
"""

import logging
from dataclasses import dataclass

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from hexdrake.messages import MessageError, command_t, decode
from hexdrake.planning.exploration import OperatorRequest

log = logging.getLogger("hexdrake.sharing")
EXPLORER_KINDS = {
    command_t.GOAL: "goal",
    command_t.RETURN_TO_START: "return_to_start",
    command_t.PAUSE: "pause",
    command_t.RESUME: "resume",
}


@dataclass(frozen=True)
class _Queue:
    serial: int = 0  # of the last message taken in
    messages: tuple = ()  # ((serial, message), ...), the last `keep`
    rejected: tuple = ()  # ((serial, station, id, kind, reason), ...), the last `keep`


class LcmQueueReceiver(LeafSystem):
    def __init__(self, lcm, channel: str, suffix: str, *, period_s: float = 0.1, keep: int = 64):
        super().__init__()
        self._lcm = lcm
        self._suffix = suffix
        self._keep = int(keep)
        self._inbox: list[bytes] = []
        lcm.Subscribe(channel, self._inbox.append)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_Queue()))
        deps = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort(
            "messages", lambda: AbstractValue.Make(()), self._calc_messages, deps
        )
        self.DeclareAbstractOutputPort(
            "rejected", lambda: AbstractValue.Make(()), self._calc_rejected, deps
        )
        if suffix == "command":
            self.DeclareAbstractOutputPort(
                "operator_requests", lambda: AbstractValue.Make(()), self._calc_requests, deps
            )
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def _update(self, context, state) -> None:
        self._lcm.HandleSubscriptions(0)
        if not self._inbox:
            return
        raw, self._inbox[:] = list(self._inbox), []
        q = context.get_abstract_state(self._state).get_value()
        serial, msgs, rejected = q.serial, list(q.messages), list(q.rejected)
        for data in raw:
            serial += 1
            try:
                msgs.append((serial, decode(self._suffix, data)))
            except MessageError as e:
                log.warning("refused a message on %s: %s", self._suffix, e)
                if self._suffix == "command":
                    rejected.append((serial, *_command_identity(data), str(e)))
        state.get_mutable_abstract_state(self._state).set_value(
            _Queue(serial, tuple(msgs[-self._keep :]), tuple(rejected[-self._keep :]))
        )

    def _queue(self, context) -> _Queue:
        return context.get_abstract_state(self._state).get_value()

    def _calc_messages(self, context, output) -> None:
        output.set_value(self._queue(context).messages)

    def _calc_rejected(self, context, output) -> None:
        output.set_value(self._queue(context).rejected)

    def _calc_requests(self, context, output) -> None:
        out = []
        for serial, c in self._queue(context).messages:
            kind = EXPLORER_KINDS.get(c.kind)
            if kind is not None:
                goal = (float(c.goal[0]), float(c.goal[1])) if kind == "goal" else None
                out.append(OperatorRequest(serial, kind, goal, bool(c.wait_at_goal)))
        output.set_value(tuple(out))


def _command_identity(data: bytes) -> tuple[str, int, int]:
    """(station, id, kind) of a refused command when its fields can be read, else ("", -1, 0)."""
    try:
        c = command_t.decode(bytes(data))
        return str(c.station)[:64], int(c.id), int(c.kind)
    except Exception:  # truncated or another type: nothing to answer
        return "", -1, 0
