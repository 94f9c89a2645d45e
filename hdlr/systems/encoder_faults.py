"""A spike on one joint encoder, after the JointEncoders."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr import faults


class EncoderFaults(LeafSystem):
    """The encoder angles, one joint off by `magnitude_rad` while ``active``.

    .. pydrake_system::

        name: EncoderFaults
        input_ports:
        - q
        - active
        output_ports:
        - q
    """

    def __init__(self, num_joints: int, joint: int, magnitude_rad: float):
        super().__init__()
        if not 0 <= joint < num_joints:
            raise ValueError(f"encoder fault joint {joint} out of range 0..{num_joints - 1}")
        self._joint, self._magnitude = int(joint), float(magnitude_rad)
        self.q_input = self.DeclareVectorInputPort("q", num_joints)
        self.active_input = self.DeclareVectorInputPort("active", 1)
        self.q_output = self.DeclareVectorOutputPort("q", num_joints, self._calc_q)

    def _calc_q(self, context, output: BasicVector):
        q = self.q_input.Eval(context)
        if self.active_input.Eval(context)[0] > 0.5:
            q = faults.encoder_spike(q, self._joint, self._magnitude)
        output.SetFromVector(np.asarray(q, dtype=float))
