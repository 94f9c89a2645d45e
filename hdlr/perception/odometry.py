"""Keyframe RGB-D visual odometry accumulated into the camera trajectory X_C0C.

Backends: point-to-plane ICP from the last pose (the default, on noise-adaptively filtered depth),
OpenCV 5's cv2.Odometry, Open3D's compute_rgbd_odometry, and KLT corners with PnP.
Pixels that move with the camera (tool, wrist) must be excluded by a static validity mask, or the
odometry sees them standing still and underestimates the motion.

`odometry_step` is a pure function of an immutable `OdometryState`, so a LeafSystem can keep that
state in its Context; `RgbdOdometryAccumulator` wraps it for scripts and notebooks.
"""

import dataclasses
import threading

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix


@dataclasses.dataclass
class VisualOdometryConfig:
    """RGB-D odometry settings."""

    # "icp" (point-to-plane ICP from the last pose, hdlr/perception/icp_odometry.py), "opencv"
    # (cv2.Odometry, dense, no initial guess), "open3d" (compute_rgbd_odometry, hybrid term) or
    # "features" (KLT corners + PnP, hdlr/perception/feature_odometry.py). The default, ICP on
    # filtered depth against the path's first frame, is the one that keeps the calibration under
    # realistic depth noise (docs/sensing.md, calibration; benchmarks/results/calibrate_realistic_ablation).
    backend: str = "icp"
    # Depth range [m] of the pixels used.
    min_depth: float = 0.1
    max_depth: float = 4.0
    # Largest depth difference [m] between corresponding pixels.
    max_depth_difference: float = 0.07
    # A step moving more than this between two frames is rejected as a failure [m], [deg].
    max_translation_per_frame: float = 0.15
    max_rotation_per_frame_deg: float = 15.0
    # Edge-preserving smoothing of each depth image before it is used: "none", "median" (a
    # depth_filter_px median), "bilateral" (a depth_filter_px window, spatial std depth_filter_px,
    # range std depth_filter_range_m) or "adaptive" (the same in inverse depth, with a range std of
    # depth_filter_noise_multiple times the noise measured in the image: noise-free depth passes
    # unchanged). Why: zero-mean per-frame depth noise (~1 cm at 2.6 m) tilts the surface normals
    # the registration linearises about, and the noisy regressors shorten the motion it reports
    # along the directions few surfaces constrain (ICP reported the calibration path's first 51 mm,
    # across the image, 5 % short, the second 201 mm, down the image, true to 0.2 %): the matching
    # sees a sheared path and turns it into rotation error (dev seed 0: 1.27 deg; adaptive: 0.12).
    depth_filter: str = "adaptive"
    depth_filter_px: int = 15
    depth_filter_range_m: float = 0.05
    depth_filter_noise_multiple: float = 5.0
    # Fewest valid (finite, in range, unmasked) depth pixels for a frame to be used.
    min_valid_pixels: int = 2000
    # Gauss–Newton iterations per pyramid level, finest first (OpenCV backend).
    iteration_counts: list[int] = dataclasses.field(default_factory=lambda: [7, 7, 7, 10])
    # The OpenCV backend's terms: "depth" (ICP on the depth alone), "rgb_depth" (ICP + photometric)
    # or "rgb" (photometric, depth only to warp).
    terms: str = "depth"
    # Keyframes: each frame is tracked against the keyframe, which is replaced by the current frame
    # once the camera has moved this far from it [m], [deg] (both 0: frame to frame).
    # Measured on 46 frames of a 150 mm sweep of the calibration scene (docs/sensing.md): under
    # realistic depth noise and disparity quantization each frame pair is off by about 1 mm whatever
    # its baseline, so frame to frame sums up (rgb_depth 27 mm over 49 mm, depth 43 mm over 150 mm;
    # the calibration came out 41 deg wrong). ICP on depth against 12 mm keyframes: 1.7 mm over
    # 150 mm (8 mm: 6.0, 20 mm: 5.2; rgb_depth with 5 / 8 mm keyframes: 20 / 17 mm), ideal sensing
    # 0.04 mm, harsh 29 mm. The dense odometry takes no initial guess: keyframes much past 20 mm
    # stop converging (with backend opencv use 0.012 m / 1.2 deg). The guided ICP converges against
    # a keyframe far away, so by default the short calibration path is tracked against its first
    # frame alone: the error of one registration, not a sum of them.
    keyframe_translation: float = 0.5
    keyframe_rotation_deg: float = 20.0
    # Backend "icp" (hdlr/perception/icp_odometry.py): the clouds take every icp_stride_px-th pixel
    # of a 640-pixel-wide image (proportionally fewer pixels apart in a smaller one: the sideways
    # motion is pinned by the few surfaces across it, and at 320x240 every 4th pixel left too few
    # of them: the path was not tracked at all); normals from icp_normal_neighbours neighbours;
    # correspondence distances coarse to fine [m], iterations per distance, Tukey width [m], and the
    # fewest source points with a correspondence (fraction) for a step to count.
    icp_stride_px: int = 4
    icp_normal_neighbours: int = 20
    icp_max_distance_m: list[float] = dataclasses.field(default_factory=lambda: [0.04, 0.015])
    icp_iterations: int = 30
    icp_tukey_m: float = 0.01
    icp_min_fitness: float = 0.3
    # Backend "features" (hdlr/perception/feature_odometry.py): at most feature_count Shi-Tomasi
    # corners of quality feature_quality, feature_min_distance_px apart; a corner's depth is the
    # median of a (2 feature_depth_window_px + 1)^2 window whose interquartile range is within
    # feature_depth_spread of it; pyramidal Lucas-Kanade window and levels, forward-backward
    # tolerance [px]; PnP RANSAC threshold [px], iterations and the fewest inliers for a step.
    feature_count: int = 600
    feature_quality: float = 0.01
    feature_min_distance_px: float = 10.0
    feature_depth_window_px: int = 2
    feature_depth_spread: float = 0.02
    feature_window_px: int = 21
    feature_pyramid_levels: int = 3
    feature_backtrack_px: float = 0.5
    feature_reprojection_px: float = 1.5
    feature_ransac_iterations: int = 200
    feature_min_inliers: int = 30


@dataclasses.dataclass(frozen=True)
class RgbdFrame:
    """One prepared frame: RGB and gray images (uint8), depth [m] (float32, 0 where invalid)."""

    rgb: np.ndarray
    gray: np.ndarray
    depth: np.ndarray


@dataclasses.dataclass(frozen=True)
class OdometryState:
    """What the odometry carries between frames."""

    X_C0C: RigidTransform  # pose of the last successfully tracked frame in the first one
    reference: RgbdFrame | None  # the keyframe, against which the next frame is tracked
    num_frames: int  # frames offered so far
    num_failures: int  # frames that failed
    X_C0K: RigidTransform = dataclasses.field(default_factory=RigidTransform)  # the keyframe's pose


@dataclasses.dataclass(frozen=True)
class OdometryStatus:
    """The outcome of one frame: X_C0C is the latest estimate (unchanged when success is False)."""

    success: bool
    reason: str
    X_C0C: RigidTransform
    frame_index: int
    num_failures: int


def initial_odometry_state() -> OdometryState:
    """State before the first frame; the first valid frame defines C0."""
    return OdometryState(X_C0C=RigidTransform(), reference=None, num_frames=0, num_failures=0)


def prepare_rgbd_frame(color: np.ndarray, depth: np.ndarray, valid_mask: np.ndarray | None,
                       config: VisualOdometryConfig) -> tuple[RgbdFrame | None, str]:
    """Gray image and masked depth, or (None, reason) when the images cannot be used.

    `color` is H×W×3 (RGB) or H×W×4 (RGBA) uint8, or H×W gray; `depth` H×W [m] (NaN, inf and 0
    are invalid); `valid_mask` H×W bool, False on pixels to ignore (tool, wrist).
    """
    import cv2

    color = np.asarray(color)
    depth = np.asarray(depth)
    if color.size == 0 or depth.size == 0:
        return None, "empty image"
    if depth.ndim == 3 and depth.shape[2] == 1:
        depth = depth[:, :, 0]
    if color.shape[:2] != depth.shape:
        return None, f"color {color.shape[:2]} and depth {depth.shape} sizes differ"
    if color.dtype.kind == "f" and not np.all(np.isfinite(color)):
        return None, "non-finite color image"
    if color.ndim == 3:
        if color.dtype != np.uint8:
            color = np.clip(color[:, :, :3], 0, 255).astype(np.uint8)
        # Dropping alpha with cvtColor: the same bytes as a strided copy, 30x faster.
        rgb = (cv2.cvtColor(color, cv2.COLOR_RGBA2RGB) if color.shape[2] == 4
               else np.ascontiguousarray(color[:, :, :3]))
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    else:
        gray = np.clip(color, 0, 255).astype(np.uint8)
        rgb = cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB)
    depth = depth.astype(np.float32, copy=True)
    valid = np.isfinite(depth) & (depth >= config.min_depth) & (depth <= config.max_depth)
    if valid_mask is not None:
        valid_mask = np.asarray(valid_mask, dtype=bool)
        if valid_mask.shape != depth.shape:
            return None, f"mask {valid_mask.shape} and depth {depth.shape} sizes differ"
        valid &= valid_mask
    if np.count_nonzero(valid) < config.min_valid_pixels:
        return None, (f"only {np.count_nonzero(valid)} valid depth pixels "
                      f"(< {config.min_valid_pixels})")
    depth[~valid] = 0.0
    depth = filtered_depth(depth, config)
    return RgbdFrame(rgb=rgb, gray=gray, depth=depth), ""


def inverse_depth_noise(inverse_depth: np.ndarray) -> float:
    """Robust std of the per-pixel noise of an inverse-depth image (0 = invalid): the median
    absolute second difference along rows, which a plane's slope does not enter and edges barely
    move, over sqrt(6) (the std of a second difference of white noise) and 0.6745 (MAD to std)."""
    w = inverse_depth
    second = w[:, :-2] - 2.0 * w[:, 1:-1] + w[:, 2:]
    valid = (w[:, :-2] > 0) & (w[:, 1:-1] > 0) & (w[:, 2:] > 0)
    if not np.any(valid):
        return 0.0
    return float(np.median(np.abs(second[valid]))) / (0.6745 * np.sqrt(6.0))


def filtered_depth(depth: np.ndarray, config: VisualOdometryConfig) -> np.ndarray:
    """`config.depth_filter` applied to a depth image (0 = invalid, kept invalid)."""
    import cv2

    if config.depth_filter == "none":
        return depth
    valid = depth > 0
    if config.depth_filter == "median":
        smoothed = cv2.medianBlur(depth, config.depth_filter_px)
    elif config.depth_filter == "bilateral":
        smoothed = cv2.bilateralFilter(depth, config.depth_filter_px, config.depth_filter_range_m,
                                       config.depth_filter_px)
    elif config.depth_filter == "adaptive":
        # In inverse depth, where a stereo sensor's noise is about the same at every range; the
        # range std follows the noise measured in this image, so noise-free depth passes unchanged.
        inverse = np.where(valid, 1.0 / np.where(valid, depth, 1.0), 0.0).astype(np.float32)
        sigma = config.depth_filter_noise_multiple * inverse_depth_noise(inverse)
        if sigma <= 0.0:
            return depth
        inverse = cv2.bilateralFilter(inverse, config.depth_filter_px, sigma, config.depth_filter_px)
        smoothed = np.where(inverse > 0, 1.0 / np.where(inverse > 0, inverse, 1.0), 0.0).astype(np.float32)
    else:
        raise ValueError(f"unknown depth_filter {config.depth_filter!r}; choose none, median, bilateral or adaptive")
    return np.where(valid & (smoothed > 0), smoothed, 0).astype(np.float32)


# One configured cv2.Odometry per thread and settings: its first use builds the per-pixel
# normals computer of the image size and K (half the cost of a frame pair at 640x480), which
# cv2 keeps and reuses, a pure function of those settings. Per thread: that member is mutable.
_OPENCV_ODOMETRY = threading.local()


def _opencv_odometry(K: np.ndarray, config: VisualOdometryConfig):
    key = (config.terms, np.asarray(K, dtype=np.float32).tobytes(), config.min_depth, config.max_depth,
           config.max_depth_difference, config.max_translation_per_frame,
           config.max_rotation_per_frame_deg, tuple(config.iteration_counts))
    cache = getattr(_OPENCV_ODOMETRY, "by_settings", None)
    if cache is None:
        cache = _OPENCV_ODOMETRY.by_settings = {}
    if key not in cache:
        import cv2

        settings = cv2.OdometrySettings()
        settings.setCameraMatrix(np.asarray(K, dtype=np.float32))
        settings.setMinDepth(config.min_depth)
        settings.setMaxDepth(config.max_depth)
        settings.setMaxDepthDiff(config.max_depth_difference)
        settings.setMaxTranslation(config.max_translation_per_frame)
        settings.setMaxRotation(config.max_rotation_per_frame_deg)
        settings.setIterCounts(np.array(config.iteration_counts, dtype=np.int32).reshape(-1, 1))
        if len(cache) >= 8:  # a sweep over settings must not grow without bound
            cache.clear()
        terms = {"depth": cv2.OdometryType_DEPTH, "rgb_depth": cv2.OdometryType_RGB_DEPTH, "rgb": cv2.OdometryType_RGB}
        if config.terms not in terms:
            raise ValueError(f"unknown odometry terms {config.terms!r}; choose from {sorted(terms)}")
        cache[key] = cv2.Odometry(terms[config.terms], settings, cv2.OdometryAlgoType_COMMON)
    return cache[key]


def _odometry_opencv(src: RgbdFrame, dst: RgbdFrame, K: np.ndarray,
                     config: VisualOdometryConfig) -> tuple[bool, np.ndarray]:
    """cv2.Odometry returns Rt with Rt · p_src = p_dst (points in camera coordinates)."""
    import cv2

    odometry = _opencv_odometry(K, config)
    # The frame constructor's positional order is (depth, image, mask): pass keywords. The mask
    # must be 0/255, a 0/1 mask makes the RGB part fail.
    frames = [cv2.OdometryFrame(image=cv2.cvtColor(f.gray, cv2.COLOR_GRAY2BGR), depth=f.depth,
                                mask=np.where(f.depth > 0, 255, 0).astype(np.uint8))
              for f in (src, dst)]
    odometry.prepareFrames(*frames)
    ok, Rt = odometry.compute(*frames)
    return bool(ok), np.asarray(Rt, dtype=float)


def _odometry_open3d(src: RgbdFrame, dst: RgbdFrame, K: np.ndarray,
                     config: VisualOdometryConfig) -> tuple[bool, np.ndarray]:
    """Open3D returns T with T · p_src = p_dst."""
    from hdlr.perception.open3d_threads import open3d

    o3d = open3d()

    height, width = src.depth.shape
    intrinsic = o3d.camera.PinholeCameraIntrinsic(width, height, K[0, 0], K[1, 1], K[0, 2],
                                                  K[1, 2])
    images = [o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(f.rgb), o3d.geometry.Image(f.depth), depth_scale=1.0,
        depth_trunc=config.max_depth, convert_rgb_to_intensity=True) for f in (src, dst)]
    option = o3d.pipelines.odometry.OdometryOption(
        depth_diff_max=config.max_depth_difference, depth_min=config.min_depth,
        depth_max=config.max_depth)
    ok, T, _ = o3d.pipelines.odometry.compute_rgbd_odometry(
        images[0], images[1], intrinsic, np.eye(4),
        o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(), option)
    return bool(ok), np.asarray(T, dtype=float)


def _odometry_icp(src: RgbdFrame, dst: RgbdFrame, K: np.ndarray, config: VisualOdometryConfig,
                  init: np.ndarray | None = None) -> tuple[bool, np.ndarray]:
    from hdlr.perception.icp_odometry import icp_odometry

    return icp_odometry(src, dst, K, config, init)


def _odometry_features(src: RgbdFrame, dst: RgbdFrame, K: np.ndarray, config: VisualOdometryConfig,
                       init: np.ndarray | None = None) -> tuple[bool, np.ndarray]:
    from hdlr.perception.feature_odometry import feature_odometry

    return feature_odometry(src, dst, K, config, init)


BACKENDS = {"opencv": _odometry_opencv, "open3d": _odometry_open3d, "icp": _odometry_icp,
            "features": _odometry_features}
# Backends that start from a predicted pose (the last tracked one) rather than the identity.
GUIDED_BACKENDS = ("icp", "features")


def rgbd_odometry(reference: RgbdFrame, current: RgbdFrame, K: np.ndarray,
                  config: VisualOdometryConfig, X_RC_guess: RigidTransform | None = None
                  ) -> tuple[RigidTransform | None, str]:
    """X_RC, the pose of the current camera in the reference camera, or (None, reason).
    `X_RC_guess` starts the backends that take a guess (GUIDED_BACKENDS)."""
    if config.backend not in BACKENDS:
        raise ValueError(f"unknown odometry backend {config.backend!r}; "
                         f"choose from {sorted(BACKENDS)}")
    # Every backend returns the transform taking current-frame points into the reference frame
    # when the current frame is passed as the source: that is X_RC.
    if config.backend in GUIDED_BACKENDS:
        guess = None if X_RC_guess is None else X_RC_guess.GetAsMatrix4()
        ok, T = BACKENDS[config.backend](current, reference, K, config, guess)
    else:
        ok, T = BACKENDS[config.backend](current, reference, K, config)
    if not ok or not np.all(np.isfinite(T)):
        return None, f"{config.backend} odometry did not converge"
    U, _, Vt = np.linalg.svd(T[:3, :3])
    X_RC = RigidTransform(RotationMatrix(U @ Vt), T[:3, 3])
    # The step since the last frame: from the guess for a guided backend (its keyframe may be far).
    step = X_RC_guess.inverse() @ X_RC if config.backend in GUIDED_BACKENDS and X_RC_guess is not None else X_RC
    angle = np.degrees(np.linalg.norm(step.rotation().ToAngleAxis().angle()))
    if (np.linalg.norm(step.translation()) > config.max_translation_per_frame
            or angle > config.max_rotation_per_frame_deg):
        return None, "implausible jump between frames"
    return X_RC, ""


def _new_keyframe(X_KC: RigidTransform, config: VisualOdometryConfig) -> bool:
    """The current frame replaces the keyframe (always when the keyframe thresholds are 0)."""
    angle = np.degrees(X_KC.rotation().ToAngleAxis().angle())
    return (np.linalg.norm(X_KC.translation()) >= config.keyframe_translation
            or angle >= config.keyframe_rotation_deg)


def odometry_step(state: OdometryState, color: np.ndarray, depth: np.ndarray,
                  K: np.ndarray, config: VisualOdometryConfig,
                  valid_mask: np.ndarray | None = None) -> tuple[OdometryState, OdometryStatus]:
    """Tracks one frame against the keyframe (`VisualOdometryConfig.keyframe_*`; the last good
    frame when both are 0); a failure keeps the pose and is counted."""
    index = state.num_frames
    frame, reason = prepare_rgbd_frame(color, depth, valid_mask, config)
    if frame is not None and state.reference is None:
        new_state = OdometryState(RigidTransform(), frame, index + 1, state.num_failures, RigidTransform())
        return new_state, OdometryStatus(True, "", new_state.X_C0C, index, state.num_failures)
    if frame is not None:
        # The last tracked pose relative to the keyframe: the guided backends' start.
        X_KC, reason = rgbd_odometry(state.reference, frame, K, config, state.X_C0K.inverse() @ state.X_C0C)
        if X_KC is not None:
            X_C0C = state.X_C0K.multiply(X_KC)
            if _new_keyframe(X_KC, config):
                new_state = OdometryState(X_C0C, frame, index + 1, state.num_failures, X_C0C)
            else:
                new_state = OdometryState(X_C0C, state.reference, index + 1, state.num_failures, state.X_C0K)
            return new_state, OdometryStatus(True, "", X_C0C, index, state.num_failures)
    elif state.reference is None:
        reason = f"no first frame yet: {reason}"
    failures = state.num_failures + 1
    new_state = OdometryState(state.X_C0C, state.reference, index + 1, failures, state.X_C0K)
    return new_state, OdometryStatus(False, reason, state.X_C0C, index, failures)


class RgbdOdometryAccumulator:
    """Accumulates X_C0C over successive RGB-D frames with a fixed intrinsic matrix K and an
    optional static validity mask (False on pixels that move with the camera)."""

    def __init__(self, K: np.ndarray, config: VisualOdometryConfig = VisualOdometryConfig(),
                 static_mask: np.ndarray | None = None):
        self.K = np.asarray(K, dtype=float)
        self.config = config
        self.static_mask = static_mask
        self.state = initial_odometry_state()

    def add_frame(self, color: np.ndarray, depth: np.ndarray,
                  mask: np.ndarray | None = None) -> OdometryStatus:
        """Tracks one frame; `mask` (bool, False = ignore) is combined with the static mask."""
        valid = self.static_mask
        if mask is not None:
            valid = np.asarray(mask, dtype=bool) if valid is None else (valid & mask)
        self.state, status = odometry_step(self.state, color, depth, self.K, self.config, valid)
        return status

    @property
    def X_C0C(self) -> RigidTransform:
        return self.state.X_C0C

    @property
    def num_failures(self) -> int:
        return self.state.num_failures
