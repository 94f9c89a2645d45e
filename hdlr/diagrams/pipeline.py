"""The full vision-based positioning diagram: crane, camera, perception, sequencer.

    RgbdSensor ─► PoseEstimator ─► ConsistencyChecker ─► GmaFilter ─► TaskSequencer ─► X_BT_ref
                  (injected)        (X_BT_measured)                    ▲    │            │
                                                                       │    ▼ recording  ▼
                                                       calibrator ─────┘  calibrator  QuinticTrajectory

`make_pipeline(scenario, estimator=..., add_calibrator=...)` builds it from the scenario alone. Stages are
injected: any estimator with the `OracleEstimator`/`NetworkEstimator` interface, and any
calibrator given as ``add_calibrator(builder, vision, sequencer, scenario) -> output port`` that
records while ``calibration_recording`` is high and then publishes a CalibrationResult (or None
until it has one).
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from hdlr.diagrams.crane_station import FLANGE_BODY
from hdlr.diagrams.faults import FaultSystems, add_faults
from hdlr.diagrams.scene import nominal_peg_mount
from hdlr.diagrams.vision_station import VisionStation, add_vision_station
from hdlr.models.objects import PEG_OBJ_ID, SLAB_OBJ_ID, hole_frames
from hdlr.scenario import Scenario
from hdlr.systems.consistency_checker import ConsistencyChecker
from hdlr.systems.gma_filter import GmaFilter
from hdlr.systems.oracle_odometry_calibrator import OracleOdometryCalibrator
from hdlr.systems.pose_estimator import NetworkEstimator, OracleEstimator, OracleTruth, PoseEstimator
from hdlr.systems.pose_tracker import PoseTracker
from hdlr.systems.task_sequencer import TaskSequencer
from hdlr.systems.visual_servo import VisualServo


@dataclasses.dataclass
class Pipeline:
    """The named systems of the pipeline, for wiring, logging and evaluation."""

    vision: VisionStation
    estimator: object
    pose_estimator: PoseEstimator
    checker: ConsistencyChecker
    gma: GmaFilter
    sequencer: TaskSequencer
    calibrator: LeafSystem
    calibration_output: object
    X_O2Hk: RigidTransform
    X_CO1_nominal: RigidTransform
    scenario: Scenario
    faults: FaultSystems | None = None  # the injected faults (hdlr.diagrams.faults)
    tracker: PoseTracker | None = None  # sequencer.mode servo: the PoseTracker the servo reads


def make_estimator(scenario: Scenario, vision: VisionStation):
    """The estimator ``perception.estimator`` asks for: "network", "oracle" or "auto" (network if present)."""
    perception = scenario.perception
    choice = perception.estimator
    K = vision.pose_stream.K  # the calibrated intrinsics of the images it gets
    if choice not in ("auto", "network", "oracle"):
        raise ValueError(f"perception.estimator must be auto, network or oracle, got {choice!r}")
    if choice in ("auto", "network"):
        if NetworkEstimator.available():
            config, priors = network_config(scenario, vision.X_FC.inverse() @ nominal_peg_mount(scenario.scene.objects))
            try:
                return NetworkEstimator.load_default(K, config, priors)
            except Exception as error:  # missing/corrupt weights (WeightsError), no torch, …
                if choice == "network":
                    raise ValueError(f"network estimator unavailable: {error}") from None
        elif choice == "network":
            raise ValueError("network estimator unavailable: hdlr.perception.estimator is not "
                             "in this checkout")
    station = vision.control.station
    flange = station.plant.GetBodyByName(FLANGE_BODY, station.model)
    truth = OracleTruth(int(flange.index()), vision.X_FC_true, {
        PEG_OBJ_ID: int(vision.scene.peg_body.index()),
        SLAB_OBJ_ID: int(vision.scene.slab_body.index())})
    return OracleEstimator(perception.oracle, truth, K, scenario.camera.width,
                           scenario.camera.height, seed=scenario.random_seed)


def look_latency_sampler(scenario: Scenario, model):
    """Look k's perception latency: the sensor model's draw (SensorModel.perception_latency_s) moved to
    the loop's mean `perception.latency_s`, which also places the estimator's publication slots
    (None when the model's latency std is 0: the constant latency)."""
    timing = model.config.timing
    if timing.latency_std_s <= 0:
        return None
    shift = scenario.perception.latency_s - timing.latency_mean_s

    def latency(k: int) -> float:
        draw = model.perception_latency_s(np.random.default_rng([scenario.random_seed, 3, k]))
        return float(max(draw + shift, 0.0))

    return latency


def add_oracle_odometry_calibrator(builder, vision: VisionStation, sequencer: TaskSequencer,
                                   scenario: Scenario):
    """The `add_calibrator` hook for ``perception.odometry: oracle``."""
    calibrator = builder.AddNamedSystem("oracle_odometry_calibrator", OracleOdometryCalibrator(
        scenario.calibration, seed=scenario.random_seed, X_TC_true=vision.X_TC_true))
    builder.Connect(vision.control.forward_kinematics.X_BT_output,
                    calibrator.X_BT_measured_input)
    builder.Connect(vision.control.station.tcp_probe.X_AF_output, calibrator.X_BC_true_input)
    builder.Connect(sequencer.calibration_recording_output, calibrator.recording_input)
    return calibrator, calibrator.calibration_output


def default_calibrator(scenario: Scenario):
    """The `add_calibrator` hook that ``perception.odometry`` asks for."""
    choice = scenario.perception.odometry
    if choice == "oracle":
        return add_oracle_odometry_calibrator
    if choice == "visual":
        from hdlr.diagrams.calibration_diagram import add_pipeline_calibrator

        return add_pipeline_calibrator
    raise ValueError(f"perception.odometry must be visual or oracle, got {choice!r}")


def peg_track_gate(consistency):
    """(mm, deg) the held peg's filtered pose gates the estimator's refined peg poses by: the peg's
    pose in C is constant, so a pose its track check would reject never wins over one it would pass
    (None with the track check off)."""
    if not consistency.peg_track_tolerance > 0:
        return None
    return 1000.0 * consistency.peg_track_tolerance, consistency.peg_track_tolerance_deg


def network_config(scenario: Scenario, X_CO1_nominal: RigidTransform):
    """(EstimatorConfig, fixed priors {obj_id: X_CO}) of the network estimator: with
    `perception.peg_prior`, the peg's nominal mount as its prior, the prior's gate as far off as the
    camera mount allows (peg_check_for_mount)."""
    config, priors = copy.deepcopy(scenario.perception.network), {}
    if scenario.perception.peg_prior:
        priors[PEG_OBJ_ID] = X_CO1_nominal
        widened, plain = peg_check_for_mount(scenario, X_CO1_nominal), scenario.consistency
        config.prior_gate_mm += 1000.0 * (widened.peg_mount_tolerance - plain.peg_mount_tolerance)
        config.prior_gate_deg += widened.peg_mount_tolerance_deg - plain.peg_mount_tolerance_deg
    return config, priors


def peg_check_for_mount(scenario: Scenario, X_CO1_nominal: RigidTransform):
    """The consistency settings with the peg-mount check widened by the camera mount's tolerance
    (`sensing.camera_mount`, a spec, not the seeded error): seen from a camera mounted up to a° and
    d m off, the peg at distance r sits up to d + r·a further from its nominal pose, a° turned, and
    its distance from the camera differs by up to d."""
    mount = scenario.sensing.camera_mount
    r = float(np.linalg.norm(X_CO1_nominal.translation()))
    config = copy.deepcopy(scenario.consistency)
    config.peg_mount_tolerance += mount.max_translation_m + r * np.radians(mount.max_angle_deg)
    config.peg_mount_range_tolerance += mount.max_translation_m
    config.peg_mount_tolerance_deg += mount.max_angle_deg
    return config


def add_pipeline(builder: DiagramBuilder, scenario: Scenario, meshcat=None, estimator=None,
                 add_calibrator=None) -> Pipeline:
    """Adds the vision station and every stage of the pipeline to `builder`."""
    if add_calibrator is None:
        add_calibrator = default_calibrator(scenario)
    vision = add_vision_station(builder, scenario, meshcat, pose_camera=True,
                                odometry_camera=add_calibrator is not add_oracle_odometry_calibrator)
    control = vision.control
    plant = control.station.plant
    estimator = estimator if estimator is not None else make_estimator(scenario, vision)
    ids = (PEG_OBJ_ID, SLAB_OBJ_ID)
    perception = scenario.perception
    timing = vision.pose_stream.model
    pose_estimator = builder.AddNamedSystem("pose_estimator", PoseEstimator(
        estimator, ids, perception.period_s, perception.latency_s, perception.min_score,
        latency_sampler=look_latency_sampler(scenario, timing), clock_offset_s=timing.case.clock_offset_s,
        predicted_ids=(SLAB_OBJ_ID,) if perception.target_prior else (),
        held_ids=(PEG_OBJ_ID,) if perception.peg_prior and perception.network.prior_only else (),
        held_gate=peg_track_gate(scenario.consistency)))
    builder.Connect(vision.pose_stream.color_output, pose_estimator.color_image_input)
    builder.Connect(vision.pose_stream.depth_output, pose_estimator.depth_image_input)
    if pose_estimator.body_poses_input is not None:
        builder.Connect(plant.get_body_poses_output_port(), pose_estimator.body_poses_input)

    # The checker and the filter update once per published estimate: one and two plant steps
    # after the estimator publishes (simultaneous updates would see the previous estimates).
    published = pose_estimator.publication_offset_s
    step = scenario.crane.time_step
    X_CO1_nominal = vision.X_FC.inverse() @ nominal_peg_mount(scenario.scene.objects)
    checker = builder.AddNamedSystem("consistency_checker", ConsistencyChecker(
        peg_check_for_mount(scenario, X_CO1_nominal), X_CO1_nominal, PEG_OBJ_ID, SLAB_OBJ_ID, perception.period_s,
        published + step))
    builder.Connect(pose_estimator.estimates_output, checker.estimates_input)
    builder.Connect(control.forward_kinematics.X_BT_output, checker.X_BT_measured_input)

    gma = builder.AddNamedSystem("gma_filter", GmaFilter(
        ids, scenario.gma, perception.period_s, published + 2 * step))
    builder.Connect(checker.estimates_output, gma.estimates_input)
    if pose_estimator.filtered_estimates_input is not None:
        builder.Connect(gma.estimates_output, pose_estimator.filtered_estimates_input)
        builder.Connect(control.forward_kinematics.X_BT_output, pose_estimator.X_BT_measured_input)

    holes = hole_frames()
    k = scenario.sequencer.hole_index
    if not 0 <= k < len(holes):
        raise ValueError(f"sequencer.hole_index {k} out of range: the slab has {len(holes)} holes")
    mode = scenario.sequencer.mode
    if mode not in ("look_then_move", "servo"):
        raise ValueError(f"sequencer.mode must be look_then_move or servo, got {mode!r}")
    Sequencer = VisualServo if mode == "servo" else TaskSequencer
    sequencer = builder.AddNamedSystem("task_sequencer", Sequencer(
        scenario.sequencer, holes[k], PEG_OBJ_ID, SLAB_OBJ_ID, scenario.calibration.path,
        scenario.calibration.execution))
    tracker = None
    if mode == "servo":
        # The servo reads the tracker every frame; the tracker is (re-)initialised from the
        # consistency-checked network estimates.
        tracker = builder.AddNamedSystem("pose_tracker", PoseTracker(
            vision.pose_stream.K, ids, perception.tracker, scenario.sequencer.servo.period_s,
            perception.tracker_reinit_period_s))
        builder.Connect(vision.pose_stream.color_output, tracker.color_image_input)
        builder.Connect(checker.estimates_output, tracker.initial_estimates_input)
        builder.Connect(tracker.estimates_output, sequencer.estimates_input)
        builder.Connect(sequencer.tracking_output, tracker.enabled_input)
        builder.Connect(gma.estimates_output, sequencer.network_estimates_input)  # confirms convergence
    else:
        builder.Connect(gma.estimates_output, sequencer.estimates_input)
    builder.Connect(control.forward_kinematics.X_BT_output, sequencer.X_BT_measured_input)
    builder.Connect(control.trajectory.goal_status_output, sequencer.goal_status_input)
    builder.Connect(sequencer.X_BT_ref_output, control.trajectory.X_BT_ref_input)

    calibrator, calibration = add_calibrator(builder, vision, sequencer, scenario)
    builder.Connect(calibration, sequencer.calibration_input)
    pipeline = Pipeline(vision, estimator, pose_estimator, checker, gma, sequencer, calibrator,
                        calibration, holes[k], X_CO1_nominal, scenario, tracker=tracker)
    pipeline.faults = add_faults(builder, scenario, pipeline)
    return pipeline


def make_pipeline(scenario: Scenario, meshcat=None, estimator=None, add_calibrator=None
                  ) -> tuple[Diagram, Pipeline]:
    """The full closed loop as one Diagram and its named systems."""
    builder = DiagramBuilder()
    pipeline = add_pipeline(builder, scenario, meshcat, estimator, add_calibrator)
    diagram = builder.Build()
    diagram.set_name("vision_based_positioning")
    return diagram, pipeline
