"""What the synthetic BOP dataset renders, how widely it randomises it and which camera sensor model
its images go through (`hdlr dataset`).

The generator (hdlr.experiments.dataset) reads this config; the pose sampling and textures
(hdlr.perception.pose_sampling, .textures) draw from it, and hdlr.perception.dataset_noise passes
each image through the sensor model it names.
"""

from dataclasses import dataclass, field

from hdlr.models.objects import SlabGeometry
from hdlr.perception.appearance import TRAIN, UnseenAppearanceConfig, check_family, check_renderer
from hdlr.perception.sensor_model import SENSOR_PRESETS, SensorModelConfig, sensor_preset


@dataclass
class DatasetConfig:
    """What to render and how widely to randomise it (metres and degrees)."""

    # Number of images and the seed that fixes all of them.
    images: int = 1000
    seed: int = 0
    # Image size; 1280x720 and 640x480 use the AE470-like streams of hdlr.scenario.vision.
    width: int = 1280
    height: int = 720
    # Images per chunk (one BOP scene folder, one task for a worker).
    images_per_chunk: int = 50
    # Lights, textures, materials and distractors are re-drawn every this many images.
    images_per_setting: int = 20
    # BOP depth scale: depth_mm = png_value * depth_scale (0.1 -> up to 6.5 m).
    depth_scale: float = 0.1
    # Camera-to-slab distance (front-face centre), the paper's setup: 0.6-1.5 m.
    slab_distance_min: float = 0.6
    slab_distance_max: float = 1.5
    # Slab yaw about the vertical and tilt about its horizontal axes (upright, roughly facing).
    slab_yaw_max_deg: float = 30.0
    slab_tilt_max_deg: float = 5.0
    # Slab centre height above the floor.
    slab_height_min: float = 0.9
    slab_height_max: float = 1.7
    # Direction from the camera to the slab: azimuth about the slab normal, and elevation
    # (positive: camera above the slab, looking down).
    view_azimuth_max_deg: float = 30.0
    view_elevation_min_deg: float = -10.0
    view_elevation_max_deg: float = 30.0
    # The optical axis aims at the slab centre plus a random offset of up to this (m).
    aim_offset_max: float = 0.25
    # Camera roll about its optical axis.
    camera_roll_max_deg: float = 8.0
    # Largest angle between the optical axis and the slab normal (consistency with the checks).
    view_angle_max_deg: float = 50.0
    # Camera mount on the wrist flange F: X_FC (must match the crane model's tcp frame).
    p_FC: list[float] = field(default_factory=lambda: [0.30, 0.0, 0.15])
    # Camera pitch down about the flange y axis.
    camera_pitch_down_deg: float = 12.0
    # Nominal peg mount X_FO1 (as ObjectsConfig) and the dataset's wider mount range:
    p_FO1: list[float] = field(default_factory=lambda: [0.75, 0.0, 0.0])
    # uniform per-axis position offset in O1 ...
    mount_position_range: float = 0.02
    # ... and uniform tilt of the peg axis (degrees); the spin about the axis is free.
    mount_angle_range_deg: float = 5.0
    # Render the stand-in of the tool holder (box from the flange to the peg's back face).
    tool_holder: bool = True
    # Lights per setting (plus a dim headlight), and their intensity range; each light
    # costs render time (about +15 ms per light at 640x480 on CPU).
    light_count_min: int = 1
    light_count_max: int = 3
    light_intensity_min: float = 0.3
    light_intensity_max: float = 1.2
    # Distractor objects per setting (boxes, spheres, cylinders): 0..distractors_max.
    distractors_max: int = 3
    # Probability that an object gets a brushed-metal texture rather than a plain colour.
    metal_texture_probability: float = 0.7
    # The camera sensor model every image goes through (hdlr.perception.sensor_model, values and sources in
    # docs/sensing.md): "ideal" (the renders as they are), "realistic" (the AE470 / D455-class camera, the
    # default, as in the closed loop) or "harsh". Each image draws its own case (exposure, white balance,
    # depth bias, calibrated intrinsics) from its seed; docs/dataset.md says what that does to the labels.
    sensing: str = "realistic"
    # A whole sensor model instead of the preset's (None: sensor_preset(sensing)); `sensing` then only
    # names it in the dataset's metadata.
    sensor_model: SensorModelConfig | None = None
    # The cam_K the annotations give each image: "calibrated" (its case's K_calibrated, the K a consumer
    # has; the true poses then miss the pixels by the calibration residual, as the closed loop's estimates
    # do) or "true" (the camera's true K; the poses fit the pixels to the lens's distortion residual).
    label_intrinsics: str = "calibrated"
    # Pose samples tried per image before the constraints are declared impossible.
    max_pose_tries: int = 200
    # Approach views, as the crane sees them while aligning positions: this fraction of the
    # images puts the slab right behind the peg, its normal along the peg axis (within
    # approach_tilt_max_deg), the peg tip approach_standoff_min..max in front of a random
    # hole, offset sideways by up to approach_lateral_max (m) and rolled by up to
    # camera_roll_max_deg. The rest are free views of the slab at slab_distance_min..max.
    approach_probability: float = 0.35
    approach_standoff_min: float = 0.005
    approach_standoff_max: float = 0.25
    approach_lateral_max: float = 0.04
    approach_tilt_max_deg: float = 6.0
    # Appearance family (hdlr.perception.appearance, docs/appearance.md): "train" (the training
    # family, the default) or "unseen" (evaluation splits only; `hdlr train` refuses them), and the
    # unseen family's ranges.
    appearance: str = TRAIN
    unseen: UnseenAppearanceConfig = field(default_factory=UnseenAppearanceConfig)
    # Drake render engine: "vtk" (RenderEngineVtk, the default) or "gl" (RenderEngineGl; hdlr starts
    # a virtual X display where none is set). The camera is the same; only the renderer differs.
    renderer: str = "vtk"

    def validate(self):
        def need(condition, message):
            if not condition:
                raise ValueError(message)

        need(isinstance(self.images, int) and self.images > 0, f"images must be a positive integer, got {self.images}")
        need(self.width >= 16 and self.height >= 16, f"image size {self.width}x{self.height} is too small")
        need(self.images_per_chunk > 0 and self.images_per_setting > 0,
             "images_per_chunk and images_per_setting must be > 0")
        need(0 < self.depth_scale, "depth_scale must be > 0")
        need(0 < self.slab_distance_min <= self.slab_distance_max, "need 0 < slab_distance_min <= slab_distance_max")
        need(self.slab_distance_min > self.p_FO1[0] - self.p_FC[0],
             "slab_distance_min must exceed the peg tip's distance from the camera (the peg would pierce the slab)")
        need(0 <= self.slab_yaw_max_deg < 90 and 0 <= self.slab_tilt_max_deg < 45,
             "slab yaw must be in [0, 90), tilt in [0, 45)")
        need(self.slab_height_min <= self.slab_height_max and self.slab_height_min > SlabGeometry().height / 2,
             "slab heights must be ordered and keep the slab above the floor")
        need(-89 < self.view_elevation_min_deg <= self.view_elevation_max_deg < 89,
             "view elevations must be ordered in (-89, 89)")
        need(0 < self.view_angle_max_deg <= 89, "view_angle_max_deg must be in (0, 89]")
        need(1 <= self.light_count_min <= self.light_count_max, "need 1 <= light_count_min <= light_count_max")
        need(0 <= self.light_intensity_min <= self.light_intensity_max, "light intensities must be ordered and >= 0")
        need(self.distractors_max >= 0, "distractors_max must be >= 0")
        need(self.sensor_model is not None or self.sensing in SENSOR_PRESETS,
             f"sensing {self.sensing!r} unknown: choose one of {', '.join(SENSOR_PRESETS)} (or give sensor_model)")
        self.sensor_model_config().validate()
        need(self.label_intrinsics in ("calibrated", "true"),
             f"label_intrinsics must be 'calibrated' or 'true', got {self.label_intrinsics!r}")
        need(self.max_pose_tries > 0, "max_pose_tries must be > 0")
        need(len(self.p_FC) == 3 and len(self.p_FO1) == 3, "p_FC and p_FO1 need 3 values")
        need(0.0 <= self.approach_probability <= 1.0, "approach_probability must be in [0, 1]")
        need(0.0 < self.approach_standoff_min <= self.approach_standoff_max,
             "need 0 < approach_standoff_min <= approach_standoff_max (the peg may not pierce the slab)")
        need(self.approach_lateral_max >= 0 and 0 <= self.approach_tilt_max_deg < 30,
             "approach_lateral_max must be >= 0 and approach_tilt_max_deg in [0, 30)")
        check_family(self.appearance)
        check_renderer(self.renderer)
        self.unseen.validate()

    def sensor_model_config(self) -> SensorModelConfig:
        """The sensor model the images go through: `sensor_model`, or else the `sensing` preset."""
        return self.sensor_model if self.sensor_model is not None else sensor_preset(self.sensing)

    def chunk_sizes(self) -> list[int]:
        """Images in each chunk: images_per_chunk each, the rest in the last one."""
        full, rest = divmod(self.images, self.images_per_chunk)
        return [self.images_per_chunk] * full + ([rest] if rest else [])
