import dataclasses
import math

import numpy as np
from pydrake.systems.analysis import Simulator

from hdlr.calibration.config import CalibrationConfig
from hdlr.calibration.path import CalibrationPathConfig
from hdlr.calibration.synthetic import SyntheticCalibrationConfig, make_synthetic_case
from hdlr.kinematics import rotation_angle
from hdlr.systems.messages import VisualOdometryStatus
from hdlr.systems.motion_calibrator import MotionCalibrator

PERIOD = 1.0 / 30.0
# A 6 s path keeps the Python loop short; the matching floors hold for it too.
SHORT_PATH = CalibrationPathConfig(segment_durations=[2.0, 4.0])


def _feed(case, config=CalibrationConfig(), failures=None, recording_until=None):
    """Plays a synthetic recording into the calibrator through its ports, as the VO system and
    the kinematics would, then lowers `recording`; returns (dut, context)."""
    dut = MotionCalibrator(config, PERIOD)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    vo, tcp = case.vo, case.tcp
    end = tcp.times[-1] if recording_until is None else recording_until
    dut.recording_input.FixValue(context, [1.0])
    frames = 0
    for t in np.arange(0.0, end + 1e-9, PERIOD):
        # The VO status holds the latest frame captured up to now (it runs one period ahead).
        seen = np.flatnonzero(vo.times <= t - PERIOD + 1e-9)
        if len(seen):
            j = seen[-1]
            frames = j + 1
            status = VisualOdometryStatus(
                enabled=True, num_frames=frames, last_success=True, frame_time=vo.times[j],
                num_failures=0 if failures is None else int(failures * frames),
                last_reason="" if failures is None else "cv2 odometry did not converge",
                X_C0C=vo.pose(j))
        else:
            status = VisualOdometryStatus(enabled=True)
        dut.vo_status_input.FixValue(context, status)
        i = min(np.searchsorted(tcp.times, t), len(tcp) - 1)
        dut.X_BT_measured_input.FixValue(context, tcp.pose(i))
        simulator.AdvanceTo(t)
    assert dut.calibration_output.Eval(context).phase == "recording"
    dut.recording_input.FixValue(context, [0.0])
    simulator.AdvanceTo(context.get_time() + 1.5 * PERIOD)
    return dut, context


def test_calibrates_a_synthetic_path():
    case = make_synthetic_case(np.random.default_rng(3), SyntheticCalibrationConfig(
        path=SHORT_PATH))
    dut, context = _feed(case)
    outcome = dut.calibration_output.Eval(context)
    assert outcome.phase == "calibrated", outcome.failure_reason
    assert dut.calibrated_output.Eval(context)[0] == 1.0
    result = outcome.result
    assert result.method == "hybrid_mixture"
    assert dut.calibration_result_output.Eval(context) is result
    assert math.degrees(rotation_angle(case.X_BC0_kinematic.rotation(), result.R_BC)) < 0.2
    assert np.all(result.residual_mean_abs < 1e-3)
    assert result.matching_time_ms < 200.0
    # Every VO frame and one TCP sample per period were recorded.
    assert len(case.vo) - 3 <= len(outcome.vo) < len(case.vo)  # none twice, last ones in flight
    assert abs(len(outcome.tcp) - case.tcp.times[-1] / PERIOD) <= 2


def test_robust_to_offset_drops_and_outliers():
    config = SyntheticCalibrationConfig(path=SHORT_PATH, time_offset=0.03,
                                        dropped_fraction=0.05, outlier_fraction=0.02)
    case = make_synthetic_case(np.random.default_rng(5), config)
    dut, context = _feed(case)
    outcome = dut.calibration_output.Eval(context)
    assert outcome.calibrated, outcome.failure_reason
    assert math.degrees(rotation_angle(case.X_BC0_kinematic.rotation(), outcome.result.R_BC)) < 0.5


def test_refuses_a_collinear_path():
    path = dataclasses.replace(SHORT_PATH, segment_angles=[0.0, 0.0])
    case = make_synthetic_case(np.random.default_rng(1), SyntheticCalibrationConfig(path=path))
    dut, context = _feed(case)
    outcome = dut.calibration_output.Eval(context)
    assert outcome.phase == "failed"
    assert outcome.result is None
    assert dut.calibrated_output.Eval(context)[0] == 0.0
    assert "degenerate" in outcome.failure_reason and "collinear" in outcome.failure_reason
    published = dut.calibration_result_output.Eval(context)
    assert not published.success and published.failure_reason == outcome.failure_reason


def test_refuses_too_little_motion():
    case = make_synthetic_case(np.random.default_rng(1), SyntheticCalibrationConfig(
        path=SHORT_PATH))
    dut, context = _feed(case, recording_until=0.6)  # stopped before 1 cm of motion
    outcome = dut.calibration_output.Eval(context)
    assert outcome.phase == "failed" and outcome.result is None
    assert "motion" in outcome.failure_reason or "frames" in outcome.failure_reason


def test_refuses_failed_odometry():
    case = make_synthetic_case(np.random.default_rng(2), SyntheticCalibrationConfig(
        path=SHORT_PATH))
    dut, context = _feed(case, failures=0.5)
    outcome = dut.calibration_output.Eval(context)
    assert outcome.phase == "failed" and outcome.result is None
    assert "visual odometry failed" in outcome.failure_reason
    assert "did not converge" in outcome.failure_reason


def test_idle_until_recording():
    dut = MotionCalibrator(CalibrationConfig(), PERIOD)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.recording_input.FixValue(context, [0.0])
    # Unconnected data inputs are never read while idle.
    simulator.AdvanceTo(1.0)
    assert dut.calibration_output.Eval(context).phase == "idle"
    assert dut.calibrated_output.Eval(context)[0] == 0.0
    assert dut.calibration_result_output.Eval(context) is None
