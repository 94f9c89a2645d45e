"""Scenario sections of the vision-based positioning task: the motion-based calibration phase,
perception and the campaign's case variation. (The consistency checks, the GMA filter and the
task sequencer read configs that live next to them: hdlr.consistency, hdlr.gma, hdlr.sequencing.)"""

import dataclasses

from hdlr.calibration.config import CalibrationConfig
from hdlr.calibration.path import CalibrationSequencerConfig
from hdlr.perception.estimator_config import EstimatorConfig
from hdlr.perception.odometry import VisualOdometryConfig
from hdlr.perception.pose_tracker import PoseTrackerConfig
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
    # In the loop, also: the slab's hole-grid aliases are resolved on the edges and a pose the edge
    # refinement cannot confirm is no slab estimate (measured on development looks under realistic
    # sensing: docs/sensing.md, "What realistic sensing broke"); and the slab is detected from a
    # score of 0.03 with up to 12 peaks tried (a far, half-hidden slab of a fresh test campaign peaked
    # at ~0.03 and its first looks found nothing: EstimatorConfig.object_thresholds).
    network: EstimatorConfig = dataclasses.field(
        default_factory=lambda: EstimatorConfig(depth_refine=True, resolve_aliases=True, require_verified=["slab"],
                                        prior_only=True, object_thresholds={"slab": 0.03},
                                        detection_candidates=12))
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
    # The slab stands still: each look starts the edge refinement also from its last filtered pose
    # carried to the new image by the rigid kinematics (the camera's motion since). Under realistic
    # sensing a clutter box outscored the slab after the first move; the prediction keeps the slab.
    target_prior: bool = True
    # Camera trajectory for the motion-based calibration: "visual" (VisualOdometry on the
    # 640x480 stream, the paper's method) or "oracle" (the true camera pose plus noise, for
    # fast control tests; labelled as such in every output).
    odometry: str = "visual"
    oracle: OracleNoiseConfig = dataclasses.field(default_factory=OracleNoiseConfig)
    # The pose tracker of `sequencer.mode: servo` (hdlr/perception/pose_tracker.py, docs/tracking.md):
    # contour tracking of both objects every servo period on the 1280x720 stream, re-initialised
    # from the networks' consistency-checked estimates (a newer one is offered every
    # tracker_reinit_period_s while tracking, and taken when its contour support is higher).
    tracker: PoseTrackerConfig = dataclasses.field(default_factory=PoseTrackerConfig)
    tracker_reinit_period_s: float = 2.0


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
