"""Scenario sections of the vision-based positioning task: the motion-based calibration phase,
perception, the consistency checks, the GMA filter, the task sequencer and the campaign's case
variation."""

import dataclasses

from hdlr.calibration.config import CalibrationConfig
from hdlr.calibration.path import CalibrationSequencerConfig
from hdlr.perception.estimator import EstimatorConfig
from hdlr.perception.odometry import VisualOdometryConfig
from hdlr.perception.tool_mask import ToolMaskConfig


@dataclasses.dataclass
class CalibrationSection(CalibrationConfig):
    """The calibration phase: the path and its matching (`CalibrationConfig`, what
    `hdlr.calibration.calibrate` reads), how the path is executed, and the visual odometry
    that tracks the camera along it."""

    # When the path starts (in `hdlr calibrate`), its rests and the streamed references; the
    # loop's TaskSequencer executes the path with the same settings.
    execution: CalibrationSequencerConfig = dataclasses.field(
        default_factory=CalibrationSequencerConfig)
    # RGB-D odometry on the 640x480 stream.
    odometry: VisualOdometryConfig = dataclasses.field(default_factory=VisualOdometryConfig)
    # Odometry rate [Hz] (the paper: 30 FPS at 640x480); the calibrator records at it too.
    odometry_rate_hz: float = 30.0
    # The static mask of the tool in the odometry image.
    tool_mask: ToolMaskConfig = dataclasses.field(default_factory=ToolMaskConfig)
    # The calibrator refuses to publish when more than this fraction of VO frames failed.
    max_vo_failure_fraction: float = 0.2


@dataclasses.dataclass
class OracleNoiseConfig:
    """Noise of the oracle estimator (ground truth + noise), in the camera frame."""

    # Position noise std across the optical axis and along it (m); RGB-only estimates are worst
    # in depth (the paper's Table 3: ~1.5 mm lateral, ~6 mm depth after averaging).
    lateral_std: float = 0.0015
    depth_std: float = 0.005
    # Rotation noise std about each camera axis (deg).
    angle_std_deg: float = 0.4
    # Probability that an object in view is not detected in one image.
    dropout_probability: float = 0.02
    # Seed offset of the oracle's noise (combined with the scenario seed).
    seed: int = 7


@dataclasses.dataclass
class PerceptionConfig:
    # Period of detection + pose estimation (s): a look every period.
    period_s: float = 0.3
    # Time from the image to the published estimate (s); the paper's mean inference time.
    latency_s: float = 0.306
    # "network" (the shipped trained networks; missing or corrupt weights are an error naming
    # the file and its training command), "oracle" (ground truth + noise, labelled in every
    # output) or "auto" (the networks when their weights load, else the oracle).
    estimator: str = "network"
    # Settings of the network estimator's look (hdlr/perception/estimator.py): thresholds, crop,
    # edge refinement and, on by default in the loop, refinement with the depth image.
    network: EstimatorConfig = dataclasses.field(
        default_factory=lambda: EstimatorConfig(depth_refine=True))
    # Estimates scored below this are published as "no estimate". The networks' score is the
    # detection confidence times the pose's verification (the fraction of the model contour found
    # on image edges, or the PnP inlier ratio when the edge refinement did not apply): the peg, a
    # thin object on a busy background, detects at 0.07-0.35, so correct peg estimates score
    # 0.05-0.3. The consistency checks and the GMA filter are what reject outliers.
    min_score: float = 0.02
    # The peg rides on the wrist at a known nominal mount (its offset is a few mm and degrees): the
    # networks' edge refinement also starts from that pose, and the start whose contour the image's
    # edges support better wins (estimates then say "+prior"). The pose network's PnP alone loses
    # the peg against some cluttered backgrounds; no estimate is made without image support.
    peg_prior: bool = True
    # Camera trajectory for the motion-based calibration: "visual" (VisualOdometry on the
    # 640x480 stream, the paper's method) or "oracle" (the true camera pose plus noise, for
    # fast control tests; labelled as such in every output).
    odometry: str = "visual"
    oracle: OracleNoiseConfig = dataclasses.field(default_factory=OracleNoiseConfig)


@dataclasses.dataclass
class ConsistencyConfig:
    """Physical plausibility checks on each estimate before it may reach the controller."""

    # The slab stands upright: its 'up' axis (-y of O2) within this angle of base +z (deg).
    upright_max_angle_deg: float = 20.0
    # The slab faces the camera: its normal (+z of O2) within this angle of the optical axis (deg).
    facing_max_angle_deg: float = 60.0
    # Slab distance from the camera (m).
    slab_distance_range: list[float] = dataclasses.field(default_factory=lambda: [0.3, 3.0])
    # Largest change between consecutive accepted estimates of one object (m, deg).
    max_jump: float = 0.10
    max_jump_angle_deg: float = 15.0
    # ... checked only against an accepted look at most this old (s): a stale or outlying last
    # estimate would otherwise reject every later one (measured: a campaign case locked out).
    jump_max_age_s: float = 1.0
    # The peg rides on the wrist: its estimate must lie this close to the nominal mount (m, deg).
    peg_mount_tolerance: float = 0.03
    peg_mount_tolerance_deg: float = 8.0
    # Distance between the two objects (m).
    object_distance_range: list[float] = dataclasses.field(default_factory=lambda: [0.0, 2.5])


@dataclasses.dataclass
class GmaConfig:
    # Weight of the newest estimate in the geometric moving average (1 = no filtering).
    weight: float = 0.25
    # A filter that saw no accepted estimate for this long restarts from the next one (s).
    reset_after_s: float = 3.0


@dataclasses.dataclass
class SequencerConfig:
    """The look-then-move task sequencer."""

    # Hole k of the slab (index into hole_frames()); the largest (8 mm radial clearance).
    hole_index: int = 3
    # Depth offset z_o of eq:psm4: the tip stops this far in front of the hole (m).
    depth_offset: float = 0.010
    # Update period of the sequencer (s).
    period_s: float = 0.05
    # Time waited after a move has arrived before looking (s): the boom settles.
    settle_time_s: float = 1.0
    # Accepted estimates that must enter the filter after settling before a look is taken.
    samples_per_look: int = 15
    # A look during which one object has had no accepted estimate for this long aborts the task (s).
    look_timeout_s: float = 6.0
    # A look still short of its samples after this long aborts too (s): vision is not lost, but too
    # many estimates are rejected for the filter to fill (measured: 1 case in 10 needed over 6 s).
    look_max_s: float = 30.0
    # Orientation: converged under this peg-axis error (deg); at most this many commands; after
    # the last one the task goes on only under the acceptance angle (deg).
    orientation_tolerance_deg: float = 0.25
    max_orientation_commands: int = 4
    orientation_accept_deg: float = 1.5
    # Position: converged when the lateral and depth errors are under these (m).
    lateral_tolerance: float = 0.0012
    depth_tolerance: float = 0.006
    max_position_commands: int = 8
    # Largest motion one vision command may ask for; larger ones abort as unsafe (m, deg).
    max_command_translation: float = 1.2
    max_command_rotation_deg: float = 25.0
    # Time for the calibrator to publish its result after the path (s).
    calibration_timeout_s: float = 10.0
    # Held after convergence, for the last-5-s metrics (s).
    final_hold_s: float = 6.0
    # The whole task aborts when not finished by then (s of simulated time).
    task_timeout_s: float = 240.0


@dataclasses.dataclass
class CaseConfig:
    """How `hdlr campaign` varies the cases: the slab within the application's constraints and
    the initial TCP pose."""

    # Slab front-face centre ranges in W (m): x, y, z as [low, high].
    slab_x_range: list[float] = dataclasses.field(default_factory=lambda: [5.35, 5.75])
    slab_y_range: list[float] = dataclasses.field(default_factory=lambda: [-0.25, 0.25])
    slab_z_range: list[float] = dataclasses.field(default_factory=lambda: [1.15, 1.45])
    # Slab turned about world z (it stays upright), degrees from facing the crane.
    slab_yaw_range_deg: list[float] = dataclasses.field(default_factory=lambda: [-8.0, 8.0])
    # Initial joint angles: the default's plus a uniform draw within +- these (deg).
    joint_perturbation_deg: list[float] = dataclasses.field(
        default_factory=lambda: [2.0, 2.0, 2.0, 3.0, 3.0, 3.0])
    # The initial view must show the slab centre this far inside the image border (px).
    view_margin_px: float = 120.0
    # A case succeeds when the true tip ends inside hole k's radial clearance and within this
    # depth error (m), no unsafe command was sent and the task did not abort.
    max_depth_error: float = 0.015
