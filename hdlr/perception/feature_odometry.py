"""Feature-based RGB-D odometry: the odometry backend "features" (hdlr.perception.odometry), in
the manner of the paper's ORB-SLAM3 RGB-D front end.

Corners of the keyframe's colour image are lifted to 3D with the keyframe's depth and found again
in the current image (pyramidal Lucas–Kanade started from the predicted pose, kept when the
backward track returns to the corner); the pose comes from a 3D–2D PnP RANSAC and a
Levenberg–Marquardt refinement on the inliers. The depth enters only through the keyframe
points (the median of a small window at each corner), so zero-mean depth noise does not shorten
the motion as it does in a dense registration of noisy surfaces (docs/sensing.md, calibration).

Measured on the calibration path (benchmarks/results/calibrate_realistic_ablation): insensitive to
the depth noise indeed, but the simulated textures move by up to 0.3 px between renders of a
1 mm motion (no antialiasing), and a few hundred corners on a distant scene leave rotation and
sideways motion entangled: 0.9 deg of camera rotation error under ideal sensing. Not the default.
"""

from __future__ import annotations

import numpy as np

# Corners and 3D points of a keyframe are computed once: (frame, data) by id(frame), a few kept.
_KEYFRAMES: dict = {}
_KEYFRAMES_KEPT = 4


def keyframe_points(frame, K: np.ndarray, config) -> tuple[np.ndarray, np.ndarray]:
    """(pixels N×2 float32, points N×3 in the keyframe camera [m]) of the
    keyframe's corners with a trustworthy depth (median of a window whose valid depths agree)."""
    import cv2

    key = id(frame)
    if key in _KEYFRAMES and _KEYFRAMES[key][0] is frame:
        return _KEYFRAMES[key][1]
    mask = np.where(frame.depth > 0, 255, 0).astype(np.uint8)
    mask = cv2.erode(mask, np.ones((5, 5), np.uint8))  # corners off the depth holes and the tool
    corners = cv2.goodFeaturesToTrack(frame.gray, config.feature_count, config.feature_quality,
                                      config.feature_min_distance_px, mask=mask, blockSize=7)
    pixels = np.zeros((0, 2), np.float32) if corners is None else corners.reshape(-1, 2)
    if len(pixels):
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        pixels = cv2.cornerSubPix(frame.gray, pixels.reshape(-1, 1, 2), (5, 5), (-1, -1),
                                  criteria).reshape(-1, 2)
    z = _window_depth(frame.depth, pixels, config.feature_depth_window_px, config.feature_depth_spread)
    keep = z > 0
    pixels, z = pixels[keep], z[keep]
    points = np.stack([(pixels[:, 0] - K[0, 2]) * z / K[0, 0], (pixels[:, 1] - K[1, 2]) * z / K[1, 1], z],
                      axis=1)
    data = (pixels.astype(np.float32), points)
    if len(_KEYFRAMES) >= _KEYFRAMES_KEPT:
        _KEYFRAMES.pop(next(iter(_KEYFRAMES)))
    _KEYFRAMES[key] = (frame, data)  # the frame is kept with it, so its id is not reused meanwhile
    return data


def _window_depth(depth: np.ndarray, pixels: np.ndarray, half: int, spread: float) -> np.ndarray:
    """Median of the valid depths in a (2 half + 1)² window around each pixel; 0 where fewer than
    half of them are valid or they spread (interquartile range) over `spread` times the median."""
    if len(pixels) == 0:
        return np.zeros(0)
    height, width = depth.shape
    u = np.clip(np.rint(pixels[:, 0]).astype(int), half, width - 1 - half)
    v = np.clip(np.rint(pixels[:, 1]).astype(int), half, height - 1 - half)
    offsets = np.arange(-half, half + 1)
    windows = depth[v[:, None, None] + offsets[None, :, None], u[:, None, None] + offsets[None, None, :]]
    windows = windows.reshape(len(pixels), -1).astype(np.float64)
    windows[windows <= 0] = np.nan
    valid = np.sum(np.isfinite(windows), axis=1)
    z = np.zeros(len(pixels))
    enough = valid * 2 >= windows.shape[1]
    if np.any(enough):
        q25, median, q75 = np.nanpercentile(windows[enough], [25, 50, 75], axis=1)
        z[enough] = np.where(q75 - q25 <= spread * median, median, 0.0)
    return z


def _project(points: np.ndarray, T: np.ndarray, K: np.ndarray) -> np.ndarray:
    p = points @ T[:3, :3].T + T[:3, 3]
    return np.stack([K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2], K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]], axis=1)


def _track_klt(reference, current, pixels, predicted, config):
    """Indices of the keyframe corners found in `current` and where (pyramidal LK from the
    predicted pixels, kept when the backward track returns within feature_backtrack_px)."""
    import cv2

    window = (config.feature_window_px, config.feature_window_px)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    found, status, _ = cv2.calcOpticalFlowPyrLK(
        reference.gray, current.gray, pixels.reshape(-1, 1, 2), predicted.reshape(-1, 1, 2).copy(),
        winSize=window, maxLevel=config.feature_pyramid_levels, criteria=criteria,
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    back, back_status, _ = cv2.calcOpticalFlowPyrLK(
        current.gray, reference.gray, found, pixels.reshape(-1, 1, 2).copy(), winSize=window,
        maxLevel=config.feature_pyramid_levels, criteria=criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    found, back = found.reshape(-1, 2), back.reshape(-1, 2)
    good = (status.ravel() == 1) & (back_status.ravel() == 1) & (
        np.linalg.norm(back - pixels, axis=1) < config.feature_backtrack_px)
    height, width = current.gray.shape
    inside = (found[:, 0] >= 0) & (found[:, 0] < width) & (found[:, 1] >= 0) & (found[:, 1] < height)
    index = np.nonzero(good & inside)[0]
    return index, found[index]


def feature_odometry(src, dst, K: np.ndarray, config, init: np.ndarray | None = None) -> tuple[bool, np.ndarray]:
    """T with T · p_src = p_dst (camera coordinates): `dst` is the keyframe whose corners are
    lifted to 3D, `src` the current frame they are found in; `init` (4×4) is the predicted T
    (identity when None)."""
    import cv2

    pixels, points = keyframe_points(dst, K, config)
    if len(points) < config.feature_min_inliers:
        return False, np.eye(4)
    T_guess = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    T_CK_guess = np.linalg.inv(T_guess)  # keyframe points into the current camera
    predicted = _project(points, T_CK_guess, K).astype(np.float32)
    index, found = _track_klt(dst, src, pixels, predicted, config)
    if len(index) < config.feature_min_inliers:
        return False, np.eye(4)
    K64 = np.asarray(K, dtype=np.float64)
    rvec, _ = cv2.Rodrigues(T_CK_guess[:3, :3])
    tvec = T_CK_guess[:3, 3].reshape(3, 1).copy()
    ok, rvec, tvec, inliers = cv2.solvePnPRansac(
        points[index], found.astype(np.float64), K64, None, rvec, tvec, useExtrinsicGuess=True,
        iterationsCount=config.feature_ransac_iterations, reprojectionError=config.feature_reprojection_px,
        confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or inliers is None or len(inliers) < config.feature_min_inliers:
        return False, np.eye(4)
    inliers = inliers.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(points[index[inliers]], found[inliers].astype(np.float64), K64, None,
                                      rvec, tvec)
    T_CK = np.eye(4)
    T_CK[:3, :3], T_CK[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
    return True, np.linalg.inv(T_CK)

