"""A stuck or saturated valve spool, before the HydraulicActuator."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr import faults


class ValveFaults(LeafSystem):
    """The valve commands, one spool ignoring its command while ``active``.

    .. pydrake_system::

        name: ValveFaults
        input_ports:
        - u
        - active
        output_ports:
        - u

    "stuck": the spool stays at the command it had in the step before the fault began (latched
    every `time_step` while the fault is off); "saturated": it is driven to `opening`.
    """

    def __init__(self, num_joints: int, joint: int, mode: str, opening: float, time_step: float):
        super().__init__()
        if not 0 <= joint < num_joints:
            raise ValueError(f"valve fault joint {joint} out of range 0..{num_joints - 1}")
        if mode not in ("stuck", "saturated"):
            raise ValueError(f"valve fault mode must be stuck or saturated, got {mode!r}")
        self._joint, self._mode, self._opening = int(joint), mode, float(opening)
        self.u_input = self.DeclareVectorInputPort("u", num_joints)
        self.active_input = self.DeclareVectorInputPort("active", 1)
        self._held = self.DeclareDiscreteState(1)
        if mode == "stuck":
            self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._latch)
        self.u_output = self.DeclareVectorOutputPort("u", num_joints, self._calc_u)

    def _latch(self, context, discrete_state):
        if self.active_input.Eval(context)[0] <= 0.5:
            discrete_state.set_value(self._held, [self.u_input.Eval(context)[self._joint]])

    def _calc_u(self, context, output: BasicVector):
        u = self.u_input.Eval(context)
        if self.active_input.Eval(context)[0] > 0.5:
            held = (context.get_discrete_state(self._held).get_value()[0]
                    if self._mode == "stuck" else self._opening)
            u = faults.stuck_valve(u, self._joint, held)
        output.SetFromVector(np.asarray(u, dtype=float))
