"""When an injected fault is on, from the task sequencer's phase starts."""

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr.faults import fault_active, fault_start_time
from hdlr.systems.messages import SequencerStatus


class FaultWindow(LeafSystem):
    """The on/off signal of one fault, `start_s` after the start of a task phase.

    .. pydrake_system::

        name: FaultWindow
        input_ports:
        - status
        output_ports:
        - active
        - elapsed_s

    ``active`` is 1 from ``phase_start[phase] + start_s`` for ``duration_s`` (hdlr.faults.
    fault_active), else 0; ``elapsed_s`` is the time since the fault began (negative before it,
    -inf while its phase has not begun), so a system can prepare just before it. The
    sequencer's ``status`` is a state output, so reading it here closes no algebraic loop.
    """

    def __init__(self, phase: str, start_s: float, duration_s: float):
        super().__init__()
        if phase not in ("", "orientation", "calibration", "position"):
            raise ValueError(f"fault phase must be '', orientation, calibration or position, "
                             f"got {phase!r}")
        if not duration_s > 0.0:
            raise ValueError(f"fault duration_s must be positive, got {duration_s}")
        self._phase, self._start, self._duration = phase, float(start_s), float(duration_s)
        self.status_input = self.DeclareAbstractInputPort("status", Value(SequencerStatus()))
        self.active_output = self.DeclareVectorOutputPort("active", 1, self._calc_active)
        self.elapsed_s_output = self.DeclareVectorOutputPort("elapsed_s", 1, self._calc_elapsed)

    def _starts(self, context) -> dict:
        return dict(self.status_input.Eval(context).phase_start)

    def _calc_active(self, context, output: BasicVector):
        on = fault_active(context.get_time(), self._starts(context), self._phase, self._start,
                          self._duration)
        output.SetFromVector(np.array([1.0 if on else 0.0]))

    def _calc_elapsed(self, context, output: BasicVector):
        start = fault_start_time(self._starts(context), self._phase, self._start)
        output.SetFromVector(np.array([context.get_time() - start]))
