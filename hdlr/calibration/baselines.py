"""Baseline calibrations on the same recorded trajectories: Kabsch with time correspondences,
Open3D point-to-point ICP and OpenCV hand-eye calibration (AX = XB)."""

from __future__ import annotations

import time

import numpy as np
import scipy.spatial.transform
from pydrake.math import RigidTransform, RotationMatrix

from hdlr.calibration.coarse import coarse_alignment
from hdlr.calibration.result import CalibrationResult, densify_polyline, make_result
from hdlr.calibration.trajectory import (
    PoseTrajectory,
    check_time_overlap,
    check_trajectory,
    interpolate_positions,
    median_filtered_positions,
)


def kabsch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising Σ |target − (R source + t)|² (Kabsch/Umeyama without scale)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    U, _, Vt = np.linalg.svd((target - mu_t).T @ (source - mu_s))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    return R, mu_t - R @ mu_s


def calibrate_kabsch(vo: PoseTrajectory, tcp: PoseTrajectory, config) -> CalibrationResult:
    """Kabsch on VO positions paired with the TCP positions interpolated at the VO time stamps
    (the clocks are trusted as they are)."""
    start = time.perf_counter()
    check_trajectory(vo, "VO trajectory", config.degeneracy)
    check_trajectory(tcp, "TCP trajectory", config.degeneracy)
    inside = check_time_overlap(vo, tcp, config.degeneracy.min_frames)
    R, t = kabsch(vo.p[inside], interpolate_positions(tcp, vo.times[inside]))
    p_vo = median_filtered_positions(vo.p, config.degeneracy.median_window)
    return make_result("kabsch", RigidTransform(), RigidTransform(RotationMatrix(R), t), p_vo,
                       tcp, time.perf_counter() - start, config.max_mean_residual,
                       num_vo_frames=len(vo))


def calibrate_icp(vo: PoseTrajectory, tcp: PoseTrajectory, config) -> CalibrationResult:
    """Open3D point-to-point ICP of the coarsely aligned VO positions onto the TCP polyline."""
    from hdlr.perception.open3d_threads import open3d

    o3d = open3d()

    start = time.perf_counter()
    check_trajectory(vo, "VO trajectory", config.degeneracy)
    check_trajectory(tcp, "TCP trajectory", config.degeneracy)
    p_vo = median_filtered_positions(vo.p, config.degeneracy.median_window)
    X_cfa = coarse_alignment(vo, tcp, p_vo)
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        vo.p @ X_cfa.rotation().matrix().T + X_cfa.translation()))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        densify_polyline(tcp.p, 0.5 * config.keyframe_spacing)))
    registration = o3d.pipelines.registration.registration_icp(
        source, target, config.icp_max_correspondence_distance, np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(
            max_iteration=config.icp_max_iterations))
    failure = "" if registration.fitness > 0 else "ICP found no correspondences"
    X_fm = RigidTransform(np.array(registration.transformation))
    return make_result("icp", X_cfa, X_fm, p_vo, tcp, time.perf_counter() - start,
                       config.max_mean_residual, num_vo_frames=len(vo), failure_reason=failure)


def _project_to_rotation(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0]) @ Vt


def calibrate_hand_eye(vo: PoseTrajectory, tcp: PoseTrajectory, config) -> CalibrationResult:
    """cv2.calibrateHandEye on stations evenly spread in time.

    OpenCV's gripper→base is X_BT(t_k) and target→cam is X_CkC0 = X_C0C(t_k)⁻¹ (the first camera
    frame C0 is fixed in the world, playing the calibration target); it returns cam→gripper, X_TC.
    Then X_BC0 = X_BT(t_0) X_TC. With the orientation held, the relative motions are pure
    translations and AX = XB loses its rotation axes: this is the method's known degeneracy.
    """
    import cv2

    start = time.perf_counter()
    check_trajectory(vo, "VO trajectory", config.degeneracy)
    check_trajectory(tcp, "TCP trajectory", config.degeneracy)
    inside = check_time_overlap(vo, tcp, config.degeneracy.min_frames)
    index = np.flatnonzero(inside)
    stations = index[np.unique(np.linspace(0, len(index) - 1, config.hand_eye_stations)
                               .round().astype(int))]
    times = vo.times[stations]
    slerp = scipy.spatial.transform.Slerp(
        tcp.times, scipy.spatial.transform.Rotation.from_matrix(tcp.R))
    R_BT = slerp(np.clip(times, tcp.times[0], tcp.times[-1])).as_matrix()
    p_BT = interpolate_positions(tcp, times)
    R_CC0 = np.transpose(vo.R[stations], (0, 2, 1))
    p_CC0 = -np.einsum("nij,nj->ni", R_CC0, vo.p[stations])
    method = getattr(cv2, f"CALIB_HAND_EYE_{config.hand_eye_method.upper()}")
    failure = ""
    try:
        R_TC, p_TC = cv2.calibrateHandEye(list(R_BT), list(p_BT), list(R_CC0), list(p_CC0),
                                          method=method)
        R_TC, p_TC = np.asarray(R_TC, dtype=float), np.asarray(p_TC, dtype=float).reshape(3)
    except cv2.error as error:
        R_TC, p_TC = np.eye(3), np.full(3, np.nan)
        failure = f"cv2.calibrateHandEye failed: {error}"
    if not failure and np.array_equal(R_TC, np.eye(3)) and not np.any(p_TC):
        # OpenCV logs "not enough informative motions" and returns the identity.
        failure = "cv2.calibrateHandEye found no solution (the motions have too little rotation)"
    if not (np.all(np.isfinite(R_TC)) and np.all(np.isfinite(p_TC))):
        R_TC, p_TC = np.eye(3), np.zeros(3)
        failure = failure or "cv2.calibrateHandEye returned a non-finite transform"
    X_TC = RigidTransform(RotationMatrix(_project_to_rotation(R_TC)), p_TC)
    R_BT0 = slerp(np.clip(vo.times[0], tcp.times[0], tcp.times[-1])).as_matrix()
    X_BT0 = RigidTransform(RotationMatrix(_project_to_rotation(R_BT0)),
                           interpolate_positions(tcp, vo.times[:1])[0])
    p_vo = median_filtered_positions(vo.p, config.degeneracy.median_window)
    return make_result("hand_eye", RigidTransform(), X_BT0.multiply(X_TC), p_vo, tcp,
                       time.perf_counter() - start, config.max_mean_residual,
                       num_vo_frames=len(vo), failure_reason=failure)
