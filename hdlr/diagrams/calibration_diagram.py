"""The motion-based calibration in simulation: the vision station, the calibration path, visual
odometry on the 640x480 stream and the calibrator, plus the evaluation loggers.

```
 sequencer ──X_BT_ref──► trajectory ─► control loop ─► flexible crane ─► odometry_camera
     │ recording                                  │ X_BT_measured          │ color, depth
     ├──────────────────────────► VisualOdometry ◄┼────────────────────────┘
     └──────► MotionCalibrator ◄── vo_status ─────┘
```
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Box,
    Cylinder,
    GeometryInstance,
    Mesh,
    PerceptionProperties,
    RenderLabel,
    Rgba,
    Role,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from hdlr.diagrams.crane_station import FLANGE_BODY
from hdlr.diagrams.scene import nominal_peg_mount
from hdlr.diagrams.vision_station import VisionStation, add_vision_station
from hdlr.models.objects import PEG_OBJ_PATH
from hdlr.perception.tool_mask import (
    box_vertices,
    cylinder_vertices,
    eye_in_hand_tool_mask,
    load_obj_vertices,
    transform_points,
)
from hdlr.scenario import Scenario
from hdlr.scenario.vision import OdometrySceneConfig
from hdlr.systems.calibration_path_sequencer import CalibrationPathSequencer
from hdlr.systems.motion_calibrator import MotionCalibrator
from hdlr.systems.pose_vector import PoseVector
from hdlr.systems.visual_odometry import VisualOdometry


@dataclasses.dataclass
class CalibrationStation:
    """The named systems of the calibration diagram."""

    vision: VisionStation
    odometry: VisualOdometry
    calibrator: MotionCalibrator
    sequencer: CalibrationPathSequencer
    valid_mask: np.ndarray  # the static tool mask the odometry uses (False on the tool)
    # Evaluation logs at the odometry rate: X_BT_true (the camera is at X_BT_true · X_TC_true),
    # X_BT_measured, and the VO estimate X_C0C, each as [p; quaternion wxyz].
    loggers: dict[str, VectorLogSink]


def odometry_texture(config: OdometrySceneConfig, index: int) -> str:
    """Path of a PNG with random multi-scale colour blobs (written once, then reused)."""
    import cv2

    folder = Path(tempfile.gettempdir()) / "hdlr_odometry_textures"
    folder.mkdir(parents=True, exist_ok=True)
    if config.palette not in ("two_colour", "full"):
        raise ValueError(f"odometry_scene.palette must be two_colour or full, got {config.palette!r}")
    scales = "-".join(str(s) for s in config.texture_scales)
    path = folder / (f"texture_{config.texture_seed}_{index}_{config.texture_size}_{scales}_"
                     f"{config.palette}.png")
    if not path.is_file():
        rng = np.random.default_rng([config.texture_seed, index])
        size = config.texture_size
        channels = 3 if config.palette == "full" else 1
        image = np.zeros((size, size, channels), np.float32)
        for cells in config.texture_scales:
            noise = rng.uniform(0.0, 1.0, (cells, cells, channels)).astype(np.float32)
            image += cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC).reshape(
                size, size, channels)
        image = (image - image.min()) / np.ptp(image)
        if config.palette == "two_colour":
            c0, c1 = rng.uniform(0.1, 0.9, 3), rng.uniform(0.1, 0.9, 3)
            c1 = c1 if abs(c1.mean() - c0.mean()) > 0.25 else 1.0 - c0  # keep an intensity step
            image = (1.0 - image) * c0 + image * c1
        image = 255.0 * image
        temporary = path.with_suffix(f".{np.random.default_rng().integers(1 << 30)}.png")
        cv2.imwrite(str(temporary), image.astype(np.uint8))
        temporary.replace(path)  # atomic: parallel builds never read half a file
    return str(path)


def unseen_odometry_texture(config: OdometrySceneConfig, index: int, kinds) -> str:
    """Path of a PNG of the unseen appearance family's backgrounds (`kinds`) for poster or box
    `index` (written once, then reused): the posters of a scene whose appearance is "unseen"."""
    import cv2

    from hdlr.perception.unseen_textures import draw_unseen_background_texture

    folder = Path(tempfile.gettempdir()) / "hdlr_odometry_textures"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"unseen_{config.texture_seed}_{index}_{config.texture_size}_{'-'.join(kinds)}.png"
    if not path.is_file():
        rng = np.random.default_rng([config.texture_seed, index, 1])
        _, image = draw_unseen_background_texture(rng, config.texture_size, list(kinds))
        temporary = path.with_suffix(f".{np.random.default_rng().integers(1 << 30)}.png")
        cv2.imwrite(str(temporary), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
        temporary.replace(path)  # atomic: parallel builds never read half a file
    return str(path)


def add_odometry_scene(vision: VisionStation, scenario: Scenario) -> None:
    """Registers the posters and boxes of ``scene.odometry_textures`` as anchored perception
    geometry (world-fixed); with ``scene.appearance`` "unseen" their textures are the unseen
    family's poster kinds."""
    config = scenario.scene.odometry_textures
    if not config.enabled:
        return
    plant, scene_graph = vision.control.station.plant, vision.control.station.scene_graph
    room = scenario.scene
    items = [  # name, pose in W, box size
        ("poster_back_wall", RigidTransform([room.back_wall_x - 0.01, 0.0, room.wall_height / 2]),
         [0.01, 2.0 * room.side_wall_y, room.wall_height]),
        ("poster_floor", RigidTransform([room.floor_centre_x, 0.0, 0.0005]),
         [room.back_wall_x, 2.0 * room.side_wall_y, 0.001]),
    ]
    for i, (x, y, width, height) in enumerate(config.boxes):
        items.append((f"clutter_box_{i}", RigidTransform([x, y, height / 2]),
                      [width, width, height]))
    for i, (name, X_WG, size) in enumerate(items):
        geometry = scene_graph.RegisterAnchoredGeometry(
            plant.get_source_id(), GeometryInstance(X_WG, Box(*size), name))
        properties = PerceptionProperties()
        properties.AddProperty("phong", "diffuse", Rgba(1.0, 1.0, 1.0, 1.0))
        unseen = room.appearance == "unseen"
        texture = (unseen_odometry_texture(config, i, room.unseen_appearance.poster_kinds) if unseen
                   else odometry_texture(config, i))
        properties.AddProperty("phong", "diffuse_map", texture)
        properties.AddProperty("label", "id", RenderLabel.kDontCare)
        scene_graph.AssignRole(plant.get_source_id(), geometry, properties)


def shape_vertices(shape) -> np.ndarray | None:
    """Points whose convex hull contains a Drake shape, in its geometry frame."""
    if isinstance(shape, Box):
        return box_vertices([shape.width(), shape.depth(), shape.height()])
    if isinstance(shape, Cylinder):
        return cylinder_vertices(shape.radius(), shape.length())
    if isinstance(shape, Sphere):
        return box_vertices([2 * shape.radius()] * 3)
    if isinstance(shape, Mesh) and shape.source().is_path():
        return load_obj_vertices(shape.source().path()) * shape.scale3()
    return None


def flange_parts(vision: VisionStation) -> list[np.ndarray]:
    """Vertex sets (in the flange frame F) of the flange's own perception geometry (the CAD of
    the crane, not the peg, whose mount is unknown)."""
    plant, scene_graph = vision.control.station.plant, vision.control.station.scene_graph
    inspector = scene_graph.model_inspector()
    flange = plant.GetBodyByName(FLANGE_BODY, vision.control.station.model)
    parts = []
    for geometry in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(flange.index()),
                                            Role.kPerception):
        vertices = shape_vertices(inspector.GetShape(geometry))
        if vertices is not None:
            parts.append(transform_points(inspector.GetPoseInFrame(geometry), vertices))
    return parts


def odometry_tool_mask(scenario: Scenario, vision: VisionStation) -> np.ndarray:
    """The static validity mask of the odometry camera: the peg's CAD at its nominal mount
    (widened for the unknown mount offset) and the flange geometry, projected."""
    camera = scenario.odometry_camera
    objects = scenario.scene.objects
    # The camera's own mount is known to its tolerance only (`sensing.camera_mount`, a spec, not
    # the seeded error): the mask widens by it as by the peg's mount std (3 std = the bound).
    mount = scenario.sensing.camera_mount
    K = vision.odometry_stream.K if vision.odometry_stream is not None else camera.K()
    return eye_in_hand_tool_mask(
        K, camera.width, camera.height, vision.X_FC, load_obj_vertices(PEG_OBJ_PATH),
        nominal_peg_mount(objects), objects.mount_offset_position_std + mount.max_translation_m / 3.0,
        objects.mount_offset_angle_std_deg + mount.max_angle_deg / 3.0, flange_parts(vision),
        scenario.calibration.tool_mask)


def add_odometry_and_calibrator(builder: DiagramBuilder, vision: VisionStation,
                                scenario: Scenario, recording, use_tool_mask: bool = True
                                ) -> tuple[VisualOdometry, MotionCalibrator, np.ndarray]:
    """Adds the odometry scene, VisualOdometry on the station's odometry camera and the
    MotionCalibrator on the rigid kinematics, both switched by the `recording` output port.
    Returns (odometry, calibrator, tool mask)."""
    if vision.odometry_stream is None:
        raise ValueError("the vision station has no odometry camera")
    stream = vision.odometry_stream
    config = scenario.calibration
    add_odometry_scene(vision, scenario)
    period = 1.0 / config.odometry_rate_hz
    mask = odometry_tool_mask(scenario, vision)
    odometry = builder.AddNamedSystem("visual_odometry", VisualOdometry(
        stream.K, config.odometry, mask if use_tool_mask else None, period,
        clock_offset_s=stream.model.case.clock_offset_s))
    calibrator = builder.AddNamedSystem("motion_calibrator", MotionCalibrator(
        scenario.calibration, period, config.max_vo_failure_fraction))
    builder.Connect(stream.color_output, odometry.color_image_input)
    builder.Connect(stream.depth_output, odometry.depth_image_32f_input)
    builder.Connect(recording, odometry.enabled_input)
    builder.Connect(vision.control.forward_kinematics.X_BT_output,
                    calibrator.X_BT_measured_input)
    builder.Connect(odometry.status_output, calibrator.vo_status_input)
    builder.Connect(recording, calibrator.recording_input)
    return odometry, calibrator, mask


def add_pipeline_calibrator(builder: DiagramBuilder, vision: VisionStation, sequencer,
                            scenario: Scenario):
    """The `add_calibrator` hook of `hdlr.diagrams.pipeline.make_pipeline`: real visual
    odometry and MotionCalibrator driven by the TaskSequencer's ``calibration_recording``.
    Returns (calibrator, its ``calibration_result`` port)."""
    _, calibrator, _ = add_odometry_and_calibrator(
        builder, vision, scenario, sequencer.calibration_recording_output)
    return calibrator, calibrator.calibration_result_output


def add_calibration(builder: DiagramBuilder, scenario: Scenario, meshcat=None,
                    use_tool_mask: bool = True) -> CalibrationStation:
    """Adds the vision station (odometry stream only), the calibration path sequencer, the
    odometry and the calibrator, wired, with the evaluation loggers."""
    vision = add_vision_station(builder, scenario, meshcat, pose_camera=False,
                                odometry_camera=True)
    control = vision.control
    sequencer = builder.AddNamedSystem("calibration_path_sequencer", CalibrationPathSequencer(
        scenario.calibration.path, scenario.calibration.execution, period=0.01))
    X_BT_measured = control.forward_kinematics.X_BT_output
    builder.Connect(X_BT_measured, sequencer.X_BT_measured_input)
    builder.Connect(control.trajectory.goal_status_output, sequencer.goal_status_input)
    builder.Connect(sequencer.X_BT_ref_output, control.trajectory.X_BT_ref_input)
    odometry, calibrator, mask = add_odometry_and_calibrator(
        builder, vision, scenario, sequencer.recording_output, use_tool_mask)

    period = 1.0 / scenario.calibration.odometry_rate_hz
    loggers = {}
    for name, port in (("X_BT_true", control.station.tcp_probe.X_AF_output),
                       ("X_BT_measured", X_BT_measured),
                       ("X_C0C", odometry.X_C0C_output)):
        vector = builder.AddNamedSystem(f"{name}_vector", PoseVector())
        builder.Connect(port, vector.X_input)
        loggers[name] = LogVectorOutput(vector.pose_output, builder, period)
    return CalibrationStation(vision, odometry, calibrator, sequencer, mask, loggers)


def make_calibration_diagram(scenario: Scenario, meshcat=None, use_tool_mask: bool = True
                             ) -> tuple[Diagram, CalibrationStation]:
    """The whole calibration case as one diagram; nothing is left open."""
    builder = DiagramBuilder()
    station = add_calibration(builder, scenario, meshcat, use_tool_mask)
    diagram = builder.Build()
    diagram.set_name("motion_calibration")
    return diagram, station
