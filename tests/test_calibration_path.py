import math

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw

from hdlr.calibration.path import (
    CalibrationPathConfig,
    CalibrationPathExecutor,
    CalibrationSequencerConfig,
    calibration_path_waypoints,
    sample_calibration_path,
)
from hdlr.systems.messages import CalibrationPathStatus, GoalStatus
from hdlr.trajectories import quintic_time_scaling


def _start_pose():
    return RigidTransform(RollPitchYaw(0.3, -0.4, 1.1), [3.0, 0.5, 1.2])


def test_waypoints_follow_eq_psm1_to_psm3():
    X_BT = _start_pose()
    R = X_BT.rotation().matrix()
    waypoints = calibration_path_waypoints(X_BT)
    assert len(waypoints) == 3
    p = [w.translation() for w in waypoints]
    np.testing.assert_allclose(p[0], X_BT.translation(), atol=1e-15)
    # γ1 = 0: 5 cm along n; γ2 = π/2: 20 cm along s.
    np.testing.assert_allclose(p[1] - p[0], 0.05 * R[:, 0], atol=1e-12)
    np.testing.assert_allclose(p[2] - p[1], 0.2 * R[:, 1], atol=1e-12)
    for w in waypoints:  # orientation held
        np.testing.assert_allclose(w.rotation().matrix(), R, atol=1e-15)


def test_general_angles_and_lengths():
    X_BT = _start_pose()
    R = X_BT.rotation().matrix()
    config = CalibrationPathConfig(segment_lengths=[0.1, 0.03, 0.07],
                                   segment_angles=[math.pi / 4, math.pi, -math.pi / 2],
                                   segment_durations=[1.0, 1.0, 1.0])
    p = [w.translation() for w in calibration_path_waypoints(X_BT, config)]
    expected = X_BT.translation() + 0.1 * (R[:, 0] + R[:, 1]) / math.sqrt(2)
    np.testing.assert_allclose(p[1], expected, atol=1e-12)
    np.testing.assert_allclose(p[2], expected - 0.03 * R[:, 0], atol=1e-12)
    np.testing.assert_allclose(p[3], p[2] - 0.07 * R[:, 1], atol=1e-12)
    # The path stays in the TCP's n–s plane: no motion along a.
    for q in p:
        assert abs(R[:, 2] @ (q - p[0])) < 1e-12


def test_bad_config_raises():
    with pytest.raises(ValueError):
        calibration_path_waypoints(_start_pose(), CalibrationPathConfig(segment_angles=[0.0]))
    with pytest.raises(ValueError):
        calibration_path_waypoints(_start_pose(),
                                   CalibrationPathConfig(segment_lengths=[0.05, -0.2]))


def test_config_loads_from_yaml():
    config = yaml_load_typed(schema=CalibrationPathConfig, data="""
segment_lengths: [0.05, 0.3]
segment_angles: [0.0, 1.5707963267948966]
""")
    assert config.segment_lengths == [0.05, 0.3]
    assert config.segment_durations == CalibrationPathConfig().segment_durations  # left out
    with pytest.raises(RuntimeError, match="segment_lenghts"):
        yaml_load_typed(schema=CalibrationPathConfig, data="segment_lenghts: [0.1]")


def test_quintic_sampling_hits_waypoints_at_rest():
    config = CalibrationPathConfig()
    waypoints = calibration_path_waypoints(_start_pose(), config)
    first, second = config.segment_durations
    times = np.array([0.0, first, first + second, first + second + 1.0])
    p, R = sample_calibration_path(waypoints, config.segment_durations, times)
    np.testing.assert_allclose(p[0], waypoints[0].translation(), atol=1e-12)
    np.testing.assert_allclose(p[1], waypoints[1].translation(), atol=1e-12)
    np.testing.assert_allclose(p[2], waypoints[2].translation(), atol=1e-12)
    np.testing.assert_allclose(p[3], waypoints[2].translation(), atol=1e-12)
    np.testing.assert_allclose(R, waypoints[0].rotation().matrix())
    # Zero velocity at both ends, half way at mid-time.
    assert quintic_time_scaling(np.array([0.5]))[0] == pytest.approx(0.5)
    h = 1e-4
    assert quintic_time_scaling(np.array([h]))[0] / h < 1e-6
    # Half way in time is half way along the first segment.
    p, _ = sample_calibration_path(waypoints, config.segment_durations, [first / 2])
    np.testing.assert_allclose(p[0], (waypoints[0].translation() + waypoints[1].translation()) / 2,
                               atol=1e-12)


def test_time_scaling_is_the_rest_to_rest_quintic():
    tau = np.linspace(-0.5, 1.5, 41)
    expected = np.clip(tau, 0, 1) ** 3 * (10 - 15 * np.clip(tau, 0, 1) + 6 * np.clip(tau, 0, 1) ** 2)
    np.testing.assert_allclose(quintic_time_scaling(tau), expected, atol=1e-15)


def test_executor_steps_through_the_path_without_a_simulator():
    path = CalibrationPathConfig(segment_durations=[1.0, 2.0])
    execution = CalibrationSequencerConfig(lead_time_s=0.2, settle_time_s=0.3,
                                           reference_period_s=0.1)
    executor = CalibrationPathExecutor(path, execution)
    X_BT = _start_pose()
    waypoints = calibration_path_waypoints(X_BT, path)
    status = executor.start(CalibrationPathStatus(), 1.0, X_BT)
    assert status.recording and status.phase == "recording" and len(status.waypoints) == 3
    assert status.X_BT_ref.IsExactlyEqualTo(waypoints[0])
    goal = GoalStatus(accepted=4, rejected=1)
    assert executor.step(status, 1.15, goal) is status  # the lead time at rest
    status = executor.step(status, 1.2, goal)
    assert (status.phase, status.waypoint_index, status.waypoint_sent) == ("moving", 1, False)
    assert (status.accepted_before, status.rejected_before) == (4, 1)
    assert executor.step(status, 1.25, goal) is status  # between two streamed references
    status = executor.step(status, 1.6, goal)
    s = quintic_time_scaling(0.4)
    np.testing.assert_allclose(status.X_BT_ref.translation(), waypoints[0].translation()
                               + s * (waypoints[1].translation() - waypoints[0].translation()))
    status = executor.step(status, 2.2, goal)  # the segment's time is up: its end waypoint
    assert status.waypoint_sent and status.X_BT_ref.IsExactlyEqualTo(waypoints[1])
    assert executor.step(status, 3.0, goal) is status  # not taken yet
    arrived = GoalStatus(accepted=5, rejected=1, arrival_time=2.6)
    assert executor.step(status, 2.85, arrived) is status  # settling until 2.9
    status = executor.step(status, 2.9, arrived)
    assert status.waypoint_index == 2 and status.segment_start_time == 2.9
    status = executor.step(status, 4.9, arrived)
    status = executor.step(status, 5.0, GoalStatus(accepted=6, rejected=1, arrival_time=5.1))
    assert status.phase == "moving"
    status = executor.step(status, 5.4, GoalStatus(accepted=6, rejected=1, arrival_time=5.1))
    assert status.phase == "done" and not status.recording and status.end_time == 5.4
    assert executor.step(status, 6.0, goal) is status


def test_executor_fails_on_a_rejected_goal_and_refuses_a_bad_path():
    executor = CalibrationPathExecutor(CalibrationPathConfig(), CalibrationSequencerConfig(
        reference_period_s=0.0))
    status = executor.start(CalibrationPathStatus(), 0.0, _start_pose())
    status = executor.step(status, 1.0, GoalStatus())
    assert status.waypoint_sent and status.X_BT_ref.IsExactlyEqualTo(status.waypoints[1])
    status = executor.step(status, 1.1, GoalStatus(rejected=1, last_rejection="unreachable"))
    assert status.phase == "failed" and status.failure_reason == "waypoint 1 rejected: unreachable"
    with pytest.raises(ValueError, match="one length, one angle and one duration"):
        CalibrationPathExecutor(CalibrationPathConfig(segment_durations=[1.0]),
                                CalibrationSequencerConfig())
