"""The camera sensor model: what the real AE470-class RGB-D camera makes of a pinhole render.

One implementation for every consumer (closed loop, odometry stream, dataset generator):

    model = SensorModel(sensor_preset("realistic"), K, width, height, case_generator)
    rgb_u8, depth_m = model.apply(rgb, depth, generator=frame_generator, V_WC_C=V_WC_C)
    K_used, distortion_used = model.case.K_calibrated, model.case.distortion_calibrated

`case_generator` draws what stays fixed for one case (depth bias, exposure, white balance, the
calibration residual, the camera-encoder clock offset): `model.case`. `generator` draws each frame's
noise. The true camera renders through the lens distortion; consumers undistort with the calibrated
intrinsics (hdlr.perception.sensor_lens.undistort). Values and sources: docs/sensing.md.
"""

from dataclasses import dataclass, field

import numpy as np

from hdlr.perception.sensor_color import (
    ColorSensorConfig,
    draw_color_case,
    expose,
    luminance,
    motion_blur,
    to_encoded_u8,
    to_linear,
    vignetting_gain,
)
from hdlr.perception.sensor_depth import DepthSensorConfig, draw_depth_bias, incidence_cosine, measure_depth
from hdlr.perception.sensor_lens import LensConfig, calibrated_intrinsics, distort, distortion_maps, is_pinhole

SENSOR_PRESETS = ("ideal", "realistic", "harsh")


@dataclass
class TimingConfig:
    """When a frame's result arrives, whether it arrives, and whose clock stamps it."""

    # Perception latency per look in seconds: mean (the paper's measured 0.306 s) and std, drawn per look,
    # truncated at 3 std and at 0.
    latency_mean_s: float = 0.306
    latency_std_s: float = 0.0
    # Probability that a frame is dropped (never delivered), per frame.
    dropped_frame_probability: float = 0.0
    # Std of the camera clock minus the encoder clock in seconds, drawn once per case, truncated at 3 std
    # (a camera time-stamped by its host without hardware sync).
    clock_offset_std_s: float = 0.0

    def validate(self):
        if self.latency_mean_s < 0 or self.latency_std_s < 0 or self.clock_offset_std_s < 0:
            raise ValueError("timing: latency mean and stds must be >= 0")
        if not 0 <= self.dropped_frame_probability < 1:
            raise ValueError(f"timing: dropped_frame_probability must lie in [0, 1), "
                             f"got {self.dropped_frame_probability}")


@dataclass
class SensorModelConfig:
    """The whole camera: depth, colour, lens and timing. The defaults are the ideal camera."""

    depth: DepthSensorConfig = field(default_factory=DepthSensorConfig)
    color: ColorSensorConfig = field(default_factory=ColorSensorConfig)
    lens: LensConfig = field(default_factory=LensConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)

    def validate(self):
        self.depth.validate()
        self.color.validate()
        self.lens.validate()
        self.timing.validate()


def sensor_preset(name: str) -> SensorModelConfig:
    """"ideal" (output = input, constant latency), "realistic" (AE470 / D455-class numbers) or "harsh"."""
    if name == "ideal":
        return SensorModelConfig()
    if name == "realistic":
        return SensorModelConfig(
            depth=DepthSensorConfig(
                axial_std_constant=0.0012, axial_std_quadratic=0.0019, axial_std_reference_depth=0.4,
                axial_std_angle=0.0001, lateral_std_px=0.8, lateral_std_angle_px=0.035, edge_band_px=2,
                discontinuity_angle_deg=85.0, flying_pixel_probability=0.3, max_incidence_deg=75.0,
                dark_luminance_threshold=0.005, dropout_fraction=0.002, min_range=0.4, max_range=6.0,
                bias_scale_std=0.005, bias_offset_std=0.002, disparity_step_px=1 / 32, stereo_baseline=0.095,
                depth_unit=0.001),
            color=ColorSensorConfig(
                full_scale_electrons=6000.0, read_noise_electrons=3.0, exposure_log_std=0.1,
                white_balance_log_std=0.03, vignetting_corner_falloff=0.15, exposure_time_s=0.010),
            lens=LensConfig(
                k1=-0.0557, k2=0.0603, p1=-0.00098, p2=-0.00085, k3=-0.0161, focal_residual_std=0.002,
                principal_point_residual_std_px=1.0, distortion_residual_std=[0.001, 0.001, 0.0001, 0.0001, 0.0]),
            timing=TimingConfig(latency_mean_s=0.306, latency_std_s=0.03, dropped_frame_probability=0.01,
                                clock_offset_std_s=0.01))
    if name == "harsh":
        return SensorModelConfig(
            depth=DepthSensorConfig(
                axial_std_constant=0.0024, axial_std_quadratic=0.0038, axial_std_reference_depth=0.4,
                axial_std_angle=0.0002, lateral_std_px=1.6, lateral_std_angle_px=0.07, edge_band_px=3,
                discontinuity_angle_deg=85.0, flying_pixel_probability=0.7, max_incidence_deg=70.0,
                dark_luminance_threshold=0.02, dropout_fraction=0.01, min_range=0.52, max_range=6.0,
                bias_scale_std=0.01, bias_offset_std=0.005, disparity_step_px=1 / 32, stereo_baseline=0.095,
                depth_unit=0.001),
            color=ColorSensorConfig(
                full_scale_electrons=1500.0, read_noise_electrons=6.0, exposure_log_std=0.3,
                white_balance_log_std=0.08, vignetting_corner_falloff=0.35, exposure_time_s=0.033),
            lens=LensConfig(
                k1=-0.1114, k2=0.1206, p1=-0.00196, p2=-0.0017, k3=-0.0322, focal_residual_std=0.005,
                principal_point_residual_std_px=2.0, distortion_residual_std=[0.003, 0.003, 0.0003, 0.0003, 0.0]),
            timing=TimingConfig(latency_mean_s=0.306, latency_std_s=0.08, dropped_frame_probability=0.05,
                                clock_offset_std_s=0.03))
    raise ValueError(f"sensor preset {name!r} unknown: choose one of {', '.join(SENSOR_PRESETS)}")


@dataclass(frozen=True)
class SensorCase:
    """What one case draws once: the depth bias, the exposure and white balance, the calibration the
    consumers get, and the camera clock's offset from the encoders' (camera minus encoder, seconds)."""

    depth_bias_scale: float
    depth_bias_offset_m: float
    exposure_gain: float
    white_balance: tuple[float, float, float]
    K_calibrated: np.ndarray
    distortion_calibrated: np.ndarray
    clock_offset_s: float


def draw_sensor_case(config: SensorModelConfig, K: np.ndarray, generator: np.random.Generator) -> SensorCase:
    """The per-case draws, in a fixed order and number (15 normals) whatever the config is."""
    scale, offset = draw_depth_bias(config.depth, generator)
    exposure, white_balance = draw_color_case(config.color, generator)
    K_calibrated, distortion_calibrated = calibrated_intrinsics(K, config.lens, generator)
    clock_offset = float(config.timing.clock_offset_std_s * np.clip(generator.standard_normal(), -3.0, 3.0))
    return SensorCase(scale, offset, exposure, tuple(white_balance), K_calibrated, distortion_calibrated, clock_offset)


class SensorModel:
    """The sensor model of one camera stream (true intrinsics K, width x height) for one case.

    render_margin_px: the pinhole render handed to `apply` extends this many pixels past each side
    (size `render_size`, intrinsics `K_render`), so a lens that sees wider than the pinhole finds
    scene there; sensor_lens.render_margin_px gives the margin a lens needs. 0: the lens sees the
    render's border repeated (colour) and no depth there.
    """

    def __init__(self, config: SensorModelConfig, K, width: int, height: int, case_generator: np.random.Generator,
                 render_margin_px: int = 0):
        config.validate()
        self.config = config
        self.K = np.array(K, dtype=float)
        self.width, self.height = int(width), int(height)
        self.margin = int(render_margin_px)
        if self.margin < 0:
            raise ValueError(f"sensor model: render_margin_px must be >= 0, got {render_margin_px}")
        self.K_render = self.K.copy()
        self.K_render[:2, 2] += self.margin
        self.render_size = (self.width + 2 * self.margin, self.height + 2 * self.margin)
        self.distortion = config.lens.distortion()
        self.case = draw_sensor_case(config, self.K, case_generator)
        self._maps = None
        if not is_pinhole(self.distortion):
            map_u, map_v = distortion_maps(self.K, self.distortion, width, height)
            self._maps = (map_u + np.float32(self.margin), map_v + np.float32(self.margin))
        falloff = config.color.vignetting_corner_falloff
        self._illumination = vignetting_gain(self.width, self.height, self.K, falloff) if falloff > 0 else None

    def apply(self, rgb: np.ndarray, depth_m: np.ndarray, *, generator: np.random.Generator, V_WC_C=None):
        """(rgb_u8, depth_m): what the real camera gives for a pinhole render with the true intrinsics.

        rgb: uint8 H x W x 3 (or x 4, alpha kept) of `render_size` (width x height without a margin);
        depth_m: float H x W (or H x W x 1) of the same size, metres along the optical axis, 0 / inf / nan
        = no return. V_WC_C: the camera's spatial velocity in the world, expressed in C ([w; v], or a
        Drake SpatialVelocity), for motion blur; None = at rest.
        Returns the same channels as uint8 and depth as float32 height x width, 0 = invalid (never nan).
        """
        rgb = np.asarray(rgb)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] not in (3, 4):
            raise ValueError(f"sensor model: rgb must be uint8 HxWx3 or HxWx4, got {rgb.dtype} {rgb.shape}")
        depth = np.asarray(depth_m, dtype=np.float32)
        depth = depth[..., 0] if depth.ndim == 3 else depth
        size = (self.render_size[1], self.render_size[0])
        if rgb.shape[:2] != size or depth.shape != size:
            raise ValueError(f"sensor model: renders must be {size[0]}x{size[1]} (rows x columns, margin "
                             f"{self.margin}), got rgb {rgb.shape[:2]} and depth {depth.shape}")
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.float32(0)).astype(np.float32)
        depth_config, color_config = self.config.depth, self.config.color
        photometric = color_config.has_photometric_effects()
        needs_luminance = depth_config.dark_luminance_threshold > 0
        linear = to_linear(rgb[..., :3], color_config.gamma) if photometric or needs_luminance else None
        needs_incidence = (depth_config.max_incidence_deg < 90 or depth_config.axial_std_angle > 0
                           or depth_config.lateral_std_angle_px > 0)
        cosine = incidence_cosine(depth, self.K_render) if needs_incidence else np.ones_like(depth)
        if photometric and color_config.exposure_time_s > 0 and V_WC_C is not None:
            linear = motion_blur(linear, depth, self.K_render, V_WC_C, color_config.exposure_time_s)
        color = rgb
        if self._maps is None and self.margin > 0:
            crop = (slice(self.margin, self.margin + self.height), slice(self.margin, self.margin + self.width))
            depth, cosine, color = depth[crop], cosine[crop], rgb[crop]
            linear = None if linear is None else linear[crop]
        elif self._maps is not None:
            depth, cosine = distort(depth, self._maps, nearest=True), distort(cosine, self._maps, nearest=True)
            if not photometric or rgb.shape[2] == 4:  # else only the linear image is needed
                color = distort(rgb, self._maps)
            linear = None if linear is None else distort(linear, self._maps)
        depth = measure_depth(depth, cosine, luminance(linear) if needs_luminance else None, self.K[0, 0],
                              depth_config, (self.case.depth_bias_scale, self.case.depth_bias_offset_m), generator)
        if photometric:
            exposed = expose(linear, self._illumination, self.case.exposure_gain, self.case.white_balance,
                             color_config, generator)
            encoded = to_encoded_u8(exposed, color_config.gamma)
            color = np.concatenate([encoded, color[..., 3:]], axis=-1) if rgb.shape[2] == 4 else encoded
        return (color.copy() if np.shares_memory(color, rgb) else color), depth

    def perception_latency_s(self, generator: np.random.Generator) -> float:
        """One look's latency in seconds (one normal drawn)."""
        timing = self.config.timing
        draw = np.clip(generator.standard_normal(), -3.0, 3.0)
        return float(max(timing.latency_mean_s + timing.latency_std_s * draw, 0.0))

    def frame_dropped(self, generator: np.random.Generator) -> bool:
        """Whether this frame never arrives (one uniform drawn)."""
        return bool(generator.random() < self.config.timing.dropped_frame_probability)
