"""RGB-D visual odometry as a Drake system: the camera trajectory X_C0C while enabled."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from hdlr.perception.odometry import OdometryState, VisualOdometryConfig, initial_odometry_state, odometry_step
from hdlr.systems.messages import VisualOdometryStatus


@dataclasses.dataclass(frozen=True)
class _State:
    odometry: OdometryState
    status: VisualOdometryStatus

    def __deepcopy__(self, memo):
        return self  # immutable; the reference frame's arrays are never written


class VisualOdometry(LeafSystem):
    """Keyframe RGB-D odometry of the eye-in-hand camera.

    .. pydrake_system::

        name: VisualOdometry
        input_ports:
        - color_image
        - depth_image_32f
        - enabled
        output_ports:
        - X_C0C
        - status

    Every ``period`` (30 Hz) while ``enabled`` > 0.5, one frame is tracked by
    `hdlr.perception.odometry.odometry_step` against its keyframe (by default the first frame of
    the path: ICP on filtered depth, started from the last pose), with the static
    ``valid_mask`` (False on the tool and flange, see `hdlr.perception.tool_mask`). C0 is the
    first frame after ``enabled`` rises; a rising edge starts a new trajectory. While disabled no
    image is requested, so the camera is not rendered.
    """

    def __init__(self, K: np.ndarray, config: VisualOdometryConfig = VisualOdometryConfig(),
                 valid_mask: np.ndarray | None = None, period: float = 1.0 / 30.0,
                 clock_offset_s: float = 0.0):
        super().__init__()
        # Frames are stamped by the camera's clock: simulation time + clock_offset_s (camera minus
        # encoder clock); the calibrator pairs them with encoder samples by these stamps.
        self._clock_offset = float(clock_offset_s)
        self._K = np.asarray(K, dtype=float)
        self._config = config
        self._valid_mask = None if valid_mask is None else np.asarray(valid_mask, dtype=bool)
        self.color_image_input = self.DeclareAbstractInputPort(
            "color_image", Value(ImageRgba8U()))
        self.depth_image_32f_input = self.DeclareAbstractInputPort(
            "depth_image_32f", Value(ImageDepth32F()))
        self.enabled_input = self.DeclareVectorInputPort("enabled", 1)
        self._state = self.DeclareAbstractState(
            Value(_State(initial_odometry_state(), VisualOdometryStatus())))
        self.period_s = period  # the update period, for wiring checks
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.X_C0C_output = self.DeclareAbstractOutputPort(
            "X_C0C", lambda: Value(RigidTransform()), self._calc_X_C0C,
            {self.abstract_state_ticket(self._state)})
        self.status_output = self.DeclareAbstractOutputPort(
            "status", lambda: Value(VisualOdometryStatus()), self._calc_status,
            {self.abstract_state_ticket(self._state)})

    def _update(self, context, state):
        current = context.get_abstract_state(int(self._state)).get_value()
        enabled = self.enabled_input.Eval(context)[0] > 0.5
        if not enabled:
            if current.status.enabled:
                new = _State(current.odometry,
                             dataclasses.replace(current.status, enabled=False))
                state.get_mutable_abstract_state(int(self._state)).set_value(new)
            return
        odometry = current.odometry if current.status.enabled else initial_odometry_state()
        color = self.color_image_input.Eval(context).data
        if color.size == 0:  # a dropped frame: nothing to track; the next one bridges the gap
            if not current.status.enabled:
                state.get_mutable_abstract_state(int(self._state)).set_value(_State(
                    odometry, dataclasses.replace(current.status, enabled=True, num_frames=0, num_failures=0)))
            return
        depth = self.depth_image_32f_input.Eval(context).data
        odometry, result = odometry_step(odometry, color, depth[:, :, 0], self._K,
                                         self._config, self._valid_mask)
        last_reason = result.reason if not result.success else (
            current.status.last_reason if current.status.enabled else "")
        status = VisualOdometryStatus(
            enabled=True, num_frames=odometry.num_frames, num_failures=odometry.num_failures,
            last_success=result.success, last_reason=last_reason,
            frame_time=context.get_time() + self._clock_offset, X_C0C=odometry.X_C0C)
        state.get_mutable_abstract_state(int(self._state)).set_value(_State(odometry, status))

    def _calc_X_C0C(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().odometry.X_C0C)

    def _calc_status(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().status)
