"""A pose signal that stops updating: the oracle odometry losing track."""

from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


class FrozenPose(LeafSystem):
    """Passes ``X`` through, or while ``active`` the last value latched before the fault.

    .. pydrake_system::

        name: FrozenPose
        input_ports:
        - X
        - active
        output_ports:
        - X

    The value is latched at `period_s` (the consumer's rate) while the fault is off.
    """

    def __init__(self, period_s: float):
        super().__init__()
        self.X_input = self.DeclareAbstractInputPort("X", Value(RigidTransform()))
        self.active_input = self.DeclareVectorInputPort("active", 1)
        self._held = self.DeclareAbstractState(Value(RigidTransform()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._latch)
        self.X_output = self.DeclareAbstractOutputPort(
            "X", lambda: Value(RigidTransform()), self._calc)

    def _active(self, context) -> bool:
        return self.active_input.Eval(context)[0] > 0.5

    def _latch(self, context, state):
        if not self._active(context):
            state.get_mutable_abstract_state(int(self._held)).set_value(self.X_input.Eval(context))

    def _calc(self, context, output):
        output.set_value(context.get_abstract_state(int(self._held)).get_value()
                         if self._active(context) else self.X_input.Eval(context))
