"""Point-to-plane ICP on depth point clouds, started from a predicted pose: the odometry backend
"icp" (hdlr.perception.odometry).

The dense OpenCV odometry takes no initial guess, so it must track against keyframes a few
centimetres apart, and under realistic depth noise every keyframe hand-over adds about a millimetre
(docs/sensing.md). Started from the last tracked pose, ICP converges against a keyframe far
away, so the short calibration path can be tracked against its first frame alone: the error of
one registration, not a sum of them. Clouds take every few pixels, with normals from their
neighbours, and the residuals are Tukey-weighted (noise at 3 m is ~1 cm; flying pixels and
occlusion edges are outliers).
"""

from __future__ import annotations

import numpy as np

# The reference frame's cloud is built once: (frame, cloud) by id(frame), a few kept.
_CLOUDS: dict = {}
_CLOUDS_KEPT = 4


def depth_cloud(depth: np.ndarray, K: np.ndarray, stride: int, normal_neighbours: int):
    """An Open3D point cloud (camera frame, metres) of the valid (> 0) depth pixels on a grid of
    every `stride`-th pixel, with normals from their nearest neighbours, towards the camera."""
    from hdlr.perception.open3d_threads import open3d

    o3d = open3d()

    sub = depth[::stride, ::stride]
    v, u = np.nonzero(sub > 0)
    z = sub[v, u].astype(np.float64)
    u, v = u * stride, v * stride
    points = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], axis=1)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=normal_neighbours))
    cloud.orient_normals_towards_camera_location(np.zeros(3))
    return cloud


def _cloud_of(frame, K, config):
    key = id(frame)
    if key in _CLOUDS and _CLOUDS[key][0] is frame:
        return _CLOUDS[key][1]
    stride = max(1, round(config.icp_stride_px * frame.depth.shape[1] / 640))  # the same angular density
    cloud = depth_cloud(frame.depth, K, stride, config.icp_normal_neighbours)
    if len(_CLOUDS) >= _CLOUDS_KEPT:
        _CLOUDS.pop(next(iter(_CLOUDS)))
    _CLOUDS[key] = (frame, cloud)  # the frame is kept with it, so its id is not reused meanwhile
    return cloud


def icp_odometry(src, dst, K: np.ndarray, config, init: np.ndarray | None = None) -> tuple[bool, np.ndarray]:
    """T with T · p_src = p_dst (camera coordinates), by point-to-plane ICP from `init` (4×4,
    identity when None), coarse to fine over `config.icp_max_distance_m`."""
    from hdlr.perception.open3d_threads import open3d

    o3d = open3d()

    registration = o3d.pipelines.registration
    source, target = _cloud_of(src, K, config), _cloud_of(dst, K, config)
    if len(source.points) < 100 or len(target.points) < 100:
        return False, np.eye(4)
    T = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    estimation = registration.TransformationEstimationPointToPlane(registration.TukeyLoss(k=config.icp_tukey_m))
    criteria = registration.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7,
                                                   max_iteration=config.icp_iterations)
    fitness = 0.0
    for distance in config.icp_max_distance_m:
        result = registration.registration_icp(source, target, distance, T, estimation, criteria)
        T, fitness = np.asarray(result.transformation), result.fitness
    return bool(fitness >= config.icp_min_fitness), T
