"""The look-then-move logic as plain function calls with made-up inputs: no simulator."""

import dataclasses
import types

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from hdlr.calibration.path import CalibrationPathConfig, CalibrationPathExecutor, CalibrationSequencerConfig
from hdlr.sequencing import GoalCommand, Look, LookThenMove, SequencerConfig, SequencerState
from hdlr.systems.messages import CalibrationPathStatus, EstimateSet, GoalStatus, ObjectEstimate, SequencerStatus

X_BT = RigidTransform(RollPitchYaw(np.radians([-90, 0, -90])), [4.5, 0.0, 1.5])
X_CO1 = RigidTransform([0.0, 0.1, 0.5])
X_O2HK = RigidTransform([0.09, 0.07, 0.0])
CONFIG = SequencerConfig(settle_time_s=0.5, samples_per_look=3)
EXECUTION = CalibrationSequencerConfig(lead_time_s=0.2, settle_time_s=0.3, reference_period_s=0.1)


def _logic(config=CONFIG, path=CalibrationPathConfig(segment_durations=[1.0, 1.0])):
    return LookThenMove(config, X_O2HK, 1, 2, CalibrationPathExecutor(path, EXECUTION))


def _initial(logic, t=0.0, X=X_BT):
    default = SequencerState(SequencerStatus(), GoalCommand(RigidTransform()), Look(),
                             CalibrationPathStatus())
    return dataclasses.replace(default, **logic.initialize(default, t, X))


def _apply(state, changes):
    return dataclasses.replace(state, **changes)


def _estimates(t, samples, X_CO2):
    return EstimateSet(t, t, "test", (ObjectEstimate(1, X_CO1, 1.0, "", t, samples),
                                      ObjectEstimate(2, X_CO2, 1.0, "", t, samples)))


def test_start_holds_the_measured_pose_and_waits_for_it_as_a_goal():
    logic = _logic()
    state = _initial(logic, 0.0)
    assert state.status.step == "awaiting_goal" and state.goal.X_BT_ref.IsExactlyEqualTo(X_BT)
    assert dict(state.status.phase_start) == {"orientation": 0.0}
    # Nothing from the trajectory yet: nothing changes.
    assert logic.step(state, 0.05, EstimateSet(), X_BT, GoalStatus(), None) == {}
    taken = GoalStatus(accepted=1, goal_time=0.001, arrival_time=0.001)
    changes = logic.step(state, 0.05, EstimateSet(), X_BT, taken, None)
    assert set(changes) == {"status", "goal"}
    assert changes["status"].step == "moving" and changes["goal"].arrival_time == 0.001
    bad = _initial(logic, 0.0, RigidTransform([np.nan, 0, 0]))
    assert bad.status.phase == "aborted" and "non-finite X_BT_measured at start" in bad.status.reason


def test_a_rejected_goal_aborts_with_the_trajectory_reason():
    logic = _logic()
    state = _initial(logic)
    changes = logic.step(state, 0.05, EstimateSet(), X_BT,
                         GoalStatus(rejected=1, last_rejection="beyond the joint limits"), None)
    assert changes["status"].phase == "aborted"
    assert changes["status"].reason == "goal rejected by the trajectory: beyond the joint limits"


def test_a_look_starts_after_settling_and_waits_for_fresh_samples():
    logic = _logic()
    state = _initial(logic)
    state = _apply(state, {"status": dataclasses.replace(state.status, step="moving"),
                           "goal": dataclasses.replace(state.goal, arrival_time=1.0)})
    X_CO2 = RigidTransform([0.0, 0.0, 1.0])
    assert logic.step(state, 0.9, _estimates(0.9, 4, X_CO2), X_BT, GoalStatus(), None) == {}
    state = _apply(state, logic.step(state, 1.0, _estimates(0.9, 4, X_CO2), X_BT, GoalStatus(), None))
    assert state.status.step == "settling"
    assert logic.step(state, 1.45, _estimates(1.2, 5, X_CO2), X_BT, GoalStatus(), None) == {}
    state = _apply(state, logic.step(state, 1.5, _estimates(1.5, 6, X_CO2), X_BT, GoalStatus(), None))
    assert state.status.step == "looking" and state.look == Look(1.5, ((1, 6), (2, 6)))
    # Two new samples are not enough (3 per look): it holds and says why, once.
    changes = logic.step(state, 2.1, _estimates(2.1, 8, X_CO2), X_BT, GoalStatus(), None)
    assert set(changes) == {"status"} and "waiting for vision" in changes["status"].note
    state = _apply(state, changes)
    assert logic.step(state, 2.15, _estimates(2.1, 8, X_CO2), X_BT, GoalStatus(), None) == {}


def _converged_look(logic, t):
    """A look whose slab is aligned with the peg (orientation converged)."""
    state = _initial(logic)
    state = _apply(state, {"status": dataclasses.replace(state.status, step="looking"),
                           "look": Look(t - 1.0, ((1, 0), (2, 0)))})
    X_CO2 = X_CO1 @ RigidTransform([0.05, 0.0, 0.5])  # same orientation: converged
    return state, _estimates(t, 3, X_CO2)


def test_orientation_done_starts_the_path_and_its_segments_count_as_commands():
    logic = _logic()
    state, estimates = _converged_look(logic, 5.0)
    changes = logic.step(state, 5.0, estimates, X_BT, GoalStatus(accepted=1), None)
    assert set(changes) == {"status", "goal", "path"}
    state = _apply(state, changes)
    assert state.status.phase == "calibration" and state.status.step == "path"
    assert state.path.phase == "recording" and state.path.start_time == 5.0
    assert state.goal.X_BT_ref.IsExactlyEqualTo(X_BT)  # at rest on the measured pose
    # lead_time_s later the first segment begins (one command) and streams from the start pose.
    assert logic.step(state, 5.15, estimates, X_BT, GoalStatus(accepted=1), None) == {}
    state = _apply(state, logic.step(state, 5.2, estimates, X_BT, GoalStatus(accepted=1), None))
    assert state.path.phase == "moving" and state.status.count("calibration") == 1
    assert state.status.command_times == (("calibration", 5.2),)
    state = _apply(state, logic.step(state, 5.7, estimates, X_BT, GoalStatus(accepted=2), None))
    moved = state.goal.X_BT_ref.translation() - X_BT.translation()
    assert 0.0 < np.linalg.norm(moved) < 0.05 and state.goal.X_BT_ref is state.path.X_BT_ref


def test_path_failure_and_unsafe_paths_abort():
    logic = _logic()
    state, estimates = _converged_look(logic, 5.0)
    state = _apply(state, logic.step(state, 5.0, estimates, X_BT, GoalStatus(accepted=1), None))
    state = _apply(state, logic.step(state, 5.2, estimates, X_BT, GoalStatus(accepted=1), None))
    rejected = GoalStatus(accepted=1, rejected=1, last_rejection="outside the workspace")
    changes = logic.step(state, 5.3, estimates, X_BT, rejected, None)
    assert changes["status"].phase == "aborted"
    assert changes["status"].reason == ("calibration path failed: waypoint 1 rejected: "
                                        "outside the workspace")
    timid = _logic(dataclasses.replace(CONFIG, max_command_translation=0.1))  # 0.2 m segment
    state, estimates = _converged_look(timid, 5.0)
    changes = timid.step(state, 5.0, estimates, X_BT, GoalStatus(accepted=1), None)
    assert changes["status"].phase == "aborted" and changes["status"].unsafe_refused == 1
    assert "unsafe command refused: calibration path: goal 0.20 m away" in changes["status"].reason


def test_after_the_calibration_the_crane_settles_before_a_fresh_look():
    logic = _logic()
    state, estimates = _converged_look(logic, 5.0)
    state = _apply(state, {
        "status": dataclasses.replace(state.status, phase="calibration", step="calibrating"),
        "goal": dataclasses.replace(state.goal, arrival_time=8.0),
        "path": CalibrationPathStatus(phase="done", end_time=8.3)})
    changes = logic.step(state, 8.35, estimates, X_BT, GoalStatus(), None)
    assert changes["status"].note == "holding: waiting for the calibration result"
    timeout = logic.step(state, 8.3 + CONFIG.calibration_timeout_s + 0.05, estimates, X_BT,
                         GoalStatus(), None)
    assert "calibration: no result 10 s after the path" in timeout["status"].reason
    failed = types.SimpleNamespace(success=False, failure_reason="residual 7 mm")
    changes = logic.step(state, 8.35, estimates, X_BT, GoalStatus(), failed)
    assert changes["status"].reason == "calibration failed: residual 7 mm"
    # A calibration far from the kinematic camera rotation is refused (failed odometry gave one
    # 169 deg off); a mounting error of 2 deg is not.
    wrong = types.SimpleNamespace(success=True, R_BC=X_BT.rotation() @ RollPitchYaw(0.2, 0, 0).ToRotationMatrix())
    changes = logic.step(state, 8.35, estimates, X_BT, GoalStatus(), wrong)
    assert changes["status"].phase == "aborted"
    assert changes["status"].reason.startswith("calibration implausible: R_BC 11.5 deg from the kinematic")
    mounted = types.SimpleNamespace(success=True,
                                    R_BC=X_BT.rotation() @ RollPitchYaw(np.radians(2.0), 0, 0).ToRotationMatrix())
    assert logic.step(state, 8.35, estimates, X_BT, GoalStatus(), mounted)["status"].phase == "position"
    result = types.SimpleNamespace(success=True, R_BC=X_BT.rotation())
    state = _apply(state, logic.step(state, 8.35, estimates, X_BT, GoalStatus(), result))
    assert state.status.phase == "position" and state.status.step == "settling"
    assert state.status.calibration is result
    # The look waits for the settle time after the last arrival and counts from then.
    assert logic.step(state, 8.45, _estimates(8.4, 20, X_CO1), X_BT, GoalStatus(), None) == {}
    state = _apply(state, logic.step(state, 8.5, _estimates(8.4, 21, X_CO1), X_BT,
                                     GoalStatus(), None))
    assert state.status.step == "looking" and state.look == Look(8.5, ((1, 21), (2, 21)))


def test_finished_task_changes_nothing():
    logic = _logic()
    state = _initial(logic, 0.0, RigidTransform([np.nan, 0, 0]))
    assert logic.step(state, 1.0, EstimateSet(), X_BT, GoalStatus(accepted=1), None) == {}


@pytest.mark.parametrize("bad", [RigidTransform([np.inf, 0, 0])])
def test_non_finite_kinematics_aborts(bad):
    logic = _logic()
    changes = logic.step(_initial(logic), 0.05, EstimateSet(), bad, GoalStatus(), None)
    assert changes["status"].reason == "non-finite X_BT_measured: holding"


def test_a_position_command_stands_off_until_the_peg_is_over_the_hole():
    from hdlr import alignment

    logic = _logic()
    state, _ = _converged_look(logic, 5.0)
    calibration = types.SimpleNamespace(success=True, R_BC=X_BT.rotation())
    state = _apply(state, {"status": dataclasses.replace(state.status, phase="position", calibration=calibration)})
    R_CHk = RollPitchYaw(np.radians([2.0, -3.0, 0.0])).ToRotationMatrix()
    for lateral, offset in ((0.010, CONFIG.depth_offset + CONFIG.approach_standoff), (0.002, CONFIG.depth_offset)):
        # the hole 0.3 m ahead of the peg tip, `lateral` to its side (in the hole frame)
        p_CHk = X_CO1.translation() + R_CHk.matrix() @ [lateral, 0.0, 0.3]
        X_CO2 = RigidTransform(R_CHk, p_CHk) @ X_O2HK.inverse()
        sent = logic._position(state, 5.0, X_CO1, X_CO2, X_BT, GoalStatus(accepted=1))
        p_C = alignment.position_error_C(X_CO1, X_CO2, X_O2HK, offset)
        expected = X_BT.translation() + X_BT.rotation().matrix() @ p_C
        assert np.allclose(sent.goal.X_BT_ref.translation(), expected, atol=1e-9), lateral


def test_near_orientation_turns_the_tool_about_the_peg_tip_and_the_calibration_with_it():
    from hdlr import alignment
    from hdlr.kinematics import rotation_angle

    config = dataclasses.replace(CONFIG, near_orientation_tolerance_deg=0.5, max_near_orientation_commands=1)
    logic = _logic(config)
    state, _ = _converged_look(logic, 5.0)
    # The calibrated camera 2 deg off the nominal, the path started from X_BT.
    R_BC = X_BT.rotation() @ RollPitchYaw(np.radians([2.0, 0.0, 0.0])).ToRotationMatrix()
    calibration = types.SimpleNamespace(success=True, R_BC=R_BC)
    path = CalibrationPathStatus(waypoints=(X_BT,))
    state = _apply(state, {"status": dataclasses.replace(state.status, phase="position", calibration=calibration),
                           "path": path})
    # The hole right under the tip but its normal 3 deg off the peg's axis: converged in position.
    R_CHk = RollPitchYaw(np.radians([3.0, 0.0, 0.0])).ToRotationMatrix()
    X_CO2 = RigidTransform(R_CHk, X_CO1.translation() + R_CHk.matrix() @ [0.0, 0.0, CONFIG.depth_offset]) \
        @ X_O2HK.inverse()
    assert np.allclose(alignment.position_error_C(X_CO1, X_CO2, X_O2HK, CONFIG.depth_offset), 0.0, atol=1e-12)
    # Before any position command (still far) the look does not turn; it would have converged.
    far = logic._position(state, 5.0, X_CO1, X_CO2, X_BT, GoalStatus(accepted=1))
    assert far.status.phase == "done" and far.status.converged
    near = _apply(state, {"status": dataclasses.replace(state.status, commands=(("position", 1),))})
    sent = logic._position(near, 5.0, X_CO1, X_CO2, X_BT, GoalStatus(accepted=1))
    assert sent.status.phase == "position" and sent.status.count("near_orientation") == 1
    assert sent.status.count("position") == 2  # a near turn is a position command
    goal = sent.goal.X_BT_ref
    # The camera turns by eq:rotdiff's camera-frame rotation (3 deg), seen in the base through R_BC ...
    R_delta = alignment.symmetric_rotation_difference(X_CO1.rotation(), X_CO2.rotation())
    R_turn = goal.rotation() @ X_BT.rotation().inverse()
    assert np.allclose(R_turn.matrix(), (R_BC @ R_delta @ R_BC.inverse()).matrix(), atol=1e-12)
    assert abs(np.degrees(rotation_angle(R_turn, X_BT.rotation().inverse() @ X_BT.rotation())) - 3.0) < 1e-6
    # ... about the tip: the tip's base position (camera + R_BC p_CO1) is where it was.
    tip_before = X_BT.translation() + R_BC.matrix() @ X_CO1.translation()
    tip_after = goal.translation() + (R_turn @ R_BC).matrix() @ X_CO1.translation()
    assert np.allclose(tip_after, tip_before, atol=1e-12)
    # Afterwards the peg's axis agrees with the hole's: the next look converges, and eq:psm5 uses
    # R_BC turned with the tool.
    after = _apply(near, {"status": sent.status, "goal": sent.goal})
    assert np.allclose(logic._R_BC(after).matrix(), (R_turn @ R_BC).matrix(), atol=1e-12)
    X_CO2_aligned = RigidTransform(X_CO1.rotation(), X_CO1.translation() + [0.0, 0.0, CONFIG.depth_offset]) \
        @ X_O2HK.inverse()
    done = logic._position(after, 6.0, X_CO1, X_CO2_aligned, goal, GoalStatus(accepted=2))
    assert done.status.phase == "done" and done.status.converged
    # At most max_near_orientation_commands: then the misaligned look converges on position alone.
    limit = logic._position(after, 6.0, X_CO1, X_CO2, goal, GoalStatus(accepted=2))
    assert limit.status.phase == "done"
