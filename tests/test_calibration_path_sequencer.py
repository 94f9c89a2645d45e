import dataclasses

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from hdlr.calibration.path import CalibrationPathConfig, CalibrationSequencerConfig, calibration_path_waypoints
from hdlr.systems.calibration_path_sequencer import CalibrationPathSequencer
from hdlr.systems.messages import GoalStatus
from hdlr.trajectories import quintic_time_scaling

X_BT = RigidTransform(RollPitchYaw(-1.78, 0.1, -1.57), [4.5, 0.1, 1.6])
PATH = CalibrationPathConfig(segment_durations=[1.0, 3.0])
# Waypoints only: each segment moves at the trajectory's limits, the duration is a least slot.
CONFIG = CalibrationSequencerConfig(start_time_s=0.5, lead_time_s=0.2, settle_time_s=0.3,
                                    reference_period_s=0.0)


def _make(config=CONFIG):
    dut = CalibrationPathSequencer(PATH, config, period=0.01)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.X_BT_measured_input.FixValue(context, X_BT)
    dut.goal_status_input.FixValue(context, GoalStatus(accepted=1))
    simulator.Initialize()
    return dut, simulator, context


def _at(dut, simulator, t):
    simulator.AdvanceTo(t)
    context = simulator.get_context()
    return (dut.status_output.Eval(context), dut.X_BT_ref_output.Eval(context),
            dut.recording_output.Eval(context)[0])


def test_runs_the_path_waypoint_by_waypoint():
    dut, simulator, context = _make()
    waypoints = calibration_path_waypoints(X_BT, PATH)
    status, X_ref, recording = _at(dut, simulator, 0.4)
    assert status.phase == "waiting" and recording == 0.0 and X_ref.IsExactlyEqualTo(X_BT)
    status, X_ref, recording = _at(dut, simulator, 0.6)
    assert status.phase == "recording" and recording == 1.0
    assert X_ref.IsExactlyEqualTo(waypoints[0]) and len(status.waypoints) == 3
    status, X_ref, recording = _at(dut, simulator, 0.75)
    assert status.phase == "moving" and status.waypoint_index == 1
    assert X_ref.IsNearlyEqualTo(waypoints[1], 1e-12)
    # The trajectory takes the goal: it arrives at 2.0 s. The slot (1 s from 0.7 s) is over
    # before the arrival, so the next waypoint goes out after arrival + settle = 2.3 s.
    dut.goal_status_input.FixValue(context, GoalStatus(accepted=2, goal_time=0.71,
                                                       arrival_time=2.0))
    status, X_ref, _ = _at(dut, simulator, 2.25)
    assert status.waypoint_index == 1
    status, X_ref, _ = _at(dut, simulator, 2.35)
    assert status.waypoint_index == 2 and X_ref.IsNearlyEqualTo(waypoints[2], 1e-12)
    start = status.segment_start_time
    # Not yet taken: nothing happens even long after.
    status, _, recording = _at(dut, simulator, 3.0)
    assert status.phase == "moving" and recording == 1.0
    # Arrives at 3.5 s, but the 3 s slot lasts until start + 3.
    dut.goal_status_input.FixValue(context, GoalStatus(accepted=3, arrival_time=3.5))
    status, _, recording = _at(dut, simulator, start + 2.9)
    assert status.phase == "moving" and recording == 1.0
    status, X_ref, recording = _at(dut, simulator, start + 3.05)
    assert status.phase == "done" and status.finished and recording == 0.0
    assert X_ref.IsNearlyEqualTo(waypoints[2], 1e-12)


def test_streams_each_segment_along_its_quintic_profile():
    config = dataclasses.replace(CONFIG, reference_period_s=0.1)
    dut, simulator, context = _make(config)
    waypoints = calibration_path_waypoints(X_BT, PATH)
    status, X_ref, _ = _at(dut, simulator, 0.75)
    assert status.phase == "moving" and not status.waypoint_sent
    start = status.segment_start_time
    distances = []
    for t in np.arange(start + 0.05, start + 1.0, 0.1):
        _, X_ref, _ = _at(dut, simulator, t)
        assert np.allclose(X_ref.rotation().matrix(), X_BT.rotation().matrix(), atol=1e-12)  # orientation held
        distances.append(np.linalg.norm(X_ref.translation() - waypoints[0].translation()))
    # Quintic in time over the 1 s segment, a goal every 0.1 s: at start + 0.45 s the goal sent
    # at 0.4 s, 5 cm · s(0.4); slow at both ends, never beyond the waypoint.
    assert np.all(np.diff(distances) > 0) and max(distances) < 0.05
    assert distances[4] == pytest.approx(0.05 * quintic_time_scaling(np.array([0.4]))[0], 1e-9)
    assert distances[1] - distances[0] < distances[5] - distances[4]
    status, X_ref, _ = _at(dut, simulator, start + 1.02)
    assert status.waypoint_sent and X_ref.IsNearlyEqualTo(waypoints[1], 1e-12)
    dut.goal_status_input.FixValue(context, GoalStatus(accepted=9, arrival_time=start + 1.5))
    status, _, _ = _at(dut, simulator, start + 1.85)
    assert status.waypoint_index == 2 and not status.waypoint_sent


def test_a_rejected_waypoint_fails_the_path():
    dut, simulator, context = _make()
    _at(dut, simulator, 0.75)
    dut.goal_status_input.FixValue(context, GoalStatus(
        accepted=1, rejected=1, last_rejection="outside the joint limits"))
    status, _, recording = _at(dut, simulator, 0.8)
    assert status.phase == "failed" and recording == 0.0
    assert "waypoint 1 rejected: outside the joint limits" == status.failure_reason


def test_bad_path_is_refused_at_construction():
    with pytest.raises(ValueError, match="one length, one angle and one duration"):
        CalibrationPathSequencer(CalibrationPathConfig(segment_durations=[1.0]), CONFIG)
