"""The full vision-based positioning diagram: crane, camera, perception, sequencer.

    RgbdSensor ─► PoseEstimator ─► ConsistencyChecker ─► GmaFilter ─► TaskSequencer ─► X_BT_ref
                  (injected)        (X_BT_measured)                    ▲    │            │
                                                                       │    ▼ recording  ▼
                                                       calibrator ─────┘  calibrator  QuinticTrajectory

`make_pipeline(scenario, config, estimator=..., add_calibrator=...)` builds it. Stages are
injected: any estimator with the `OracleEstimator`/`NetworkEstimator` interface, and any
calibrator given as ``add_calibrator(builder, vision, sequencer, scenario) -> output port`` that
records while ``calibration_recording`` is high and then publishes a CalibrationResult (or None
until it has one).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from hdlr.calibration.config import CalibrationConfig
from hdlr.calibration.matching import calibrate
from hdlr.calibration.trajectory import DegenerateCalibrationError, PoseTrajectory
from hdlr.diagrams.crane_station import FLANGE_BODY
from hdlr.diagrams.pipeline_config import PipelineConfig
from hdlr.diagrams.scenario import Scenario, load_scenario
from hdlr.diagrams.scene import nominal_peg_mount
from hdlr.diagrams.vision_station import VisionStation, add_vision_station
from hdlr.models.objects import PEG_OBJ_ID, SLAB_OBJ_ID, hole_frames
from hdlr.systems.consistency_checker import ConsistencyChecker
from hdlr.systems.gma_filter import GmaFilter
from hdlr.systems.pose_estimator import (
    NetworkEstimator, OracleEstimator, OracleTruth, PoseEstimator)
from hdlr.systems.task_sequencer import TaskSequencer

# Top-level YAML keys that belong to PipelineConfig rather than (yet) to Scenario.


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
    config: PipelineConfig


def load_case(filename: str | Path | None = None, *, data: str | None = None
              ) -> tuple[Scenario, PipelineConfig]:
    """The scenario and the pipeline sections of it (perception, consistency, gma, sequencer,
    case), from one YAML file or string (default: hdlr/scenarios/default.yaml)."""
    scenario = load_scenario(filename, data=data)
    return scenario, pipeline_config(scenario)


def load_case_from_args(args) -> tuple[Scenario, PipelineConfig]:
    """`load_case` of ``--scenario`` with the ``--hole`` and ``--estimator`` overrides."""
    scenario, config = load_case(args.scenario)
    if args.hole is not None:
        config.sequencer.hole_index = args.hole
    if args.estimator is not None:
        config.perception.estimator = args.estimator
    if getattr(args, "odometry", None) is not None:
        config.perception.odometry = args.odometry
    return scenario, config


def pipeline_config(scenario: Scenario) -> PipelineConfig:
    return PipelineConfig(scenario.perception, scenario.consistency, scenario.gma,
                          scenario.sequencer, scenario.case)


def make_estimator(scenario: Scenario, config: PipelineConfig, vision: VisionStation):
    """The estimator the config asks for: "network", "oracle" or "auto" (network if present)."""
    choice = config.perception.estimator
    K = scenario.camera.K()
    if choice not in ("auto", "network", "oracle"):
        raise ValueError(f"perception.estimator must be auto, network or oracle, got {choice!r}")
    if choice in ("auto", "network"):
        if NetworkEstimator.available():
            priors = {}
            if config.perception.peg_prior:
                priors[PEG_OBJ_ID] = vision.X_FC.inverse() @ nominal_peg_mount(scenario.scene.objects)
            try:
                return NetworkEstimator.load_default(K, config.perception.depth_refine, priors)
            except Exception as error:  # missing/corrupt weights (WeightsError), no torch, …
                if choice == "network":
                    raise ValueError(f"network estimator unavailable: {error}") from None
        elif choice == "network":
            raise ValueError("network estimator unavailable: hdlr.perception.estimator is not "
                             "in this checkout")
    station = vision.control.station
    flange = station.plant.GetBodyByName(FLANGE_BODY, station.model)
    truth = OracleTruth(int(flange.index()), vision.X_FC, {
        PEG_OBJ_ID: int(vision.scene.peg_body.index()),
        SLAB_OBJ_ID: int(vision.scene.slab_body.index())})
    return OracleEstimator(config.perception.oracle, truth, K, scenario.camera.width,
                           scenario.camera.height, seed=scenario.random_seed)


class OracleOdometryCalibrator(LeafSystem):
    """ORACLE odometry + the real matching, for fast control tests (``perception.odometry:
    oracle``): the camera trajectory comes from the true camera pose plus noise instead of
    VisualOdometry, the matching is the real `hdlr.calibration.calibrate`. Its results are
    labelled method "oracle_odometry+<method>".

    .. pydrake_system::

        name: OracleOdometryCalibrator
        input_ports:
        - X_BT_measured
        - X_BC_true
        - recording
        output_ports:
        - calibration

    Records (X_BT_measured, X_C0C) at `rate_hz` while ``recording`` is high; when it drops,
    calibrates and latches the CalibrationResult (a failed one when the path was degenerate).
    """

    def __init__(self, config: CalibrationConfig, rate_hz: float = 30.0,
                 position_std: float = 0.0003, angle_std_deg: float = 0.02, seed: int = 0):
        super().__init__()
        self._config = config
        self._position_std, self._angle_std = position_std, math.radians(angle_std_deg)
        self._seed = seed
        self._rate = rate_hz
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform()))
        self.X_BC_true_input = self.DeclareAbstractInputPort("X_BC_true", Value(RigidTransform()))
        self.recording_input = self.DeclareVectorInputPort("recording", 1)
        # (recording?, X_BC0 true, ((t, X_BT, X_C0C), …), result or None)
        self._state = self.DeclareAbstractState(Value((False, None, (), None)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.calibration_output = self.DeclareAbstractOutputPort(
            "calibration", lambda: Value(object()),
            lambda context, out: out.set_value(
                context.get_abstract_state(int(self._state)).get_value()[3]),
            {self.abstract_state_ticket(self._state)})

    def _update(self, context, state):
        recording, X_BC0, samples, result = context.get_abstract_state(
            int(self._state)).get_value()
        on = self.recording_input.Eval(context)[0] > 0.5
        if on:
            X_BC = self.X_BC_true_input.Eval(context)
            X_BC0 = X_BC0 or X_BC
            k = len(samples)
            rng = np.random.default_rng([self._seed, 11, k])
            noise = RigidTransform(RollPitchYaw(rng.standard_normal(3) * self._angle_std),
                                   rng.standard_normal(3) * self._position_std)
            X_C0C = X_BC0.inverse() @ X_BC @ noise
            samples = samples + ((context.get_time(), self.X_BT_measured_input.Eval(context),
                                  X_C0C),)
            new = (True, X_BC0, samples, None)
        elif recording:
            new = (False, None, (), self.calibrate(samples))
        else:
            return
        state.get_mutable_abstract_state(int(self._state)).set_value(new)

    def calibrate(self, samples):
        times = [s[0] for s in samples]
        tcp = PoseTrajectory.from_poses(times, [s[1] for s in samples])
        vo = PoseTrajectory.from_poses(times, [s[2] for s in samples])
        try:
            result = calibrate(vo, tcp, self._config)
            return dataclasses.replace(result, method=f"oracle_odometry+{result.method}")
        except (DegenerateCalibrationError, ValueError) as error:
            from hdlr.calibration.result import CalibrationResult
            from pydrake.math import RotationMatrix

            nan = np.full(3, np.nan)
            return CalibrationResult("oracle_odometry", False, f"degenerate path: {error}",
                                     RigidTransform(), RotationMatrix(), RigidTransform(),
                                     RigidTransform(), nan, nan, 0.0)


def add_oracle_odometry_calibrator(builder, vision: VisionStation, sequencer: TaskSequencer,
                                   scenario: Scenario):
    """The `add_calibrator` hook for ``perception.odometry: oracle``."""
    calibrator = builder.AddNamedSystem("oracle_odometry_calibrator", OracleOdometryCalibrator(
        scenario.calibration, seed=scenario.random_seed))
    builder.Connect(vision.control.forward_kinematics.X_BT_output,
                    calibrator.X_BT_measured_input)
    builder.Connect(vision.control.station.tcp_probe.X_AF_output, calibrator.X_BC_true_input)
    builder.Connect(sequencer.calibration_recording_output, calibrator.recording_input)
    return calibrator, calibrator.calibration_output


def default_calibrator(config: PipelineConfig):
    """The `add_calibrator` hook that ``perception.odometry`` asks for."""
    choice = config.perception.odometry
    if choice == "oracle":
        return add_oracle_odometry_calibrator
    if choice == "visual":
        from hdlr.diagrams.calibration_diagram import add_pipeline_calibrator

        return add_pipeline_calibrator
    raise ValueError(f"perception.odometry must be visual or oracle, got {choice!r}")


def add_pipeline(builder: DiagramBuilder, scenario: Scenario, config: PipelineConfig,
                 meshcat=None, estimator=None, add_calibrator=None) -> Pipeline:
    """Adds the vision station and every stage of the pipeline to `builder`."""
    if add_calibrator is None:
        add_calibrator = default_calibrator(config)
    vision = add_vision_station(builder, scenario, meshcat, pose_camera=True,
                                odometry_camera=add_calibrator is not add_oracle_odometry_calibrator)
    control = vision.control
    plant = control.station.plant
    estimator = estimator if estimator is not None else make_estimator(scenario, config, vision)
    ids = (PEG_OBJ_ID, SLAB_OBJ_ID)
    perception = config.perception
    pose_estimator = builder.AddNamedSystem("pose_estimator", PoseEstimator(
        estimator, ids, perception.period_s, perception.latency_s, perception.min_score))
    builder.Connect(vision.camera.color_image_output_port(), pose_estimator.color_image_input)
    builder.Connect(vision.camera.depth_image_32F_output_port(), pose_estimator.depth_image_input)
    if pose_estimator.body_poses_input is not None:
        builder.Connect(plant.get_body_poses_output_port(), pose_estimator.body_poses_input)

    X_CO1_nominal = vision.X_FC.inverse() @ nominal_peg_mount(scenario.scene.objects)
    checker = builder.AddNamedSystem("consistency_checker", ConsistencyChecker(
        config.consistency, X_CO1_nominal, PEG_OBJ_ID, SLAB_OBJ_ID))
    builder.Connect(pose_estimator.estimates_output, checker.estimates_input)
    builder.Connect(control.forward_kinematics.X_BT_output, checker.X_BT_measured_input)

    gma = builder.AddNamedSystem("gma_filter", GmaFilter(
        ids, config.gma.weight, config.gma.reset_after_s))
    builder.Connect(checker.estimates_output, gma.estimates_input)

    holes = hole_frames()
    k = config.sequencer.hole_index
    if not 0 <= k < len(holes):
        raise ValueError(f"sequencer.hole_index {k} out of range: the slab has {len(holes)} holes")
    sequencer = builder.AddNamedSystem("task_sequencer", TaskSequencer(
        config.sequencer, holes[k], PEG_OBJ_ID, SLAB_OBJ_ID, scenario.calibration.path))
    builder.Connect(gma.estimates_output, sequencer.estimates_input)
    builder.Connect(control.forward_kinematics.X_BT_output, sequencer.X_BT_measured_input)
    builder.Connect(control.trajectory.goal_status_output, sequencer.goal_status_input)
    builder.Connect(sequencer.X_BT_ref_output, control.trajectory.X_BT_ref_input)

    calibrator, calibration = add_calibrator(builder, vision, sequencer, scenario)
    builder.Connect(calibration, sequencer.calibration_input)
    return Pipeline(vision, estimator, pose_estimator, checker, gma, sequencer, calibrator,
                    calibration, holes[k], X_CO1_nominal, config)


def make_pipeline(scenario: Scenario, config: PipelineConfig | None = None, meshcat=None,
                  estimator=None, add_calibrator=None) -> tuple[Diagram, Pipeline]:
    """The full closed loop as one Diagram and its named systems."""
    builder = DiagramBuilder()
    pipeline = add_pipeline(builder, scenario, config or PipelineConfig(), meshcat, estimator,
                            add_calibrator)
    diagram = builder.Build()
    diagram.set_name("vision_based_positioning")
    return diagram, pipeline
