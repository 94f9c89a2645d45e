"""What an experiment records while it runs.

Vector signals go through Drake's own loggers: a pose port is turned into [p; quaternion wxyz]
by `PoseVector` and sampled by a `VectorLogSink` at a fixed period. The pose estimates are
abstract and arrive at the perception rate, so they are recorded per image stamp by a callback
that the `simulate` harness calls after each step (`EstimateRecorder`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder, OutputPort
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from hdlr.diagrams.pipeline import Pipeline
from hdlr.models.objects import PEG_OBJ_ID, SLAB_OBJ_ID
from hdlr.systems.ground_truth import FramePoseProbe
from hdlr.systems.pose_vector import PoseVector

# Sampling of the logged poses of a positioning case (the estimates are logged per image).
CASE_LOG_PERIOD_S = 0.1


def add_pose_loggers(builder: DiagramBuilder, ports: dict[str, OutputPort], period: float
                     ) -> dict[str, VectorLogSink]:
    """A `VectorLogSink` per RigidTransform port, sampling [p; wxyz] every `period` s."""
    loggers = {}
    for name, port in ports.items():
        vector = builder.AddNamedSystem(f"{name}_vector", PoseVector())
        builder.Connect(port, vector.X_input)
        loggers[name] = LogVectorOutput(vector.pose_output, builder, period)
    return loggers


def pose_from_vector(vector: np.ndarray) -> RigidTransform:
    """[p; quaternion wxyz] (as `PoseVector` writes it) back to a RigidTransform."""
    quaternion = np.asarray(vector[3:], dtype=float)
    return RigidTransform(Quaternion(quaternion / np.linalg.norm(quaternion)), vector[:3])


def read_vector_logs(loggers: dict[str, VectorLogSink], context) -> dict[str, np.ndarray]:
    """Each logger's samples as an N×size array (rows in time), plus its sample times ``t``
    (shared: the loggers of one experiment sample at one period)."""
    logs = {name: logger.FindLog(context) for name, logger in loggers.items()}
    data = {name: log.data().T for name, log in logs.items()}
    data["t"] = next(iter(logs.values())).sample_times()
    return data


@dataclasses.dataclass
class RunLogs:
    """Signals of one positioning case. Poses sampled every CASE_LOG_PERIOD_S at times `t`;
    estimates per image stamp: X_CO1, X_CO2 of the checked raw stream (with the checker's
    reasons) and of the filtered stream (None where absent); camera views per montage label."""

    t: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    X_BT_true: list = dataclasses.field(default_factory=list)
    X_BT_measured: list = dataclasses.field(default_factory=list)
    X_WO1_true: list = dataclasses.field(default_factory=list)
    # What the crane was told (the sequencer's goal and the trajectory's desired pose) and the
    # slab's true pose, for the geometric safety checks (hdlr.experiments.safety).
    X_BT_ref: list = dataclasses.field(default_factory=list)
    X_BT_d: list = dataclasses.field(default_factory=list)
    X_WO2_true: list = dataclasses.field(default_factory=list)
    raw: dict = dataclasses.field(default_factory=dict)  # stamp -> (X_CO1, X_CO2, reasons)
    # ... and the poses the checker rejected (None where not rejected), for grading its decisions.
    rejected: dict = dataclasses.field(default_factory=dict)  # stamp -> (X_CO1, X_CO2)
    filtered: dict = dataclasses.field(default_factory=dict)  # stamp -> (X_CO1, X_CO2)
    images: dict = dataclasses.field(default_factory=dict)  # label -> (rgb, X_CO1, X_CO2)
    # Servo mode: per tracker stamp, (orientation error deg, remaining error in Hk (3,) m, and per
    # object (obj_id, status, confidence, re-initialisations)), the sequencer's view at that step.
    servo: dict = dataclasses.field(default_factory=dict)
    X_O2Hk: RigidTransform = dataclasses.field(default_factory=RigidTransform)  # hole k
    depth_offset: float = 0.0  # z_o (m)
    K: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))  # pose camera intrinsics


def pose_view_K(pipeline: Pipeline, default_K: np.ndarray) -> np.ndarray:
    """The intrinsics of the images `capture_view` stores: the pose stream's calibrated K
    (what the estimator uses), or `default_K` for a station without a sensor-modelled stream."""
    stream = getattr(pipeline.vision, "pose_stream", None)
    return np.asarray(stream.K, float) if stream is not None else np.asarray(default_K, float)


def add_case_loggers(builder: DiagramBuilder, pipeline: Pipeline) -> dict[str, VectorLogSink]:
    """Pose loggers of a positioning case: X_BT_true, X_BT_measured (rigid kinematics of the
    encoders), the true poses of the peg and the slab (X_WO1_true, X_WO2_true), the
    sequencer's goal X_BT_ref and the trajectory's desired pose X_BT_d."""
    station = pipeline.vision.control.station
    probes = {}
    for name, body in (("peg", pipeline.vision.scene.peg_body), ("slab", pipeline.vision.scene.slab_body)):
        probes[name] = builder.AddNamedSystem(f"{name}_ground_truth", FramePoseProbe(
            station.plant.world_body().index(), RigidTransform(), body.index(), RigidTransform()))
        builder.Connect(station.plant.get_body_poses_output_port(), probes[name].body_poses_input)
    return add_pose_loggers(builder, {
        "X_BT_true": station.tcp_probe.X_AF_output,
        "X_BT_measured": pipeline.vision.control.forward_kinematics.X_BT_output,
        "X_WO1_true": probes["peg"].X_AF_output,
        "X_WO2_true": probes["slab"].X_AF_output,
        "X_BT_ref": pipeline.sequencer.X_BT_ref_output,
        "X_BT_d": pipeline.vision.control.trajectory.X_BT_d_output,
    }, CASE_LOG_PERIOD_S)


def read_case_poses(logs: RunLogs, loggers: dict[str, VectorLogSink], context) -> None:
    """Fills the pose fields of `logs` from the case loggers."""
    data = read_vector_logs(loggers, context)
    logs.t = data["t"]
    for name in ("X_BT_true", "X_BT_measured", "X_WO1_true", "X_WO2_true", "X_BT_ref", "X_BT_d"):
        setattr(logs, name, [pose_from_vector(row) for row in data[name]])


class EstimateRecorder:
    """A per-step callback of `simulate` that records each new estimate set of the consistency
    checker (raw, with the reasons) and of the GMA filter (filtered) once, by its image stamp."""

    def __init__(self, pipeline: Pipeline, logs: RunLogs):
        self.pipeline = pipeline
        self.logs = logs

    def __call__(self, context) -> None:
        checker, gma = self.pipeline.checker, self.pipeline.gma
        raw = checker.estimates_output.Eval(checker.GetMyContextFromRoot(context))
        if raw.stamp == raw.stamp and raw.stamp not in self.logs.raw:  # NaN: nothing yet
            e1, e2 = raw.get(PEG_OBJ_ID), raw.get(SLAB_OBJ_ID)
            self.logs.raw[raw.stamp] = (e1.X_CO if e1.valid else None,
                                        e2.X_CO if e2.valid else None, (e1.reason, e2.reason))
            if e1.reason.startswith("rejected") or e2.reason.startswith("rejected"):
                self.logs.rejected[raw.stamp] = tuple(e.X_CO if e.reason.startswith("rejected") else None
                                                      for e in (e1, e2))
        filtered = gma.estimates_output.Eval(gma.GetMyContextFromRoot(context))
        if filtered.stamp == filtered.stamp and filtered.stamp not in self.logs.filtered:
            e1, e2 = filtered.get(PEG_OBJ_ID), filtered.get(SLAB_OBJ_ID)
            self.logs.filtered[filtered.stamp] = (e1.X_CO, e2.X_CO)
        tracker = getattr(self.pipeline, "tracker", None)
        if tracker is not None:
            tracked = tracker.estimates_output.Eval(tracker.GetMyContextFromRoot(context))
            if tracked.stamp == tracked.stamp and tracked.stamp not in self.logs.servo:
                sequencer = self.pipeline.sequencer
                status = sequencer.status_output.Eval(sequencer.GetMyContextFromRoot(context))
                self.logs.servo[tracked.stamp] = (
                    status.orientation_error_deg, np.array(status.position_error_Hk, float),
                    tuple((e.obj_id, e.status, e.score, e.reinitializations) for e in tracked.estimates))


def capture_view(pipeline: Pipeline, context, logs: RunLogs, label: str) -> None:
    """Stores the pose camera's colour image with the latest accepted raw estimates (the
    filtered ones lag a moving camera) under `label`, for the montage. The image is the one the
    estimator reads (the sensor-modelled, rectified stream, whose intrinsics `pose_view_K`
    gives), so that the estimates project onto it. A dropped frame stores nothing (found by
    notebook 05: the final view fell on a dropped frame and cvtColor refused the empty image)."""
    checker, stream = pipeline.checker, getattr(pipeline.vision, "pose_stream", None)
    if stream is not None:
        system, port = stream.rectifier, stream.color_output
    else:
        system = pipeline.vision.camera
        port = system.color_image_output_port()
    import cv2

    rgba = port.Eval(system.GetMyContextFromRoot(context)).data
    if rgba.size == 0:  # a dropped frame (sensing.*.timing): no view to store at this instant
        return
    rgb = cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)
    raw = checker.estimates_output.Eval(checker.GetMyContextFromRoot(context))
    e1, e2 = raw.get(PEG_OBJ_ID), raw.get(SLAB_OBJ_ID)
    logs.images[label] = (rgb, e1.X_CO if e1.valid else None, e2.X_CO if e2.valid else None)
