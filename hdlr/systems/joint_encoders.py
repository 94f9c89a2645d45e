"""Encoders of the active joints: what the control system knows of the crane."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr import _kernels


class JointEncoders(LeafSystem):
    """Measured angles of the active joints only, with noise and quantization.

    .. pydrake_system::

        name: JointEncoders
        input_ports:
        - plant_state
        - noise
        output_ports:
        - q

    Selects the active joints from the plant state (the passive boom compliance joints have no
    sensor), adds ``noise_std_rad`` times the standard-normal ``noise`` input (a Drake
    RandomSource, so the seed lives in the Context) and rounds to the encoder resolution.
    """

    def __init__(self, num_plant_states, position_indices, resolution_rad, noise_std_rad):
        super().__init__()
        self._indices = np.asarray(position_indices, dtype=int)
        n = len(self._indices)
        self._resolution = float(resolution_rad)
        self._noise_std = float(noise_std_rad)
        self.plant_state_input = self.DeclareVectorInputPort("plant_state", num_plant_states)
        self.noise_input = self.DeclareVectorInputPort("noise", n)
        self.q_output = self.DeclareVectorOutputPort("q", n, self._calc_q)

    def _calc_q(self, context, output: BasicVector):
        q_true = self.plant_state_input.Eval(context)[self._indices]
        output.SetFromVector(
            _kernels.quantize(q_true, self.noise_input.Eval(context), self._noise_std, self._resolution)
        )
