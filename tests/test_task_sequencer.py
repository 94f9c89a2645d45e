"""The sequencer alone, in a fake world: perfect tracking, a fixed slab, a peg fixed in C."""

import types

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator

from hdlr.calibration.path import CalibrationPathConfig, CalibrationSequencerConfig, calibration_path_waypoints
from hdlr.sequencing import SequencerConfig
from hdlr.systems.calibration_path_sequencer import CalibrationPathSequencer
from hdlr.systems.messages import EstimateSet, GoalStatus, ObjectEstimate
from hdlr.systems.task_sequencer import TaskSequencer

X_BT0 = RigidTransform(RollPitchYaw(np.radians([-90, 0, -90])), [4.5, 0.0, 1.5])
X_CO1 = RigidTransform([0.0, 0.1, 0.5])
X_BO2 = X_BT0 @ RigidTransform(RollPitchYaw(np.radians([3.0, 2.0, 0.0])), [0.05, 0.02, 1.0])
X_O2HK = RigidTransform([0.09, 0.07, 0.0])
PATH = CalibrationPathConfig()  # the scenario's path and its execution
EXECUTION = CalibrationSequencerConfig()


class FakeWorld:
    """Every new goal is taken at once, the crane is there at once (perfect tracking) and the
    motion reports its arrival `move_time` later; the world looks every `dt`."""

    def __init__(self, config=None, vision=True, reject_goals=False, calibration_ok=True,
                 X_BO2=X_BO2, dt=0.1, move_time=0.5):
        self.config = config or SequencerConfig(settle_time_s=0.2, samples_per_look=2,
                                                look_timeout_s=2.0, final_hold_s=0.0)
        self.dut = TaskSequencer(self.config, X_O2HK, 1, 2, PATH, EXECUTION)
        self.dt, self.move_time = dt, move_time
        self.recording_changes = []  # (t, recording) whenever calibration_recording changes
        self.context = self.dut.CreateDefaultContext()
        self.X_BT = X_BT0
        self.X_BO2 = X_BO2
        self.vision, self.reject_goals, self.calibration_ok = vision, reject_goals, calibration_ok
        self.status = GoalStatus()
        self.samples = 0
        self.last_goal = None
        self.recorded = False
        self.calibration = None
        self.goals, self.goal_times = [], []
        self._fix(0.0)
        self.simulator = Simulator(self.dut, self.context)
        self.simulator.Initialize()

    def _fix(self, t):
        d = self.dut
        d.X_BT_measured_input.FixValue(self.context, self.X_BT)
        d.goal_status_input.FixValue(self.context, self.status)
        d.calibration_input.FixValue(self.context, self.calibration)
        if self.vision:
            X_CO2 = self.X_BT.inverse() @ self.X_BO2
            estimates = (ObjectEstimate(1, X_CO1, 1.0, "", t, self.samples),
                         ObjectEstimate(2, X_CO2, 1.0, "", t, self.samples))
        else:
            estimates = (ObjectEstimate(1, None, 0.0, "not detected: dropout", t),
                         ObjectEstimate(2, None, 0.0, "not detected: outside the image", t))
        d.estimates_input.FixValue(self.context, EstimateSet(t, t, "test", estimates))

    def run(self, until):
        t = self.context.get_time()
        while t < until:
            t = round(t + self.dt, 6)
            self.simulator.AdvanceTo(t)
            self.samples += 1
            goal = RigidTransform(self.dut.X_BT_ref_output.Eval(self.context))
            if self.last_goal is None or not goal.IsExactlyEqualTo(self.last_goal):
                self.last_goal = goal
                self.goals.append(goal)
                self.goal_times.append(t)
                if self.reject_goals and len(self.goals) > 1:
                    self.status = GoalStatus(self.status.accepted, self.status.rejected + 1,
                                             "outside the workspace", self.status.goal_time,
                                             self.status.arrival_time)
                else:
                    self.status = GoalStatus(self.status.accepted + 1, self.status.rejected, "",
                                             t, t + self.move_time)
                    self.X_BT = goal  # perfect tracking (the move is instant, arrival later)
            recording = self.dut.calibration_recording_output.Eval(self.context)[0] > 0.5
            if not self.recording_changes or self.recording_changes[-1][1] != recording:
                self.recording_changes.append((t, recording))
            if recording:
                self.recorded = True
            elif self.recorded and self.calibration is None:
                self.calibration = types.SimpleNamespace(
                    success=self.calibration_ok, failure_reason="" if self.calibration_ok
                    else "mean matching residual 7.1 mm exceeds 5.0 mm", R_BC=self.X_BT.rotation())
            self._fix(t)
            if self.status_now().finished:
                break
        return self.status_now()

    def status_now(self):
        return self.dut.status_output.Eval(self.context)


def test_full_sequence_converges_and_holds():
    world = FakeWorld()
    status = world.run(40.0)
    assert status.phase == "done" and status.converged, status.reason
    assert status.count("orientation") == 1  # perfect tracking: one look-then-move suffices
    assert status.count("calibration") == 2  # the two path segments of eq:psm1–psm3
    # The path streams its references (more goals than waypoints) and rests at its waypoints.
    calibration_goals = [g for g, t in zip(world.goals, world.goal_times)
                         if dict(status.phase_start)["calibration"] < t
                         <= dict(status.phase_end)["calibration"]]
    assert len(calibration_goals) > 2 * 10
    # one command stands off (sequencer.approach_standoff) until the tip is over the hole, one approaches
    assert status.count("position") == 2
    assert status.orientation_error_deg < 0.25
    X_CO2 = world.X_BT.inverse() @ world.X_BO2
    tip = (X_CO2 @ X_O2HK).inverse() @ X_CO1.translation()
    np.testing.assert_allclose(tip, [0, 0, -world.config.depth_offset], atol=1e-6)
    for goal in world.goals:
        assert np.all(np.isfinite(goal.GetAsMatrix4()))
    # The calibration path and the position moves held the aligned orientation.
    aligned = world.goals[1].rotation().matrix()
    for goal in world.goals[2:]:
        np.testing.assert_allclose(goal.rotation().matrix(), aligned, atol=1e-12)
    assert dict(status.phase_end)["orientation"] <= dict(status.phase_start)["calibration"]


def test_lost_vision_holds_then_aborts_with_reason():
    world = FakeWorld(vision=False)
    world.run(1.5)
    status = world.status_now()
    assert status.phase == "orientation" and "waiting for vision" in status.note
    assert "dropout" in status.note and len(world.goals) == 1  # only the initial hold
    status = world.run(10.0)
    assert status.phase == "aborted" and "vision lost" in status.reason
    assert len(world.goals) == 1


def test_rejected_goal_aborts():
    status = FakeWorld(reject_goals=True).run(20.0)
    assert status.phase == "aborted" and "outside the workspace" in status.reason


def test_failed_calibration_aborts_and_holds():
    world = FakeWorld(calibration_ok=False)
    status = world.run(40.0)
    assert status.phase == "aborted" and "calibration failed: mean matching residual" in \
        status.reason
    assert status.count("position") == 0
    n = len(world.goals)
    world.run(world.context.get_time() + 2.0)
    assert len(world.goals) == n  # nothing more is commanded


def test_unsafe_command_is_refused():
    far = X_BT0 @ RigidTransform([2.0, 0.0, 1.0])  # the slab 2 m off to the side
    world = FakeWorld(X_BO2=far)
    status = world.run(40.0)
    assert status.phase == "aborted" and "unsafe command refused" in status.reason
    assert status.unsafe_refused == 1


def test_non_finite_kinematics_aborts():
    world = FakeWorld()
    world.run(0.5)
    world.X_BT = RigidTransform([np.nan, 0, 0])
    world._fix(world.context.get_time())
    status = world.run(2.0)
    assert status.phase == "aborted" and "non-finite X_BT_measured" in status.reason


class SlowFillWorld(FakeWorld):
    """Vision keeps coming (fresh, valid) but the filter fills slowly: most estimates rejected."""

    def _fix(self, t):
        self.samples = int(round(t * 10)) // 5  # one accepted sample every 0.5 s
        super()._fix(t)


def test_a_slow_look_is_not_lost_vision_but_has_a_limit():
    config = SequencerConfig(settle_time_s=0.2, samples_per_look=8, look_timeout_s=2.0,
                             look_max_s=30.0, final_hold_s=0.0)
    status = SlowFillWorld(config).run(8.0)  # 8 samples take 4 s > look_timeout_s
    assert status.phase != "aborted", status.reason
    assert status.count("orientation") >= 1
    short = SequencerConfig(settle_time_s=0.2, samples_per_look=8, look_timeout_s=2.0,
                            look_max_s=3.0, final_hold_s=0.0)
    status = SlowFillWorld(short).run(10.0)
    assert status.phase == "aborted" and "look incomplete after 3 s" in status.reason


def _hdlr_calibrate_path(X_BT, period, dt, move_time, until):
    """CalibrationPathSequencer (as `hdlr calibrate` runs it) in the world of FakeWorld: returns
    the path's start time, the (t, X_BT_ref) of every new goal and the recording changes."""
    dut = CalibrationPathSequencer(PATH, EXECUTION, period=period)
    context = dut.CreateDefaultContext()
    dut.X_BT_measured_input.FixValue(context, X_BT)
    status = GoalStatus()
    dut.goal_status_input.FixValue(context, status)
    simulator = Simulator(dut, context)
    simulator.Initialize()
    last, goals, recording_changes, t = RigidTransform(X_BT), [], [], 0.0
    while t < until:
        t = round(t + dt, 6)
        simulator.AdvanceTo(t)
        goal = RigidTransform(dut.X_BT_ref_output.Eval(context))
        if not goal.IsExactlyEqualTo(last):
            last = goal
            goals.append((t, goal))
            status = GoalStatus(status.accepted + 1, 0, "", t, t + move_time)
            dut.goal_status_input.FixValue(context, status)
            dut.X_BT_measured_input.FixValue(context, goal)
        recording = dut.recording_output.Eval(context)[0] > 0.5
        if not recording_changes or recording_changes[-1][1] != recording:
            recording_changes.append((t, recording))
    return dut.status_output.Eval(context), goals, recording_changes


@pytest.mark.parametrize("period", [0.01, 0.05])
def test_the_loop_runs_the_calibration_path_as_hdlr_calibrate_does(period):
    """Same waypoints, same references at the same times from the path's start, same recording
    window: the TaskSequencer's calibration phase and CalibrationPathSequencer share one
    executor (at one update period; in the loop it is sequencer.period_s)."""
    dt, move_time = 0.01, 0.37  # arrivals off the update grid: the rests end on a tick
    config = SequencerConfig(settle_time_s=0.2, samples_per_look=2, look_timeout_s=2.0,
                             final_hold_s=0.0, period_s=period)
    world = FakeWorld(config, dt=dt, move_time=move_time)
    status = world.run(40.0)
    assert status.phase == "done", status.reason
    start, end = dict(status.phase_start)["calibration"], dict(status.phase_end)["calibration"]
    loop_goals = [(t - start, g) for t, g in zip(world.goal_times, world.goals)
                  if start < t <= end]
    X_BT_start = [g for t, g in zip(world.goal_times, world.goals) if t <= start][-1]
    loop_recording = [(t - start, on) for t, on in world.recording_changes
                      if start - dt < t <= end + dt]

    start_time = EXECUTION.start_time_s
    path, goals, recording = _hdlr_calibrate_path(X_BT_start, period, dt, move_time, 20.0)
    assert path.phase == "done" and path.start_time == pytest.approx(start_time)
    calibrate_goals = [(t - path.start_time, g) for t, g in goals]
    calibrate_recording = [(t - path.start_time, on) for t, on in recording]

    waypoints = calibration_path_waypoints(X_BT_start, PATH)
    for X_a, X_b in zip(path.waypoints, waypoints):
        assert X_a.IsExactlyEqualTo(X_b)
    assert len(loop_goals) == len(calibrate_goals) > 20
    for (t_a, X_a), (t_b, X_b) in zip(loop_goals, calibrate_goals):
        assert t_a == pytest.approx(t_b, abs=1e-9)
        np.testing.assert_allclose(X_a.GetAsMatrix4(), X_b.GetAsMatrix4(), atol=1e-12)
    # Both end on the last waypoint, held; the recording is on from the start to the last rest.
    assert loop_goals[-1][1].IsNearlyEqualTo(waypoints[-1], 1e-12)
    assert [on for _, on in loop_recording] == [True, False]
    assert [on for _, on in calibrate_recording[1:]] == [True, False]
    assert loop_recording[0][0] == pytest.approx(calibrate_recording[1][0], abs=1e-9)
    assert loop_recording[1][0] == pytest.approx(calibrate_recording[2][0], abs=1e-9)
    # The rests: a lead time, then each segment's duration, its arrival and the settle time.
    # (The first streamed reference, at tau = 0, is the start pose itself: no new goal.)
    first_move = loop_goals[0][0]
    assert first_move == pytest.approx(EXECUTION.lead_time_s + EXECUTION.reference_period_s + dt,
                                       abs=1e-9)
    assert loop_recording[1][0] >= EXECUTION.lead_time_s + sum(PATH.segment_durations) \
        + 2 * (move_time + EXECUTION.settle_time_s) - 1e-9
