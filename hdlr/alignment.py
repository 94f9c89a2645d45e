"""The alignment equations of the paper's Section 3.4 (vision-based control) as plain functions.

Frames: C camera (for this crane the nominal tool frame T), O1 peg, O2 slab, Hk hole k,
B crane base. Estimates are X_CO1 and X_CO2; X_BT is the rigid kinematics of the encoders.

- Orientation alignment: eq:rotdiff (quaternion difference) and eq:rotdiff2 (the new TCP
  reference). The peg is symmetric about its z axis, so only two rotational degrees of freedom
  matter: `symmetric_rotation_difference` keeps the swing that brings the peg axis onto the hole
  normal and drops the twist about the axis (the paper does the same by fixing the symmetry-axis
  row of both rotations).
- Position alignment: eq:psm4 (camera-frame error with the depth offset z_o), eq:psm5 (rotated by
  the calibrated R_BC) and eq:psm6 (the new TCP reference, orientation held).
- The metrics that grade them: the paper's Euler angles of R_Δ and the true tip error.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hdlr.kinematics import direction_angle

# --------------------------------------------------------------------------- orientation

def rotation_difference(R_CO1: RotationMatrix, R_CO2: RotationMatrix) -> RotationMatrix:
    """eq:rotdiff: q_Δ = q_O2 q_O1⁻¹, as the rotation R_Δ = R_CO2 R_CO1ᵀ (in C).

    Turning the camera by R_Δ about its own frame turns the rigidly held peg onto the slab's
    orientation: R_C'O1 = R_CO1 stays, so R_CC' = R_CO2 R_CO1ᵀ gives R_WO1' = R_WO2.
    """
    q1 = R_CO1.ToQuaternion()
    q2 = R_CO2.ToQuaternion()
    return RotationMatrix(q2.multiply(q1.inverse()))


def symmetric_rotation_difference(R_CO1: RotationMatrix, R_CO2: RotationMatrix) -> RotationMatrix:
    """eq:rotdiff for a tool symmetric about its z axis: the shortest rotation (in C) that carries
    the peg axis z_O1 onto the hole normal z_O2, the twist about the symmetry axis left out."""
    a = R_CO1.matrix()[:, 2]
    b = R_CO2.matrix()[:, 2]
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    c = float(np.clip(np.dot(a, b), -1.0, 1.0))
    if s < 1e-12:
        if c > 0:
            return RotationMatrix()
        # Opposite axes: any perpendicular axis; never expected for a peg facing its slab.
        perpendicular = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(perpendicular) < 1e-6:
            perpendicular = np.cross(a, [0.0, 1.0, 0.0])
        axis, s = perpendicular, np.linalg.norm(perpendicular)
    return RotationMatrix(AngleAxis(math.atan2(s, c), axis / s))


def orientation_reference(X_BT: RigidTransform, R_delta: RotationMatrix) -> RigidTransform:
    """eq:rotdiff2: T_ref = X_BT · [R_Δ 0; 0 1] (the TCP turns about its own origin)."""
    return X_BT @ RigidTransform(R_delta, np.zeros(3))


def euler_xyz_abs_deg(R: RotationMatrix) -> np.ndarray:
    """|Euler XYZ angles| of R in degrees (the paper's Table 1 metric, applied to R_Δ)."""
    return np.abs(np.degrees(RollPitchYaw(R).vector()))


def axis_angle_deg(R_CO1: RotationMatrix, R_CO2: RotationMatrix) -> float:
    """Angle between the peg axis and the hole normal (deg): the error that matters."""
    return math.degrees(direction_angle(R_CO1.matrix()[:, 2], R_CO2.matrix()[:, 2]))


# --------------------------------------------------------------------------- position

def position_error_C(X_CO1: RigidTransform, X_CO2: RigidTransform, X_O2Hk: RigidTransform,
                     depth_offset: float) -> np.ndarray:
    """eq:psm4: the camera-frame translation that takes the peg tip to hole k, z_o short of it.

    The paper subtracts z_o from the camera z component; here the offset is applied along the
    hole's normal (which is the camera's z in the paper's setup, but 12° off it on this crane's
    tilted camera), so that z_o only ever shortens the approach.
    """
    X_CHk = X_CO2 @ X_O2Hk
    n_C = X_CHk.rotation().matrix()[:, 2]  # +z points into the slab
    p_target = X_CHk.translation() - depth_offset * n_C
    return p_target - X_CO1.translation()


def error_in_hole_frame(X_CO2: RigidTransform, X_O2Hk: RigidTransform, p_delta_C: np.ndarray
                        ) -> np.ndarray:
    """The eq:psm4 error expressed in the hole frame Hk: (lateral x, lateral y, along the normal)."""
    R_CHk = (X_CO2 @ X_O2Hk).rotation().matrix()
    return R_CHk.T @ np.asarray(p_delta_C, dtype=float)


def calibrated_error(R_BC: RotationMatrix, p_delta_C: np.ndarray) -> np.ndarray:
    """eq:psm5: the camera-frame error rotated into the base by the calibration (R_fm R_cfa)."""
    return R_BC.matrix() @ np.asarray(p_delta_C, dtype=float)


def position_reference(R_BT: RotationMatrix, p_BT: np.ndarray, p_delta_B: np.ndarray
                       ) -> RigidTransform:
    """eq:psm6: T_ref = [R_BT, p_Δ,calib + p_BT], the TCP orientation held."""
    return RigidTransform(R_BT, np.asarray(p_BT, dtype=float) + np.asarray(p_delta_B))


def turn_about_tip_reference(R_BT: RotationMatrix, p_BT: np.ndarray, p_delta_B: np.ndarray,
                             R_BC: RotationMatrix, R_delta: RotationMatrix, p_CO1: np.ndarray
                             ) -> RigidTransform:
    """eq:psm6 with a turn: the TCP reference that moves the peg tip by p_Δ (base) and turns the
    tool by the camera-frame rotation R_Δ (eq:rotdiff) about the tip, which sits at p_CO1 in the
    camera and so at R_BC·p_CO1 from the camera in the base (the mount offset, a few cm at most,
    taken as the camera's: the tip then moves by that offset times the turn's angle)."""
    R_turn = R_BC @ R_delta @ R_BC.inverse()  # the camera-frame rotation, in the base
    tip_B = R_BC.matrix() @ np.asarray(p_CO1, dtype=float)
    p = np.asarray(p_BT, dtype=float) + np.asarray(p_delta_B) + tip_B - R_turn.matrix() @ tip_B
    return RigidTransform(R_turn @ R_BT, p)


# --------------------------------------------------------------------------- evaluation

def true_tip_error_in_hole(X_WO1: RigidTransform, X_WO2: RigidTransform, X_O2Hk: RigidTransform,
                           depth_offset: float) -> tuple[float, float, np.ndarray]:
    """(lateral, depth error, p_HkO1) of the true peg tip in the hole frame [m]; the goal is
    p_HkO1 = (0, 0, -z_o), so depth error = p_z + z_o (positive: too deep)."""
    p = (X_WO2 @ X_O2Hk).inverse() @ X_WO1.translation()
    return float(np.hypot(p[0], p[1])), float(p[2] + depth_offset), p


def is_finite_pose(X: RigidTransform | None) -> bool:
    """Whether X is a pose at all: not None and free of NaN and infinity."""
    return X is not None and bool(np.all(np.isfinite(X.GetAsMatrix4())))
