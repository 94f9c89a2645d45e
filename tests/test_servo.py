"""The servo law (hdlr.servo) against its equations, and the servo mode's logic (ServoTask) with
made-up tracked frames: no simulator."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hdlr import alignment, servo
from hdlr.calibration.path import CalibrationPathConfig, CalibrationPathExecutor, CalibrationSequencerConfig
from hdlr.kinematics import rotation_angle
from hdlr.sequencing import GoalCommand, Look, SequencerConfig, SequencerState
from hdlr.servo_task import ServoTask
from hdlr.systems.messages import (
    CalibrationPathStatus,
    EstimateSet,
    GoalStatus,
    ObjectEstimate,
    SequencerStatus,
    TrackedEstimate,
)

X_BT = RigidTransform(RollPitchYaw(np.radians([-90, 0, -90])), [4.5, 0.0, 1.5])
X_O2HK = RigidTransform([0.09, 0.07, 0.0])
X_CO1 = RigidTransform(RollPitchYaw(np.radians([1.0, -2.0, 0.0])), [0.0, 0.1, 0.5])
# The slab fixed in the base, seen from X_BT at the start (the camera is the tool frame here).
X_BO2 = X_BT @ RigidTransform(RollPitchYaw(np.radians([3.0, 2.0, 10.0])), [0.05, -0.02, 1.0])


def _seen(X_BC):
    return X_BC.inverse() @ X_BO2


def _moving(t, turning=True):
    """A rigid crane's TCP sweeping and (unless not `turning`: the position phase holds the
    orientation) turning; the camera rides on it."""
    w = 1.0 if turning else 0.0
    return X_BT @ RigidTransform(RollPitchYaw([0.0, 0.02 * w * t, 0.01 * w * t]), [0.03 * t, -0.02 * t, 0.01 * t])


def test_the_orientation_goal_is_eq_rotdiff2_and_aligns_the_peg_axis():
    goal = servo.orientation_goal(X_BT, X_CO1, _seen(X_BT), X_BT.translation())
    R_delta = alignment.symmetric_rotation_difference(X_CO1.rotation(), _seen(X_BT).rotation())
    np.testing.assert_allclose(goal.rotation().matrix(),
                               alignment.orientation_reference(X_BT, R_delta).rotation().matrix(), atol=1e-12)
    np.testing.assert_allclose(goal.translation(), X_BT.translation())
    # Moved there, the rigidly held peg's axis is the hole normal.
    peg_axis_B = (goal @ X_CO1).rotation().matrix()[:, 2]
    np.testing.assert_allclose(peg_axis_B, X_BO2.rotation().matrix()[:, 2], atol=1e-12)


def test_the_position_goal_is_eq_psm4_to_psm6_and_puts_the_tip_in_front_of_the_hole():
    R_BC = X_BT.rotation()  # exact calibration; the camera is the tool frame
    goal = servo.position_goal(X_BT, X_CO1, _seen(X_BT), X_O2HK, 0.01, R_BC, X_BT.rotation())
    p_C = alignment.position_error_C(X_CO1, _seen(X_BT), X_O2HK, 0.01)
    np.testing.assert_allclose(goal.translation(), X_BT.translation() + R_BC.matrix() @ p_C)
    np.testing.assert_array_equal(goal.rotation().matrix(), X_BT.rotation().matrix())
    tip = (goal @ X_CO1).translation()
    X_BHk = X_BO2 @ X_O2HK
    np.testing.assert_allclose(X_BHk.inverse() @ tip, [0.0, 0.0, -0.01], atol=1e-12)


@pytest.mark.parametrize("phase", ["orientation", "position"])
def test_goals_from_the_kinematics_at_the_image_time_do_not_depend_on_latency(phase):
    """For a rigid crane every frame asks for the same goal (for orientation: the same peg axis;
    the twist about it is left free), however the crane moved since the image; taking the
    encoders' pose at the time of use instead (no compensation) does not."""
    def goal(X_image):
        X_CO2 = _seen(X_image)
        if phase == "orientation":
            return servo.orientation_goal(X_image, X_CO1, X_CO2, X_BT.translation())
        return servo.position_goal(X_image, X_CO1, X_CO2, X_O2HK, 0.01, X_image.rotation(), X_BT.rotation())

    turning = phase == "orientation"
    history = tuple((t, _moving(t, turning)) for t in np.arange(0.0, 1.0, 1 / 30))
    reference = goal(_moving(0.0, turning))
    for t_image in (0.2, 0.5, 0.77):
        X_image = servo.pose_at(history, t_image)  # interpolated between samples
        compensated = goal(X_image)
        assert np.linalg.norm(compensated.translation() - reference.translation()) < 2e-5
        assert _peg_axis_angle(compensated, reference) < 2e-5
    # Frame of 0.5 s used 0.3 s later with the later pose: off by the motion in between.
    X_CO2, X_late = _seen(_moving(0.5, turning)), _moving(0.8, turning)
    late = (servo.position_goal(X_late, X_CO1, X_CO2, X_O2HK, 0.01, X_late.rotation(), X_BT.rotation())
            if phase == "position" else servo.orientation_goal(X_late, X_CO1, X_CO2, X_BT.translation()))
    off = (np.linalg.norm(late.translation() - reference.translation()) if phase == "position"
           else _peg_axis_angle(late, reference))
    assert off > 1e-3


def _peg_axis_angle(X_a, X_b):
    a, b = ((X @ X_CO1).rotation().matrix()[:, 2] for X in (X_a, X_b))
    return math.acos(min(1.0, float(a @ b)))


def test_pose_at_interpolates_and_refuses_outside_the_history():
    history = ((0.0, RigidTransform([0.0, 0.0, 0.0])), (0.1, RigidTransform(RotationMatrix.MakeZRotation(0.2),
                                                                               [1.0, 0.0, 0.0])))
    X = servo.pose_at(history, 0.025)
    np.testing.assert_allclose(X.translation(), [0.25, 0.0, 0.0])
    assert math.isclose(rotation_angle(RotationMatrix(), X.rotation()), 0.05, abs_tol=1e-12)
    assert servo.pose_at(history, 0.1).IsExactlyEqualTo(history[1][1])
    assert servo.pose_at(history, 0.2) is None and servo.pose_at((), 0.0) is None


def test_the_filter_is_first_order_and_the_step_is_rate_limited():
    start, target = RigidTransform(), RigidTransform(RotationMatrix.MakeXRotation(0.1), [0.1, 0.0, 0.0])
    assert servo.filter_goal(None, target, 0.1, 0.6) is target
    g = start
    for _ in range(9):
        g = servo.filter_goal(g, target, 1 / 30, 0.6)
    u = 1.0 - math.exp(-9 / 30 / 0.6)
    np.testing.assert_allclose(g.translation(), [0.1 * u, 0.0, 0.0], atol=1e-12)
    assert math.isclose(rotation_angle(RotationMatrix(), g.rotation()), 0.1 * u, abs_tol=1e-9)
    step = servo.step_towards(start, target, 0.004, 0.25)
    assert math.isclose(np.linalg.norm(step.translation()), 0.004)
    assert math.isclose(math.degrees(rotation_angle(RotationMatrix(), step.rotation())), 0.25, abs_tol=1e-9)
    near = RigidTransform([0.0001, 0.0, 0.0])
    assert servo.step_towards(start, near, 0.004, 0.25).IsNearlyEqualTo(near, 1e-15)
    assert not servo.moved_beyond(start, near, 0.0003, 0.02) and servo.moved_beyond(None, near, 1.0, 1.0)


# ---------------------------------------------------------------------------- ServoTask

CONFIG = SequencerConfig(mode="servo", look_timeout_s=1.0)
EXECUTION = CalibrationSequencerConfig(lead_time_s=0.2, settle_time_s=0.3, reference_period_s=0.1)
DT = CONFIG.servo.period_s


def _task(config=CONFIG):
    return ServoTask(config, X_O2HK, 1, 2, CalibrationPathExecutor(
        CalibrationPathConfig(segment_durations=[1.0, 1.0]), EXECUTION))


def _apply(state, changes):
    return dataclasses.replace(state, **changes)


def _servoing(task):
    """A task in the orientation servo: the initial hold accepted and arrived."""
    default = SequencerState(SequencerStatus(), GoalCommand(RigidTransform()), Look(), CalibrationPathStatus())
    state = _apply(default, task.initialize(default, 0.0, X_BT))
    arrived = GoalStatus(accepted=1, goal_time=0.0, arrival_time=0.0)
    for t in (DT, 2 * DT, 3 * DT):
        state = _apply(state, task.step(state, t, EstimateSet(), X_BT, arrived, None))
    assert state.status.step == "servo" and state.status.count("orientation") == 1
    return state, arrived


def _frame(stamp, X_CO2, status="tracking", score=0.9):
    coasting = status == "coasting"
    return EstimateSet(stamp, stamp, "tracker", (
        TrackedEstimate(1, X_CO1, score, "coasting: test" if coasting else "", stamp, 10, status=status,
                        coasting=coasting),
        TrackedEstimate(2, X_CO2, score, "", stamp, 10, status="tracking")))


def test_the_servo_streams_small_steps_towards_the_goal_and_holds_on_a_coasting_track():
    task = _task()
    state, arrived = _servoing(task)
    t = state.servo.history[-1][0]
    refs = [state.goal.X_BT_ref]
    for _ in range(20):
        t += DT
        state = _apply(state, task.step(state, t, _frame(t - DT, _seen(X_BT)), X_BT, arrived, None))
        refs.append(state.goal.X_BT_ref)
    steps = [math.degrees(rotation_angle(a.rotation(), b.rotation())) for a, b in zip(refs, refs[1:])]
    assert max(steps) <= CONFIG.servo.max_step_deg + 1e-9 and sum(steps) > 1.0
    assert all(np.allclose(r.translation(), X_BT.translation()) for r in refs)  # orientation: held
    # A coasting peg: the reference stays where it is, the note says why, and it times out.
    held = state.goal.X_BT_ref
    for _ in range(5):
        t += DT
        state = _apply(state, task.step(state, t, _frame(t - DT, _seen(X_BT), "coasting"), X_BT, arrived, None))
        assert state.goal.X_BT_ref is held and "coasting" in state.status.note
    t += CONFIG.look_timeout_s
    state = _apply(state, task.step(state, t, _frame(t - DT, _seen(X_BT), "coasting"), X_BT, arrived, None))
    assert state.status.phase == "aborted" and "vision lost" in state.status.reason


def test_the_orientation_servo_converges_into_the_calibration_path():
    task = _task()
    state, arrived = _servoing(task)
    t = state.servo.history[-1][0]
    X_CO2 = RigidTransform(X_CO1.rotation(), [0.05, 0.0, 1.0])  # already aligned
    while state.status.phase == "orientation" and t < 3.0:
        t += DT
        state = _apply(state, task.step(state, t, _frame(t - DT, X_CO2), X_BT, arrived, None))
    assert state.status.phase == "calibration" and state.status.step == "path"
    assert t - 3 * DT >= CONFIG.servo.converge_hold_s - 1e-9
    assert state.status.orientation_error_deg < CONFIG.orientation_tolerance_deg


def test_the_orientation_servo_converges_only_when_the_network_confirms_the_swing():
    """Test seed 500, case 3: the orientation servo converged on a track 2.5 deg off the true axis
    while the networks read 2.3 deg."""
    task = _task()
    X_CO2 = RigidTransform(X_CO1.rotation(), [0.05, 0.0, 1.0])  # the tracker: already aligned
    tilted = RigidTransform(X_CO1.rotation() @ RotationMatrix(RollPitchYaw(np.radians([2.0, 0.0, 0.0]))),
                            X_CO2.translation())

    def run(network_X_CO2, until=3.0):
        state, arrived = _servoing(task)
        t, notes = state.servo.history[-1][0], set()
        while state.status.phase == "orientation" and t < until:
            t += DT
            stamp = t - DT
            network = EstimateSet(stamp, stamp, "network+gma", (ObjectEstimate(1, X_CO1, 0.9, "", stamp, 5),
                                                                ObjectEstimate(2, network_X_CO2, 0.9, "", stamp, 5)))
            inputs = servo.ServoInputs(_frame(stamp, X_CO2), network)
            state = _apply(state, task.step(state, t, inputs, X_BT, arrived, None))
            notes.add(state.status.note)
        return state, notes

    assert CONFIG.servo.confirm_orientation_deg == 1.0
    assert servo.network_swing_disagreement_deg(X_CO1, X_CO2, X_CO1, tilted) == pytest.approx(2.0, abs=1e-6)
    held, notes = run(tilted)
    assert held.status.phase == "orientation" and any("network disagrees by 2.00 deg" in n for n in notes)
    agreeing = RigidTransform(X_CO1.rotation() @ RotationMatrix(RollPitchYaw(np.radians([0.5, 0.0, 0.0]))),
                              X_CO2.translation())
    done, _ = run(agreeing)
    assert done.status.phase == "calibration"


def _positioning(task, state):
    """The task moved on to the position servo (calibrated: the camera is the tool frame here)."""
    from types import SimpleNamespace

    t = state.servo.history[-1][0]
    status = dataclasses.replace(state.status, phase="position", calibration=SimpleNamespace(R_BC=X_BT.rotation()),
                                 phase_start=state.status.phase_start + (("position", t),))
    v = dataclasses.replace(state.servo, goal=None, converged_since=math.nan, sent=state.goal.X_BT_ref)
    return dataclasses.replace(state, status=status, servo=v), t


def _over_the_hole(lateral_m=0.0):
    """The peg tip at hole k's target (z_o in front of it), `lateral_m` off along the hole's x."""
    X_CHk = _seen(X_BT) @ X_O2HK
    p = X_CHk.translation() - CONFIG.depth_offset * X_CHk.rotation().col(2) + lateral_m * X_CHk.rotation().col(0)
    return RigidTransform(X_CO1.rotation(), p)


def _inputs(stamp, network_lateral_m=None, network_stamp=None):
    X_CO2 = _seen(X_BT)
    tracked = EstimateSet(stamp, stamp, "tracker", (
        TrackedEstimate(1, _over_the_hole(), 0.9, "", stamp, 10, status="tracking"),
        TrackedEstimate(2, X_CO2, 0.9, "", stamp, 10, status="tracking")))
    if network_lateral_m is None:
        return servo.ServoInputs(tracked, None)
    n = stamp if network_stamp is None else network_stamp
    network = EstimateSet(n, n, "network+gma", (ObjectEstimate(1, _over_the_hole(network_lateral_m), 0.9, "", n, 5),
                                               ObjectEstimate(2, X_CO2, 0.9, "", n, 5)))
    return servo.ServoInputs(tracked, network)


def _run(task, state, t, until, **network):
    arrived = GoalStatus(accepted=1, goal_time=0.0, arrival_time=0.0)
    notes = set()
    while not state.status.finished and t < until:
        t += DT
        state = _apply(state, task.step(state, t, _inputs(t - DT, **network), X_BT, arrived, None))
        notes.add(state.status.note)
    return state, t, notes


def test_the_position_servo_converges_only_when_the_network_confirms_the_tracker():
    # The confirmation alone (the network's say on the standoff, tested below, off).
    task = _task(dataclasses.replace(CONFIG, servo=dataclasses.replace(CONFIG.servo, standoff_needs_network=False)))
    state, t = _positioning(task, _servoing(task)[0])
    assert CONFIG.servo.confirm_lateral_m == 0.005
    assert servo.network_disagreement(_over_the_hole(), _seen(X_BT), _over_the_hole(0.01), _seen(X_BT),
                                      X_O2HK) == pytest.approx(0.01)
    # The network puts the peg 10 mm beside where the tracker does: converged on the tracker, not finished.
    held, t_held, notes = _run(task, state, t, t + 4.0, network_lateral_m=0.01)
    assert not held.status.finished and held.status.phase == "position"
    assert any("network disagrees by 10.0 mm" in n for n in notes)
    # Then it agrees (3 mm): finished, converged.
    done, t_done, _ = _run(task, held, t_held, t_held + 2.0, network_lateral_m=0.003)
    assert done.status.phase == "done" and done.status.converged
    # Network estimates only of images older than the hold: it waits for a newer one.
    waiting, _, notes = _run(task, state, t, t + 4.0, network_lateral_m=0.0, network_stamp=0.0)
    assert not waiting.status.finished and any("waiting for the network" in n for n in notes)
    # No network wired (or confirm_lateral_m 0): the tracker alone decides.
    alone, _, _ = _run(task, state, t, t + 4.0)
    assert alone.status.phase == "done" and alone.status.converged
    # With the default settings a network 10 mm off also keeps the standoff: no convergence at all.
    task = _task()
    state, t = _positioning(task, _servoing(task)[0])
    held, _, _ = _run(task, state, t, t + 4.0, network_lateral_m=0.01)
    assert not held.status.finished and abs(held.status.position_error_Hk[2]) > CONFIG.depth_tolerance


def test_the_standoff_goes_only_when_the_network_also_puts_the_tip_over_the_hole():
    """Test seed 500, case 4: the tracked lateral error alone released the standoff while the track
    was wrong near the rim, and the peg touched it. The network's filtered estimates must agree."""
    task = _task()
    state, t = _positioning(task, _servoing(task)[0])
    state = dataclasses.replace(state, status=dataclasses.replace(state.status, position_error_Hk=(0.001, 0.0, 0.0)))

    def goal(network_lateral_m):
        inputs = _inputs(t, network_lateral_m)
        peg, slab = inputs.tracked.get(1), inputs.tracked.get(2)
        return task._frame_goal(state, X_BT, peg.X_CO, slab.X_CO, inputs.network)

    near, far, alone = goal(0.003), goal(0.010), goal(None)
    assert CONFIG.servo.standoff_needs_network and CONFIG.approach_lateral_tolerance == pytest.approx(0.004)
    np.testing.assert_allclose(near.translation(), alone.translation(), atol=1e-12)  # released
    assert np.linalg.norm(far.translation() - near.translation()) == pytest.approx(CONFIG.servo.approach_standoff)
    # The tracker itself still off the hole: the standoff stays whatever the network says.
    state = dataclasses.replace(state, status=dataclasses.replace(state.status, position_error_Hk=(0.006, 0.0, 0.0)))
    assert np.linalg.norm(goal(0.0).translation() - near.translation()) == pytest.approx(CONFIG.servo.approach_standoff)


def test_a_goal_straying_beyond_one_commands_limits_is_refused():
    task = _task()
    state, arrived = _servoing(task)
    t = state.servo.history[-1][0] + DT
    far = RigidTransform(RollPitchYaw(np.radians([0.0, 60.0, 0.0])), [0.0, 0.0, 1.0])
    state = _apply(state, task.step(state, t, _frame(t - DT, far), X_BT, arrived, None))
    assert state.status.phase == "aborted" and "unsafe command refused" in state.status.reason
    assert state.status.unsafe_refused == 1


def test_the_history_keeps_copies_of_the_measured_pose():
    """In the loop X_BT_measured is the upstream cache's value, overwritten in place by the next
    evaluation: the latency compensation needs copies, or every past pose would be the current one."""
    task = _task()
    state, arrived = _servoing(task)
    X = RigidTransform(X_BT)
    t = state.servo.history[-1][0]
    for k in range(3):
        t += DT
        X.set_translation(X_BT.translation() + [0.01 * k, 0.0, 0.0])  # the same object, moved
        state = _apply(state, task.step(state, t, EstimateSet(), X, arrived, None))
    xs = [h[1].translation()[0] - X_BT.translation()[0] for h in state.servo.history[-3:]]
    np.testing.assert_allclose(xs, [0.0, 0.01, 0.02], atol=1e-12)


def test_the_servo_plot_draws_errors_confidence_and_reinitialisations(tmp_path):
    from hdlr.experiments.loggers import RunLogs
    from hdlr.experiments.plots import plot_servo

    logs = RunLogs(t=np.array([0.0, 0.1]), X_WO1_true=[X_BT, X_BT], X_WO2_true=[X_BO2, X_BO2],
                   X_O2Hk=X_O2HK, depth_offset=0.01)
    for k, t in enumerate(np.arange(0.0, 2.0, DT)):
        status = "lost" if 20 <= k < 30 else "tracking"
        logs.servo[float(t)] = (2.0 * math.exp(-t), np.array([0.01, 0.002, 0.03]) * math.exp(-t),
                                ((1, status, 0.9, k // 20), (2, "tracking", 0.8, 1)))
    summary = {"estimator": "network", "task_time_s": 1.9,
               "phases": {"orientation": {"start_s": 0.0}, "position": {"start_s": 1.0}}}
    assert plot_servo(logs, summary, tmp_path / "servo.png") == "servo.png"
    assert (tmp_path / "servo.png").stat().st_size > 10_000
