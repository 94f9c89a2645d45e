"""Where the slab's PD-held prismatic joint is told to be: the slab-bump fault."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class SlabPlacement(LeafSystem):
    """The desired state [x, ẋ] of the slab's prismatic joint: 0 until the fault, `offset_m`
    while ``active``.

    .. pydrake_system::

        name: SlabPlacement
        input_ports:
        - active
        output_ports:
        - x_desired

    Evaluation-scene only: the slab is knocked, the controller is not told.
    """

    def __init__(self, offset_m: float):
        super().__init__()
        self._offset = float(offset_m)
        self.active_input = self.DeclareVectorInputPort("active", 1)
        self.x_desired_output = self.DeclareVectorOutputPort("x_desired", 2, self._calc)

    def _calc(self, context, output: BasicVector):
        on = self.active_input.Eval(context)[0] > 0.5
        output.SetFromVector(np.array([self._offset if on else 0.0, 0.0]))
