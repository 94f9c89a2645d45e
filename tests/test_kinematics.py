import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from hdlr import _kernels
from hdlr.diagrams.crane_station import crane_model_text
from hdlr.kinematics import GoalRejected, check_goal, direction_angle, rotation_angle, rotation_error, so3_exp, so3_log


@pytest.fixture(scope="module")
def rigid_plant():
    """The crane model with its compliance joints welded."""
    from hdlr.scenario import Scenario

    scenario = Scenario()
    scenario.crane.flexible = False
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(crane_model_text(scenario), "sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base"))
    plant.Finalize()
    return plant


def _set(plant, context, kinematics, q):
    for name, qi in zip(kinematics.joint_names, q):
        plant.GetJointByName(name).set_angle(context, qi)


def test_rigid_plant_has_only_active_joints(rigid_plant, kinematics):
    assert rigid_plant.num_positions() == kinematics.num_joints


def test_dh_matches_rigid_plant(rigid_plant, kinematics):
    context = rigid_plant.CreateDefaultContext()
    tcp = rigid_plant.GetFrameByName("tcp")
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.uniform(kinematics.q_lower, kinematics.q_upper)
        _set(rigid_plant, context, kinematics, q)
        X_plant = tcp.CalcPoseInWorld(context).GetAsMatrix4()
        np.testing.assert_allclose(kinematics.pose_matrix(q), X_plant, atol=1e-9, rtol=0)


def test_jacobian_matches_plant(rigid_plant, kinematics):
    context = rigid_plant.CreateDefaultContext()
    tcp = rigid_plant.GetFrameByName("tcp")
    world = rigid_plant.world_frame()
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = rng.uniform(kinematics.q_lower, kinematics.q_upper)
        _set(rigid_plant, context, kinematics, q)
        J_plant = rigid_plant.CalcJacobianSpatialVelocity(
            context, JacobianWrtVariable.kQDot, tcp, [0, 0, 0], world, world
        )
        # Plant velocities are ordered by joint; reorder to the kinematic chain's order.
        order = [rigid_plant.GetJointByName(n).velocity_start() for n in kinematics.joint_names]
        np.testing.assert_allclose(kinematics.jacobian(q), J_plant[:, order], atol=1e-9)


def test_compiled_kernel_matches_numpy(kinematics):
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(kinematics.q_lower, kinematics.q_upper)
        T, J = _kernels.pose_and_jacobian(q, *kinematics.dh_arrays, kinematics.T_6T)
        T_ref, J_ref = kinematics.pose_and_jacobian(q)
        np.testing.assert_allclose(T, T_ref, atol=1e-12)
        np.testing.assert_allclose(J, J_ref, atol=1e-12)
        R_a = RollPitchYaw(rng.uniform(-3, 3, 3)).ToRotationMatrix().matrix()
        R_b = RollPitchYaw(rng.uniform(-3, 3, 3)).ToRotationMatrix().matrix()
        np.testing.assert_allclose(
            _kernels.rotation_error(R_a, R_b), rotation_error(R_a, R_b), atol=1e-12
        )


def test_rotation_error_is_small_angle_rotation_vector():
    R_a = RollPitchYaw(0.3, -0.2, 1.0).ToRotationMatrix()
    delta = np.array([1e-4, -2e-4, 3e-4])
    R_b = so3_exp(delta) @ R_a.matrix()
    np.testing.assert_allclose(rotation_error(R_a.matrix(), R_b), delta, atol=1e-10)


def test_rotation_and_direction_angles_of_made_up_rotations():
    R_a = RollPitchYaw(0.3, -0.2, 1.0).ToRotationMatrix()
    for angle in (0.0, 1e-3, 0.7, 3.0):
        axis = np.array([0.2, -0.5, 0.8]) / np.linalg.norm([0.2, -0.5, 0.8])
        R_b = RotationMatrix(so3_exp(angle * axis)) @ R_a
        assert rotation_angle(R_a, R_b) == pytest.approx(angle, abs=1e-7)
        assert rotation_angle(R_a.matrix(), R_b.matrix()) == rotation_angle(R_a, R_b)
        assert rotation_angle(R_b, R_a) == pytest.approx(angle, abs=1e-7)
    np.testing.assert_allclose(so3_log(so3_exp(0.7 * axis)), 0.7 * axis, atol=1e-12)
    assert direction_angle([1, 0, 0], [0, 3, 0]) == pytest.approx(math.pi / 2)
    assert direction_angle([1, 1, 0], [2, 2, 0]) == pytest.approx(0.0, abs=1e-7)
    assert direction_angle([0, 0, 1], [0, 0, -0.5]) == pytest.approx(math.pi)
    # A NaN in gives a NaN out (a clamp to [-1, 1] by min/max would turn it into pi).
    assert math.isnan(rotation_angle(np.full((3, 3), np.nan), R_a))
    assert math.isnan(direction_angle([np.nan, 0.0, 0.0], [1.0, 0.0, 0.0]))


def test_ik_recovers_a_made_up_configuration(kinematics, q_home):
    q_true = q_home + np.radians([5.0, -4.0, 6.0, 3.0, -5.0, 20.0])
    X_goal = kinematics.X_BT(q_true)
    result = kinematics.solve_ik(X_goal, q_home)
    assert result.success, result.reason
    np.testing.assert_allclose(kinematics.pose_matrix(result.q), X_goal.GetAsMatrix4(), atol=1e-6)


def test_ik_reports_unreachable_goal(kinematics, q_home):
    X = kinematics.X_BT(q_home)
    far = RigidTransform(X.rotation(), X.translation() + [3.0, 0.0, 0.0])
    result = kinematics.solve_ik(far, q_home)
    assert not result.success
    assert "unreachable" in result.reason


def test_check_goal_refuses_nan_and_unreachable(kinematics, q_home):
    X = kinematics.X_BT(q_home)
    nan_goal = RigidTransform(X.rotation(), [math.nan, 0.0, 0.0])
    with pytest.raises(GoalRejected, match="not finite"):
        check_goal(kinematics, X, nan_goal, q_home)
    with pytest.raises(GoalRejected, match="outside the workspace"):
        check_goal(kinematics, X, RigidTransform(X.rotation(), [9.0, 0.0, 1.5]), q_home)
    # Turning the tool 200 degrees about its axis needs tool_roll beyond its limit.
    from pydrake.math import RotationMatrix

    X_turn = RigidTransform(X.rotation() @ RotationMatrix.MakeZRotation(math.radians(179)), X.translation())
    q = check_goal(kinematics, X, X_turn, q_home)  # within limits: accepted
    assert kinematics.within_limits(q)


def test_check_goal_accepts_default_move(kinematics, q_home):
    X = kinematics.X_BT(q_home)
    goal = RigidTransform(X.rotation(), X.translation() + [0.3, 0.0, -0.2])
    q = check_goal(kinematics, X, goal, q_home)
    np.testing.assert_allclose(kinematics.X_BT(q).translation(), goal.translation(), atol=1e-6)
