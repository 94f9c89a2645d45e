import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hdlr import vision_control as vc
from hdlr.scenario.task import ConsistencyConfig


def _R(rpy_deg):
    return RotationMatrix(RollPitchYaw(np.radians(rpy_deg)))


def test_rotation_difference_turns_peg_onto_slab():
    R_CO1, R_CO2 = _R([10, -20, 5]), _R([-3, 12, 40])
    R_delta = vc.rotation_difference(R_CO1, R_CO2)  # eq:rotdiff
    # The camera turned by R_Δ sees the (rigidly held) peg with the slab's world orientation:
    # R_WO1' = R_WC R_Δ R_CO1 must equal R_WO2 = R_WC R_CO2.
    np.testing.assert_allclose((R_delta @ R_CO1).matrix(), R_CO2.matrix(), atol=1e-12)


def test_symmetric_difference_aligns_axes_without_twist():
    R_CO1, R_CO2 = _R([5, 8, 0]), _R([-4, 2, 70])  # 70 deg of (irrelevant) twist
    R_delta = vc.symmetric_rotation_difference(R_CO1, R_CO2)
    z1_new = (R_delta @ R_CO1).matrix()[:, 2]
    np.testing.assert_allclose(z1_new, R_CO2.matrix()[:, 2], atol=1e-12)
    # The swing is the smallest rotation that does it: its angle is the axis angle.
    angle = math.degrees(R_delta.ToAngleAxis().angle())
    assert angle == pytest.approx(vc.axis_angle_deg(R_CO1, R_CO2), abs=1e-9)
    assert angle < 15.0  # the 70-degree twist is left out
    assert vc.symmetric_rotation_difference(R_CO1, R_CO1).IsExactlyIdentity() or \
        np.allclose(vc.symmetric_rotation_difference(R_CO1, R_CO1).matrix(), np.eye(3))


def test_orientation_reference_keeps_position():
    X_BT = RigidTransform(_R([0, 90, 0]), [4.0, 0.2, 1.5])
    ref = vc.orientation_reference(X_BT, _R([2, 0, 0]))  # eq:rotdiff2
    np.testing.assert_allclose(ref.translation(), X_BT.translation())
    np.testing.assert_allclose(ref.rotation().matrix(), (X_BT.rotation() @ _R([2, 0, 0])).matrix())


def test_position_error_is_zero_at_the_desired_configuration():
    X_CO2 = RigidTransform(_R([3, -5, 2]), [0.05, 0.1, 1.2])
    X_O2Hk = RigidTransform([0.09, 0.07, 0.0])
    z_o = 0.01
    X_CO1 = X_CO2 @ X_O2Hk @ RigidTransform([0, 0, -z_o])  # tip z_o in front of hole k
    np.testing.assert_allclose(vc.position_error_C(X_CO1, X_CO2, X_O2Hk, z_o), 0, atol=1e-12)
    moved = RigidTransform(X_CO1.rotation(), X_CO1.translation() + [0.01, -0.02, 0.03])
    np.testing.assert_allclose(vc.position_error_C(moved, X_CO2, X_O2Hk, z_o),
                               [-0.01, 0.02, -0.03], atol=1e-12)


def test_calibrated_position_reference():
    R_BC = _R([-90, 0, -90])
    p_C = np.array([0.01, 0.02, 0.3])
    p_B = vc.calibrated_error(R_BC, p_C)  # eq:psm5
    np.testing.assert_allclose(p_B, R_BC.matrix() @ p_C)
    R_BT = _R([1, 2, 3])
    ref = vc.position_reference(R_BT, [4, 0, 1], p_B)  # eq:psm6
    np.testing.assert_allclose(ref.translation(), np.array([4, 0, 1]) + p_B)
    np.testing.assert_allclose(ref.rotation().matrix(), R_BT.matrix())


def test_gma_update_is_sign_consistent_and_interpolates():
    X0 = RigidTransform(_R([0, 0, 0]), [0, 0, 0])
    q = _R([0, 0, 20]).ToQuaternion().wxyz()
    X1_minus = RigidTransform(Quaternion(-q), [1.0, 0, 0])  # -q is the same rotation
    X = vc.gma_update(X0, X1_minus, 0.5)
    np.testing.assert_allclose(X.translation(), [0.5, 0, 0])
    assert math.degrees(X.rotation().ToAngleAxis().angle()) == pytest.approx(10.0, abs=1e-9)
    assert vc.gma_update(None, X1_minus, 0.3).IsExactlyEqualTo(X1_minus)
    with pytest.raises(ValueError):
        vc.gma_update(X0, X0, 0.0)


def test_gma_delay_and_measured_lag():
    delay = vc.gma_delay(0.25, 0.3)
    assert delay["mean_lag_s"] == pytest.approx(0.9)
    assert delay["step_50_percent_s"] == pytest.approx(0.6)  # 1 - 0.75^3 > 0.5
    # A ramp filtered by the GMA lags by (1 - w)/w samples.
    times = np.arange(60) * 0.3
    raw = np.minimum(times, 9.0)
    filtered = np.array([X.translation()[0] for X in vc.gma_filter_sequence(
        [RigidTransform([r, 0, 0]) for r in raw], 0.25)])
    assert vc.measured_lag_s(times, raw, filtered) == pytest.approx(0.9, abs=0.31)
    assert math.isnan(vc.measured_lag_s(times[:3], raw[:3], filtered[:3]))


def test_consistency_checks_name_the_failure():
    c = ConsistencyConfig()
    R_look = _R([-90, 0, -90])  # a camera looking along base +x, level
    upright = RigidTransform(RotationMatrix(), [0, 0, 1.0])  # slab frame = camera frame
    assert vc.check_slab(upright, R_look, c) == ""
    upside_down = RigidTransform(_R([0, 0, 180]), [0, 0, 1.0])
    assert "upright" in vc.check_slab(upside_down, R_look, c)
    turned_away = RigidTransform(_R([0, 80, 0]), [0, 0, 1.0])
    assert "facing" in vc.check_slab(turned_away, R_look, c)
    assert "distance" in vc.check_slab(RigidTransform([0, 0, 5.0]), R_look, c)
    nominal = RigidTransform([0, 0.1, 0.4])
    assert vc.check_peg(nominal, nominal, c) == ""
    assert "mount" in vc.check_peg(RigidTransform([0, 0.2, 0.4]), nominal, c)
    assert "jumped" in vc.check_jump(RigidTransform([0.2, 0, 1]), RigidTransform([0, 0, 1]), c)
    assert vc.check_jump(RigidTransform([0.01, 0, 1]), RigidTransform([0, 0, 1]), c) == ""
    assert "apart" in vc.check_pair(RigidTransform([0, 0, 0.4]), RigidTransform([0, 0, 3.5]), c)
    nan = RigidTransform(RotationMatrix(), [np.nan, 0, 1])
    assert "non-finite" in vc.check_slab(nan, R_look, c)


def test_true_tip_error_in_hole():
    X_WO2 = RigidTransform(_R([-90, 0, -90]), [5.5, 0, 1.3])
    X_O2Hk = RigidTransform([0.09, 0.07, 0])
    X_WO1 = X_WO2 @ X_O2Hk @ RigidTransform([0.001, -0.002, -0.012])
    lateral, depth, _ = vc.true_tip_error_in_hole(X_WO1, X_WO2, X_O2Hk, 0.010)
    assert lateral == pytest.approx(math.hypot(0.001, 0.002))
    assert depth == pytest.approx(-0.002)
