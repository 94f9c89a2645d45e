"""Motion-based camera-to-robot calibration as a Drake system (eq:Rcfa, eq:Tcfa, eq:camTcalib)."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr.calibration.config import CalibrationConfig
from hdlr.calibration.matching import calibrate
from hdlr.calibration.result import CalibrationResult
from hdlr.calibration.trajectory import DegenerateCalibrationError, PoseTrajectory
from hdlr.systems.messages import MotionCalibration, VisualOdometryStatus


@dataclasses.dataclass(frozen=True)
class _Recording:
    """Samples so far: tuples of (t, 4×4) are immutable and cheap to extend."""

    vo: tuple = ()
    tcp: tuple = ()
    last_vo_frame: int = 0
    vo_status: VisualOdometryStatus = VisualOdometryStatus()
    outcome: MotionCalibration = MotionCalibration()

    def __deepcopy__(self, memo):
        return self  # immutable


def _trajectory(samples: tuple) -> PoseTrajectory:
    if not samples:
        return PoseTrajectory(np.zeros(0), np.zeros((0, 3, 3)), np.zeros((0, 3)))
    times = np.array([t for t, _ in samples])
    T = np.array([T for _, T in samples])
    return PoseTrajectory(times, T[:, :3, :3], T[:, :3, 3])


def calibrate_recording(vo: PoseTrajectory, tcp: PoseTrajectory, vo_status: VisualOdometryStatus,
                        config: CalibrationConfig, max_vo_failure_fraction: float,
                        method: str | None = None) -> tuple[CalibrationResult | None, str]:
    """(result, "") on success, else (failed result or None, reason): the checks the system
    makes before publishing, shared with the CLI's baselines."""
    if vo_status.failure_fraction > max_vo_failure_fraction:
        return None, (f"visual odometry failed on {vo_status.num_failures} of "
                      f"{vo_status.num_frames} frames (> {100 * max_vo_failure_fraction:.0f} %); "
                      f"last reason: {vo_status.last_reason}")
    try:
        result = calibrate(vo, tcp, config, method)
    except DegenerateCalibrationError as error:
        return None, f"degenerate calibration path: {error}"
    if not result.success:
        return result, f"{result.method} matching failed: {result.failure_reason}"
    return result, ""


def outcome_result(outcome: MotionCalibration) -> CalibrationResult | None:
    """The CalibrationResult an outcome publishes: None while idle or recording, the result when
    calibrated, else a result marked failed with the reason and identity transforms."""
    if outcome.phase in ("idle", "recording"):
        return None
    if outcome.calibrated:
        return outcome.result
    if outcome.rejected_result is not None:
        return dataclasses.replace(outcome.rejected_result, success=False,
                                   failure_reason=outcome.failure_reason)
    nan = np.full(3, np.nan)
    return CalibrationResult(
        method="none", success=False, failure_reason=outcome.failure_reason,
        X_BC0=RigidTransform(), R_BC=RotationMatrix(), X_cfa=RigidTransform(),
        X_fm=RigidTransform(), residual_mean_abs=nan, residual_max_abs=nan,
        matching_time_ms=0.0, num_vo_frames=len(outcome.vo) if outcome.vo is not None else 0,
        num_tcp_frames=len(outcome.tcp) if outcome.tcp is not None else 0)


class MotionCalibrator(LeafSystem):
    """Records the VO and rigid-kinematics trajectories along the calibration path and matches them.

    .. pydrake_system::

        name: MotionCalibrator
        input_ports:
        - X_BT_measured
        - vo_status
        - recording
        output_ports:
        - calibration
        - calibration_result
        - calibrated

    Every ``period`` while ``recording`` > 0.5 it appends X_BT_measured (the rigid kinematics of
    the encoders) and each new successfully tracked VO frame (X_C0C with its capture time, from
    ``vo_status``). When ``recording`` falls it runs `hdlr.calibration.calibrate` once (timed in
    the result) and latches a `MotionCalibration` into its state. It refuses to publish (phase
    "failed", a reason, ``calibrated`` = 0) on a degenerate path, failed matching, or when more
    than ``max_vo_failure_fraction`` of the VO frames failed. A new rising edge starts over.
    ``calibration_result`` is the bare `CalibrationResult` for a consumer such as the
    TaskSequencer: None until the calibration is computed, then the result, or on failure a
    result with success False and the reason (never a usable transform).
    """

    def __init__(self, config: CalibrationConfig = CalibrationConfig(),
                 period: float = 1.0 / 30.0, max_vo_failure_fraction: float = 0.2):
        super().__init__()
        self._config = config
        self._max_vo_failure_fraction = max_vo_failure_fraction
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform()))
        self.vo_status_input = self.DeclareAbstractInputPort(
            "vo_status", Value(VisualOdometryStatus()))
        self.recording_input = self.DeclareVectorInputPort("recording", 1)
        self._state = self.DeclareAbstractState(Value(_Recording()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.calibration_output = self.DeclareAbstractOutputPort(
            "calibration", lambda: Value(MotionCalibration()), self._calc_calibration,
            {self.abstract_state_ticket(self._state)})
        self.calibration_result_output = self.DeclareAbstractOutputPort(
            "calibration_result", lambda: Value(object()), self._calc_calibration_result,
            {self.abstract_state_ticket(self._state)})
        self.calibrated_output = self.DeclareVectorOutputPort(
            "calibrated", 1, self._calc_calibrated, {self.abstract_state_ticket(self._state)})

    def _update(self, context, state):
        current = context.get_abstract_state(int(self._state)).get_value()
        recording = self.recording_input.Eval(context)[0] > 0.5
        was_recording = current.outcome.phase == "recording"
        if recording:
            new = current if was_recording else _Recording(
                outcome=MotionCalibration(phase="recording"))
            new = self._record(context, new)
        elif was_recording:
            new = self._finish(context, current)
        else:
            return
        state.get_mutable_abstract_state(int(self._state)).set_value(new)

    def _record(self, context, current: _Recording) -> _Recording:
        t = context.get_time()
        X_BT = self.X_BT_measured_input.Eval(context).GetAsMatrix4()
        vo_status = self.vo_status_input.Eval(context)
        vo = current.vo
        # Only frames of the trajectory that started after recording began, once each.
        if (vo_status.enabled and vo_status.num_frames > current.last_vo_frame
                and vo_status.last_success):
            vo = vo + ((vo_status.frame_time, vo_status.X_C0C.GetAsMatrix4()),)
        return dataclasses.replace(current, vo=vo, tcp=current.tcp + ((t, X_BT),),
                                   last_vo_frame=vo_status.num_frames, vo_status=vo_status)

    def _finish(self, context, current: _Recording) -> _Recording:
        vo, tcp = _trajectory(current.vo), _trajectory(current.tcp)
        result, reason = calibrate_recording(vo, tcp, current.vo_status, self._config,
                                             self._max_vo_failure_fraction)
        outcome = MotionCalibration(
            phase="failed" if reason else "calibrated",
            result=None if reason else result, failure_reason=reason,
            rejected_result=result if reason else None, vo=vo, tcp=tcp,
            num_vo_frames_offered=current.vo_status.num_frames,
            num_vo_failures=current.vo_status.num_failures,
            calibration_time=context.get_time())
        return dataclasses.replace(current, outcome=outcome)

    def _calc_calibration(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().outcome)

    def _calc_calibration_result(self, context, output):
        outcome = context.get_abstract_state(int(self._state)).get_value().outcome
        output.set_value(outcome_result(outcome))

    def _calc_calibrated(self, context, output: BasicVector):
        outcome = context.get_abstract_state(int(self._state)).get_value().outcome
        output.SetFromVector([1.0 if outcome.calibrated else 0.0])
