"""FaultGate: a signal passed through unchanged except inside a fault window [t0, t1) of simulated
time (the scenario's `faults:` section, docs/faults.md), where it is either replaced by a fixed
value (an empty depth image: no frame; an all-NaN one; a featureless colour image) or held at
the last value seen before the window (a sensor that stopped: its pose and stamp freeze).

Inserted between a sensor's output and its consumers by hexdrake.diagrams.faults; no stage knows
it is there. The held value is the gate's state (refreshed at the sensor's own rate outside the
window), so two contexts of one diagram are independent.
"""

import copy

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

MODES = ("replace", "hold")


class FaultGate(LeafSystem):
    """`u` -> `y`: y = u outside [t0, t1); inside, `replacement` (mode replace) or the value of u
    at the gate's last refresh before t0 (mode hold, refreshed every `hold_period_s`).

    model: an AbstractValue (abstract ports: images, poses) or an int (a vector port's size).
    """

    def __init__(self, model, window, mode: str, replacement=None, hold_period_s: float = 0.0):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"FaultGate mode must be one of {MODES}, got {mode!r}")
        t0, t1 = (float(v) for v in window)
        if not (0.0 <= t0 < t1):
            raise ValueError(f"fault window must be [t0, t1] with 0 <= t0 < t1 s, got {window}")
        if mode == "replace" and replacement is None:
            raise ValueError("FaultGate mode replace needs a replacement value")
        if mode == "hold" and not hold_period_s > 0:
            raise ValueError(f"FaultGate mode hold needs hold_period_s > 0, got {hold_period_s}")
        self.window, self.mode = (t0, t1), mode
        self._vector = isinstance(model, int)
        self._replacement = replacement
        if self._vector:
            self._u = self.DeclareVectorInputPort("u", model)
            self.DeclareVectorOutputPort("y", model, self._calc_vector)
        else:
            self._u = self.DeclareAbstractInputPort("u", model)
            self.DeclareAbstractOutputPort("y", lambda: model.Clone(), self._calc_abstract)
        self._held = None
        if mode == "hold":
            if self._vector:
                self._held = self.DeclareDiscreteState(BasicVector(np.zeros(model)))
            else:
                self._held = self.DeclareAbstractState(model.Clone())
            self.DeclareInitializationUnrestrictedUpdateEvent(self._refresh)
            self.DeclarePeriodicUnrestrictedUpdateEvent(hold_period_s, 0.0, self._refresh)

    def active(self, t: float) -> bool:
        return self.window[0] <= t < self.window[1]

    def _refresh(self, context, state) -> None:
        if self.active(context.get_time()):
            return  # keep the value from before the window
        if self._vector:
            state.get_mutable_discrete_state(self._held).set_value(self._u.Eval(context))
        else:
            value = copy.copy(self._u.Eval(context))
            state.get_mutable_abstract_state(self._held).set_value(value)

    def _calc_vector(self, context, output) -> None:
        if not self.active(context.get_time()):
            output.SetFromVector(self._u.Eval(context))
        elif self.mode == "hold":
            output.SetFromVector(context.get_discrete_state(self._held).get_value())
        else:
            output.SetFromVector(np.asarray(self._replacement, dtype=float))

    def _calc_abstract(self, context, output) -> None:
        if not self.active(context.get_time()):
            output.set_value(self._u.Eval(context))
        elif self.mode == "hold":
            output.set_value(context.get_abstract_state(self._held).get_value())
        else:
            output.set_value(self._replacement)
