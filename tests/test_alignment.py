"""The alignment equations (eq:rotdiff, eq:rotdiff2, eq:psm4–psm6) against answers made up
beforehand."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hdlr import alignment


def _R(rpy_deg):
    return RotationMatrix(RollPitchYaw(np.radians(rpy_deg)))


def test_rotation_difference_turns_peg_onto_slab():
    R_CO1, R_CO2 = _R([10, -20, 5]), _R([-3, 12, 40])
    R_delta = alignment.rotation_difference(R_CO1, R_CO2)  # eq:rotdiff
    # The camera turned by R_Δ sees the (rigidly held) peg with the slab's world orientation:
    # R_WO1' = R_WC R_Δ R_CO1 must equal R_WO2 = R_WC R_CO2.
    np.testing.assert_allclose((R_delta @ R_CO1).matrix(), R_CO2.matrix(), atol=1e-12)


def test_symmetric_difference_aligns_axes_without_twist():
    R_CO1, R_CO2 = _R([5, 8, 0]), _R([-4, 2, 70])  # 70 deg of (irrelevant) twist
    R_delta = alignment.symmetric_rotation_difference(R_CO1, R_CO2)
    z1_new = (R_delta @ R_CO1).matrix()[:, 2]
    np.testing.assert_allclose(z1_new, R_CO2.matrix()[:, 2], atol=1e-12)
    # The swing is the smallest rotation that does it: its angle is the axis angle.
    angle = math.degrees(R_delta.ToAngleAxis().angle())
    assert angle == pytest.approx(alignment.axis_angle_deg(R_CO1, R_CO2), abs=1e-9)
    assert angle < 15.0  # the 70-degree twist is left out
    assert alignment.symmetric_rotation_difference(R_CO1, R_CO1).IsExactlyIdentity() or \
        np.allclose(alignment.symmetric_rotation_difference(R_CO1, R_CO1).matrix(), np.eye(3))


def test_orientation_reference_keeps_position():
    X_BT = RigidTransform(_R([0, 90, 0]), [4.0, 0.2, 1.5])
    ref = alignment.orientation_reference(X_BT, _R([2, 0, 0]))  # eq:rotdiff2
    np.testing.assert_allclose(ref.translation(), X_BT.translation())
    np.testing.assert_allclose(ref.rotation().matrix(), (X_BT.rotation() @ _R([2, 0, 0])).matrix())


def test_position_error_is_zero_at_the_desired_configuration():
    X_CO2 = RigidTransform(_R([3, -5, 2]), [0.05, 0.1, 1.2])
    X_O2Hk = RigidTransform([0.09, 0.07, 0.0])
    z_o = 0.01
    X_CO1 = X_CO2 @ X_O2Hk @ RigidTransform([0, 0, -z_o])  # tip z_o in front of hole k
    np.testing.assert_allclose(alignment.position_error_C(X_CO1, X_CO2, X_O2Hk, z_o), 0, atol=1e-12)
    moved = RigidTransform(X_CO1.rotation(), X_CO1.translation() + [0.01, -0.02, 0.03])
    np.testing.assert_allclose(alignment.position_error_C(moved, X_CO2, X_O2Hk, z_o),
                               [-0.01, 0.02, -0.03], atol=1e-12)


def test_calibrated_position_reference():
    R_BC = _R([-90, 0, -90])
    p_C = np.array([0.01, 0.02, 0.3])
    p_B = alignment.calibrated_error(R_BC, p_C)  # eq:psm5
    np.testing.assert_allclose(p_B, R_BC.matrix() @ p_C)
    R_BT = _R([1, 2, 3])
    ref = alignment.position_reference(R_BT, [4, 0, 1], p_B)  # eq:psm6
    np.testing.assert_allclose(ref.translation(), np.array([4, 0, 1]) + p_B)
    np.testing.assert_allclose(ref.rotation().matrix(), R_BT.matrix())


def test_true_tip_error_in_hole():
    X_WO2 = RigidTransform(_R([-90, 0, -90]), [5.5, 0, 1.3])
    X_O2Hk = RigidTransform([0.09, 0.07, 0])
    X_WO1 = X_WO2 @ X_O2Hk @ RigidTransform([0.001, -0.002, -0.012])
    lateral, depth, _ = alignment.true_tip_error_in_hole(X_WO1, X_WO2, X_O2Hk, 0.010)
    assert lateral == pytest.approx(math.hypot(0.001, 0.002))
    assert depth == pytest.approx(-0.002)
