import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from hdlr.kinematics import hat, rotation_angle, so3_exp
from hdlr.systems.quintic_trajectory import QuinticTrajectory
from hdlr.trajectories import MotionLimits, QuinticSegment, quintic_coefficients, quintic_time_scaling

LIMITS = MotionLimits(0.1, 0.1, 0.1, 0.15, 1.0)


def test_quintic_boundary_conditions():
    x0, v0, a0, x1, T = np.array([1.0]), np.array([0.2]), np.array([-0.1]), np.array([2.0]), 3.0
    c = quintic_coefficients(x0, v0, a0, x1, T)[:, 0]
    position = np.polynomial.Polynomial(c)
    velocity, acceleration = position.deriv(), position.deriv(2)
    np.testing.assert_allclose([position(0), velocity(0), acceleration(0)], [1.0, 0.2, -0.1])
    np.testing.assert_allclose([position(T), velocity(T), acceleration(T)], [2.0, 0, 0], atol=1e-12)


def test_segment_respects_limits_and_ends_on_goal():
    X0 = RigidTransform(RotationMatrix.MakeXRotation(0.3), [4.5, 0.0, 1.8])
    X1 = RigidTransform(X0.rotation() @ RotationMatrix.MakeZRotation(math.radians(10)), [4.8, 0.0, 1.6])
    segment = QuinticSegment.plan(0.0, X0, np.zeros(6), np.zeros(6), X1, LIMITS)
    times = np.linspace(0, segment.duration, 400)
    V = np.array([segment.evaluate(t)[1] for t in times])
    assert np.linalg.norm(V[:, 3:], axis=1).max() <= LIMITS.max_linear_velocity * 1.001
    assert np.linalg.norm(V[:, :3], axis=1).max() <= LIMITS.max_angular_velocity * 1.001
    X_end, V_end, A_end = segment.evaluate(segment.duration + 1.0)
    np.testing.assert_allclose(X_end.GetAsMatrix4(), X1.GetAsMatrix4(), atol=1e-9)
    np.testing.assert_allclose(V_end, 0.0)
    # From rest, the orientation follows slerp: the rotation axis stays fixed.
    X_mid = segment.evaluate(segment.duration / 2)[0]
    assert rotation_angle(X_mid.rotation().matrix(), X0.rotation().matrix()) == pytest.approx(
        math.radians(5), rel=1e-6
    )


def test_velocity_is_the_derivative_of_the_pose():
    X0 = RigidTransform([4.5, 0.0, 1.8])
    X1 = RigidTransform(RotationMatrix.MakeYRotation(0.2), [4.7, 0.1, 1.7])
    segment = QuinticSegment.plan(0.0, X0, np.zeros(6), np.zeros(6), X1, LIMITS)
    t, h = 0.4 * segment.duration, 1e-6
    X_a, V, _ = segment.evaluate(t)
    X_b = segment.evaluate(t + h)[0]
    np.testing.assert_allclose((X_b.translation() - X_a.translation()) / h, V[3:], atol=1e-6)
    from hdlr.kinematics import rotation_error

    w = rotation_error(X_a.rotation().matrix(), X_b.rotation().matrix()) / h
    np.testing.assert_allclose(w, V[:3], atol=1e-6)


def _dut(kinematics):
    return QuinticTrajectory(kinematics, 0.001, LIMITS)


def _start(dut, kinematics, q, goal):
    context = dut.CreateDefaultContext()
    dut.X_BT_measured_input.FixValue(context, kinematics.X_BT(q))
    dut.q_input.FixValue(context, q)
    dut.X_BT_ref_input.FixValue(context, goal)
    simulator = Simulator(dut, context)
    simulator.Initialize()
    return context, simulator


def test_new_goal_mid_motion_causes_no_jump(kinematics, q_home):
    dut = _dut(kinematics)
    X0 = kinematics.X_BT(q_home)
    goal_a = RigidTransform(X0.rotation(), X0.translation() + [0.3, 0.0, -0.2])
    context, simulator = _start(dut, kinematics, q_home, goal_a)
    simulator.AdvanceTo(2.0)
    before_X = dut.X_BT_d_output.Eval(context).translation().copy()
    before_V = dut.V_BT_d_output.Eval(context).copy()
    assert np.linalg.norm(before_V[3:]) > 0.01  # moving
    turn = RotationMatrix.MakeZRotation(math.radians(5))
    goal_b = RigidTransform(X0.rotation() @ turn, X0.translation() + [0.0, 0.2, 0.1])
    dut.X_BT_ref_input.FixValue(context, goal_b)
    simulator.AdvanceTo(2.001)
    after_X = dut.X_BT_d_output.Eval(context).translation()
    after_V = dut.V_BT_d_output.Eval(context)
    # One millisecond later: position moved by about V h, velocity barely changed.
    np.testing.assert_allclose(after_X, before_X + 0.001 * before_V[3:], atol=1e-6)
    np.testing.assert_allclose(after_V, before_V, atol=2e-4)
    status = dut.goal_status_output.Eval(context)
    assert status.accepted == 2
    simulator.AdvanceTo(status.arrival_time + 0.01)
    np.testing.assert_allclose(
        dut.X_BT_d_output.Eval(context).GetAsMatrix4(), goal_b.GetAsMatrix4(), atol=1e-9
    )


@pytest.mark.parametrize(
    "bad_offset, reason",
    [([math.nan, 0.0, 0.0], "not finite"), ([3.0, 0.0, 0.0], "outside the workspace")],
)
def test_bad_goal_is_rejected_and_the_crane_holds(kinematics, q_home, bad_offset, reason):
    dut = _dut(kinematics)
    X0 = kinematics.X_BT(q_home)
    context, simulator = _start(dut, kinematics, q_home, X0)
    simulator.AdvanceTo(0.1)
    dut.X_BT_ref_input.FixValue(context, RigidTransform(X0.rotation(), X0.translation() + bad_offset))
    simulator.AdvanceTo(1.0)
    status = dut.goal_status_output.Eval(context)
    assert status.rejected == 1 and reason in status.last_rejection
    X_d = dut.X_BT_d_output.Eval(context)
    np.testing.assert_allclose(X_d.GetAsMatrix4(), X0.GetAsMatrix4(), atol=1e-12)
    np.testing.assert_allclose(dut.V_BT_d_output.Eval(context), 0.0)


def _so3_left_jacobian(theta: np.ndarray) -> np.ndarray:
    """J_l with d/dt exp([theta]) = [J_l(theta) theta_dot] exp([theta])."""
    angle = float(np.linalg.norm(theta))
    K = hat(theta)
    if angle < 1e-6:
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return (np.eye(3) + ((1 - math.cos(angle)) / angle**2) * K
            + ((angle - math.sin(angle)) / angle**3) * K @ K)


def _evaluate_reference(segment: QuinticSegment, t: float):
    """QuinticSegment.evaluate in plain numpy: the reference the compiled kernel is tested
    against."""
    if t - segment.t0 >= segment.duration:
        return segment.evaluate(t)  # held at the goal (not the kernel)
    tau = max(t - segment.t0, 0.0)
    powers = np.array([[1, tau, tau**2, tau**3, tau**4, tau**5],
                       [0, 1, 2 * tau, 3 * tau**2, 4 * tau**3, 5 * tau**4],
                       [0, 0, 2, 6 * tau, 12 * tau**2, 20 * tau**3]])
    y, y_dot, y_ddot = powers @ segment.coefficients
    J_l = _so3_left_jacobian(y[:3])
    R = so3_exp(y[:3]) @ segment.R0
    V = np.concatenate([J_l @ y_dot[:3], y_dot[3:]])
    # The J_l-dot term is second order in theta_dot and left out.
    A = np.concatenate([J_l @ y_ddot[:3], y_ddot[3:]])
    return RigidTransform(RotationMatrix(R), y[3:]), V, A


def test_rest_to_rest_time_scaling_is_the_same_quintic():
    tau = np.linspace(0.0, 1.0, 11)
    c = quintic_coefficients(0.0, 0.0, 0.0, 1.0, 1.0)
    np.testing.assert_allclose(c, [0, 0, 0, 10, -15, 6], atol=1e-12)
    np.testing.assert_allclose(quintic_time_scaling(tau), np.polynomial.Polynomial(c)(tau),
                               atol=1e-15)


def test_compiled_evaluation_matches_reference():
    X0 = RigidTransform(RotationMatrix.MakeXRotation(0.3), [4.5, 0.0, 1.8])
    X1 = RigidTransform(X0.rotation() @ RotationMatrix.MakeYRotation(0.4), [4.8, 0.2, 1.6])
    segment = QuinticSegment.plan(0.0, X0, np.array([0.01, 0, 0, 0.05, 0, 0]), np.zeros(6), X1, LIMITS)
    for t in np.linspace(0, segment.duration * 1.1, 17):
        X_a, V_a, A_a = segment.evaluate(t)
        X_b, V_b, A_b = _evaluate_reference(segment, t)
        np.testing.assert_allclose(X_a.GetAsMatrix4(), X_b.GetAsMatrix4(), atol=1e-12)
        np.testing.assert_allclose(V_a, V_b, atol=1e-12)
        np.testing.assert_allclose(A_a, A_b, atol=1e-12)
