"""Motion-based calibration by trajectory matching: coarse alignment, hybrid-mixture fine
matching, and the registry of all methods (baselines in hdlr.calibration.baselines).

Inputs are the VO trajectory X_C0C(t) (in the first camera frame C0) and the rigid-kinematics TCP
trajectory X_BT(t) (in the base B), recorded while the path of eq:psm1–psm3 holds the TCP
orientation. For this crane the TCP frame is the camera's nominal frame, so the camera origin
traces the TCP path up to a constant offset, and what the matching can observe is the transform
that carries the VO points onto the TCP points: X_BC0 of eq:camTcalib. Its rotation R_BC maps
camera-frame displacements onto displacements of the kinematic TCP, which is what eq:psm5–psm6
need; bending of the boom that stays constant over the path is absorbed into it.
"""

from __future__ import annotations

import time
from typing import Callable

from pydrake.math import RigidTransform, RotationMatrix

from hdlr.calibration import baselines
from hdlr.calibration.coarse import coarse_alignment
from hdlr.calibration.config import CalibrationConfig
from hdlr.calibration.hybrid_mixture import register_hybrid_mixture
from hdlr.calibration.result import CalibrationResult, make_result
from hdlr.calibration.trajectory import (
    PoseTrajectory,
    check_trajectory,
    keyframe_means,
    keyframes,
    median_filtered_positions,
    motion_directions,
)


def calibrate_coarse(vo: PoseTrajectory, tcp: PoseTrajectory,
                     config: CalibrationConfig = CalibrationConfig()) -> CalibrationResult:
    """Coarse alignment alone (eq:Rcfa, eq:Tcfa): R_BC0 is taken to be the first TCP rotation."""
    start = time.perf_counter()
    check_trajectory(vo, "VO trajectory", config.degeneracy)
    check_trajectory(tcp, "TCP trajectory", config.degeneracy)
    p_vo = median_filtered_positions(vo.p, config.degeneracy.median_window)
    X_cfa = coarse_alignment(vo, tcp, p_vo)
    return make_result("coarse", X_cfa, RigidTransform(), p_vo, tcp,
                       time.perf_counter() - start, config.max_mean_residual,
                       num_vo_frames=len(vo))


def calibrate_hybrid_mixture(vo: PoseTrajectory, tcp: PoseTrajectory,
                             config: CalibrationConfig = CalibrationConfig()
                             ) -> CalibrationResult:
    """Coarse alignment, then hybrid-mixture fine matching T_fm; X_BC0 = T_fm · X_cfa.

    Each point set is reduced to keyframes `keyframe_spacing` apart along its running-median
    positions (which removes isolated outlier poses); a keyframe carries the mean of the frames it
    stands for, their count as weight, and the local direction of motion as orientation vector. Unlike the pose axes,
    that direction is carried by the same rigid transform as the positions whatever the camera's
    mounting rotation, and with the TCP orientation held it is the orientation information the
    path has. No time stamps are used, so rate differences, clock offsets and dropped frames do
    not enter; what outliers survive the median fall to the mixture's uniform component.
    """
    start = time.perf_counter()
    check_trajectory(vo, "VO trajectory", config.degeneracy)
    check_trajectory(tcp, "TCP trajectory", config.degeneracy)
    window = config.degeneracy.median_window
    p_vo_filtered = median_filtered_positions(vo.p, window)
    p_tcp_filtered = median_filtered_positions(tcp.p, window)
    X_cfa = coarse_alignment(vo, tcp, p_vo_filtered)  # eq:Rcfa, eq:Tcfa
    R_cfa, p_cfa = X_cfa.rotation().matrix(), X_cfa.translation()

    # Keyframes on the running-median positions; each keeps the mean of the frames it stands for
    # and their count as its weight, so the EM sees all frames at the cost of ~100 points.
    vo_keys = keyframes(p_vo_filtered, config.keyframe_spacing)
    tcp_keys = keyframes(p_tcp_filtered, config.keyframe_spacing)
    x, x_weights = keyframe_means(p_vo_filtered, vo_keys)
    y, y_weights = keyframe_means(p_tcp_filtered, tcp_keys)
    x = x @ R_cfa.T + p_cfa  # coarsely aligned VO points
    n = motion_directions(x)
    m = motion_directions(y)
    solution = register_hybrid_mixture(x, n, y, m, config.hybrid_mixture,
                                       x_weights=x_weights, y_weights=y_weights)
    X_fm = RigidTransform(RotationMatrix(solution.R), solution.t)
    failure = "" if solution.converged else (
        f"hybrid mixture EM did not converge in {solution.iterations} iterations")
    return make_result("hybrid_mixture", X_cfa, X_fm, p_vo_filtered, tcp,
                       time.perf_counter() - start, config.max_mean_residual,
                       iterations=solution.iterations, num_vo_frames=len(vo),
                       failure_reason=failure)


# Every method: (vo, tcp, config) -> CalibrationResult.
METHODS: dict[str, Callable[[PoseTrajectory, PoseTrajectory, CalibrationConfig],
                            CalibrationResult]] = {
    "hybrid_mixture": calibrate_hybrid_mixture,
    "coarse": calibrate_coarse,
    "kabsch": baselines.calibrate_kabsch,
    "icp": baselines.calibrate_icp,
    "hand_eye": baselines.calibrate_hand_eye,
}


def calibrate(vo: PoseTrajectory, tcp: PoseTrajectory,
              config: CalibrationConfig = CalibrationConfig(),
              method: str | None = None) -> CalibrationResult:
    """Runs `method` (default config.method); raises DegenerateCalibrationError on a degenerate
    path and returns a result with success=False when the method itself fails."""
    name = config.method if method is None else method
    if name not in METHODS:
        raise ValueError(f"unknown calibration method {name!r}; choose from {sorted(METHODS)}")
    return METHODS[name](vo, tcp, config)


def kinematic_camera_pose(X_BT_encoder: RigidTransform, X_BT_true: RigidTransform,
                          X_BC_true: RigidTransform) -> RigidTransform:
    """The X_BC0 that the matching should recover at the path start: the true camera mounting
    X_TC = X_BT_true⁻¹ X_BC_true put on the kinematic (encoder) TCP pose, with the camera origin on
    the TCP origin (a translation-only path cannot observe the mounting offset p_TC).

    Its rotation differs from the true R_BC by the boom's bending rotation R_BT_true R_BT_encoderᵀ;
    it is the rotation that turns a camera-frame error into the kinematic TCP motion that removes
    it (eq:psm5–psm6), so it is the truth for camera_rotation_error_deg of the matching itself.
    """
    X_TC = X_BT_true.inverse().multiply(X_BC_true)
    return RigidTransform(X_BT_encoder.rotation().multiply(X_TC.rotation()),
                          X_BT_encoder.translation())

