"""Synthetic calibration recordings with known answers, for tests and benchmarks.

The kinematic TCP runs the quintic path of eq:psm1–psm3. The true TCP is the kinematic one bent
about a horizontal axis through a pivot (a lumped boom compliance), by an angle that grows with
the reach; the true camera sits on the true TCP with a small mounting error X_TC. VO reports the
true camera motion relative to its first frame, with noise, a clock offset, dropped frames and
outlier poses.
"""


import dataclasses
import math

import numpy as np
import scipy.spatial.transform
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hdlr.calibration.path import CalibrationPathConfig, calibration_path_waypoints, sample_calibration_path
from hdlr.calibration.trajectory import PoseTrajectory


@dataclasses.dataclass
class SyntheticCalibrationConfig:
    """How a synthetic recording is made."""

    # The synthetic benchmark keeps the slow 10 s + 20 s execution of the path it was built and
    # measured on (the simulated default is 2 s + 4 s; docs/calibration.md compares the two).
    path: CalibrationPathConfig = dataclasses.field(
        default_factory=lambda: CalibrationPathConfig(segment_durations=[10.0, 20.0]))
    vo_rate: float = 30.0  # [Hz]
    tcp_rate: float = 100.0  # [Hz]
    # White VO noise per frame: position [m] and rotation [rad] standard deviations per axis.
    vo_position_noise: float = 0.0003
    vo_rotation_noise: float = math.radians(0.05)
    # VO time stamps = true capture times + this [s].
    time_offset: float = 0.0
    # Fractions of VO frames dropped and replaced by outlier poses.
    dropped_fraction: float = 0.0
    outlier_fraction: float = 0.0
    # Outlier poses jump by a uniform distance in [0.2, 1] × this [m] and rotate up to this [rad].
    outlier_position: float = 0.05
    outlier_rotation: float = math.radians(5.0)
    # Camera mounting error: rotation angle [rad] about a random axis, and offset [m].
    mount_rotation: float = math.radians(2.0)
    mount_offset: float = 0.01
    # Boom bending: angle at the start [rad], its growth per metre of horizontal reach [rad/m],
    # and the pivot's distance [m] behind the TCP.
    bending_angle: float = math.radians(0.5)
    bending_rate: float = math.radians(0.02)
    bending_pivot_distance: float = 3.0


@dataclasses.dataclass(frozen=True)
class SyntheticCalibrationCase:
    """A recording and its truths."""

    vo: PoseTrajectory  # X_C0C(t) as measured
    tcp: PoseTrajectory  # X_BT(t) from rigid kinematics
    X_BC0_true: RigidTransform  # true camera pose at the first VO frame
    X_BC0_kinematic: RigidTransform  # what the matching should recover (kinematic_camera_pose)
    p_BC_true: np.ndarray  # true camera positions at the VO frames (N×3)


def _bending(p_BT: np.ndarray, reach0: float, pivot_height: float,
             config: SyntheticCalibrationConfig) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (N×3×3) and translations (N×3) of the bending X_B'B applied on the left.

    The pivot is fixed in the slew frame (at the start reach minus the pivot distance), so it and
    the bending axis turn with the slew angle of each TCP position."""
    reach_vector = p_BT * np.array([1.0, 1.0, 0.0])
    reach = np.linalg.norm(reach_vector, axis=1)
    direction = reach_vector / reach[:, None]
    axis = np.cross(direction, [0.0, 0.0, -1.0])  # positive angle tips the boom down
    angle = config.bending_angle + config.bending_rate * (reach - reach0)
    R = scipy.spatial.transform.Rotation.from_rotvec(axis * angle[:, None]).as_matrix()
    pivot = (reach0 - config.bending_pivot_distance) * direction
    pivot[:, 2] = pivot_height
    t = pivot - np.einsum("nij,nj->ni", R, pivot)
    return R, t


def make_synthetic_case(rng: np.random.Generator,
                        config: SyntheticCalibrationConfig = SyntheticCalibrationConfig()
                        ) -> SyntheticCalibrationCase:
    """A random start pose and mounting, then the recordings of one calibration path."""
    # Start pose: TCP ahead of the crane, camera-like orientation (z roughly forward-down).
    yaw = rng.uniform(-0.5, 0.5)
    p_BT0 = np.array([3.5 * math.cos(yaw), 3.5 * math.sin(yaw), rng.uniform(0.5, 1.5)])
    R_BT0 = RollPitchYaw(rng.uniform(-math.pi, math.pi), rng.uniform(-0.6, 0.6),
                         rng.uniform(-math.pi, math.pi)).ToRotationMatrix()
    X_BT0 = RigidTransform(R_BT0, p_BT0)
    waypoints = calibration_path_waypoints(X_BT0, config.path)
    duration = float(sum(config.path.segment_durations))

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    offset = rng.normal(size=3)
    X_TC = RigidTransform(
        RotationMatrix(scipy.spatial.transform.Rotation.from_rotvec(
            config.mount_rotation * axis).as_matrix()),
        config.mount_offset * offset / np.linalg.norm(offset))

    tcp_times = np.arange(0.0, duration + 1e-9, 1.0 / config.tcp_rate)
    p_BT, R_BT = sample_calibration_path(waypoints, config.path.segment_durations, tcp_times)
    tcp = PoseTrajectory(tcp_times, np.repeat(R_BT[None], len(tcp_times), axis=0), p_BT)

    vo_capture = np.arange(0.0, duration + 1e-9, 1.0 / config.vo_rate)
    p_enc, _ = sample_calibration_path(waypoints, config.path.segment_durations, vo_capture)
    reach0 = float(np.linalg.norm(p_BT0[:2]))
    pivot_height = p_BT0[2] + 0.5
    R_bend, t_bend = _bending(p_enc, reach0, pivot_height, config)
    R_BT_true = R_bend @ R_BT
    p_BT_true = np.einsum("nij,nj->ni", R_bend, p_enc) + t_bend
    R_TC, p_TC = X_TC.rotation().matrix(), X_TC.translation()
    R_BC = R_BT_true @ R_TC
    p_BC = p_BT_true + R_BT_true @ p_TC
    R_C0B = R_BC[0].T
    R_C0C = R_C0B @ R_BC
    p_C0C = (p_BC - p_BC[0]) @ R_C0B.T

    n = len(vo_capture)
    noise_rotation = scipy.spatial.transform.Rotation.from_rotvec(
        rng.normal(scale=config.vo_rotation_noise, size=(n, 3))).as_matrix()
    R_vo = R_C0C @ noise_rotation
    p_vo = p_C0C + rng.normal(scale=config.vo_position_noise, size=(n, 3))
    R_vo[0], p_vo[0] = np.eye(3), np.zeros(3)  # VO defines C0 by its first frame
    outliers = np.flatnonzero(rng.random(n) < config.outlier_fraction)
    outliers = outliers[outliers > 0]
    for k in outliers:
        jump = rng.normal(size=3)
        p_vo[k] += config.outlier_position * rng.uniform(0.2, 1.0) * jump / np.linalg.norm(jump)
        R_vo[k] = R_vo[k] @ scipy.spatial.transform.Rotation.from_rotvec(
            rng.uniform(-1.0, 1.0, size=3) * config.outlier_rotation).as_matrix()
    keep = np.ones(n, dtype=bool)
    keep[1:] = rng.random(n - 1) >= config.dropped_fraction
    vo = PoseTrajectory(vo_capture[keep] + config.time_offset, R_vo[keep], p_vo[keep])

    X_BC0_true = RigidTransform(RotationMatrix(R_BC[0]), p_BC[0])
    X_BT_true0 = RigidTransform(RotationMatrix(R_BT_true[0]), p_BT_true[0])
    X_TC0 = X_BT_true0.inverse().multiply(X_BC0_true)
    X_BC0_kinematic = RigidTransform(R_BT0.multiply(X_TC0.rotation()), p_BT0)
    return SyntheticCalibrationCase(vo=vo, tcp=tcp, X_BC0_true=X_BC0_true,
                                    X_BC0_kinematic=X_BC0_kinematic, p_BC_true=p_BC[keep])
