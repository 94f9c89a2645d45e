"""The crane station with its eye: the scene, the peg on the wrist and the RGB-D camera.

Adds to the controlled crane (`add_crane_control`) the room, the slab and the peg (welded to
the wrist flange with this case's unknown mount offset, drawn from the scenario seed) and the
eye-in-hand camera's two streams, 1280x720 for pose estimation and 640x480 for visual odometry:

    RgbdSensor (pinhole render) ─► CameraSensor (noise, lens, drops) ─► ImageRectifier ─► consumers

The camera really sits at X_TC_true in the kinematic `tcp` frame (a seeded mounting error,
`sensing.camera_mount`), and rides on the bending crane: its true pose is
X_BC = X_BT_true · X_TC_true. Consumers read `pose_stream` / `odometry_stream` and use their
calibrated intrinsics `K`; only evaluation reads X_TC_true.
"""

import dataclasses

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import RgbdSensor

from hdlr.diagrams.camera import add_rgbd_sensor
from hdlr.diagrams.crane_control import CraneControl, add_crane_control
from hdlr.diagrams.crane_station import FLANGE_BODY, TCP_FRAME
from hdlr.diagrams.faults import slab_mount
from hdlr.diagrams.scene import SceneObjects, add_scene
from hdlr.perception.sensor_lens import render_margin_px
from hdlr.perception.sensor_model import SensorModel, SensorModelConfig
from hdlr.scenario import Scenario
from hdlr.scenario.sensing import CameraMountConfig
from hdlr.scenario.vision import CameraConfig
from hdlr.systems.camera_sensor import CameraSensor, ImageRectifier


@dataclasses.dataclass
class CameraStream:
    """One stream of the camera as its consumers see it."""

    render: RgbdSensor  # the pinhole render (truth side; faults on the image go in after it)
    sensor: CameraSensor
    rectifier: ImageRectifier
    model: SensorModel
    K: np.ndarray  # the calibrated intrinsics of the rectified images: what consumers use
    width: int
    height: int

    @property
    def color_output(self):
        return self.rectifier.color_image_output

    @property
    def depth_output(self):
        return self.rectifier.depth_image_output


@dataclasses.dataclass
class VisionStation:
    control: CraneControl
    scene: SceneObjects
    camera: RgbdSensor | None  # pose-estimation stream's render
    odometry_camera: RgbdSensor | None  # visual-odometry stream's render
    X_FC: RigidTransform  # the nominal camera mount (= the kinematic tcp) in the wrist flange frame
    X_FO1: RigidTransform  # true peg mount in the wrist flange frame (evaluation only)
    pose_stream: CameraStream | None = None  # what the pose estimator reads
    odometry_stream: CameraStream | None = None  # what the visual odometry reads
    X_TC_true: RigidTransform = dataclasses.field(default_factory=RigidTransform)  # evaluation only
    camera_mount_error_deg: float = 0.0
    camera_mount_error_mm: float = 0.0

    @property
    def X_FC_true(self) -> RigidTransform:
        """Where the camera really sits on the flange (evaluation only)."""
        return self.X_FC @ self.X_TC_true


def peg_mount_generator(scenario: Scenario) -> np.random.Generator:
    """The per-case draw of the unknown peg mount offset comes from the scenario seed."""
    return np.random.default_rng([scenario.random_seed, 1])


def draw_camera_mount(config: CameraMountConfig, generator: np.random.Generator) -> RigidTransform:
    """X_TC_true: a rotation about a uniform random axis by an angle uniform in [0, max] and a
    translation of a length uniform in [0, max] along a uniform random direction. Always 8 draws."""
    axis, direction = generator.standard_normal(3), generator.standard_normal(3)
    angle = np.radians(config.max_angle_deg) * generator.random()
    length = config.max_translation_m * generator.random()
    R = RotationMatrix(AngleAxis(angle, axis / np.linalg.norm(axis)))
    return RigidTransform(R, length * direction / np.linalg.norm(direction))


def camera_mount_generator(scenario: Scenario) -> np.random.Generator:
    return np.random.default_rng([scenario.random_seed, 4])


def sensor_case_generator(scenario: Scenario) -> np.random.Generator:
    """Both streams are one camera unit: the same per-case draws (bias, exposure, calibration)."""
    return np.random.default_rng([scenario.random_seed, 2])


def add_camera_stream(builder, station, flange_body, X_FC_true: RigidTransform, camera: CameraConfig,
                      model_config: SensorModelConfig, scenario: Scenario, stream: int, name: str) -> CameraStream:
    """The render (with the margin the true lens needs), the sensor model and the rectifier."""
    K = camera.K()
    margin = render_margin_px(K, model_config.lens.distortion(), camera.width, camera.height)
    model = SensorModel(model_config, K, camera.width, camera.height, sensor_case_generator(scenario), margin)
    render_config = dataclasses.replace(camera, width=camera.width + 2 * margin, height=camera.height + 2 * margin,
                                        cx=camera.cx + margin, cy=camera.cy + margin)
    frame_id = station.plant.GetBodyFrameIdOrThrow(flange_body.index())
    render = add_rgbd_sensor(builder, station.scene_graph, frame_id, X_FC_true, render_config, name)
    sensor = builder.AddNamedSystem(f"{name}_sensor", CameraSensor(
        model, scenario.random_seed, stream, int(flange_body.index()), X_FC_true))
    builder.Connect(render.color_image_output_port(), sensor.color_image_input)
    builder.Connect(render.depth_image_32F_output_port(), sensor.depth_image_input)
    builder.Connect(station.plant.get_body_poses_output_port(), sensor.body_poses_input)
    builder.Connect(station.plant.get_body_spatial_velocities_output_port(), sensor.body_spatial_velocities_input)
    rectifier = builder.AddNamedSystem(f"{name}_rectifier", ImageRectifier(
        model.case.K_calibrated, model.case.distortion_calibrated, camera.width, camera.height))
    builder.Connect(sensor.frame_output, rectifier.frame_input)
    return CameraStream(render, sensor, rectifier, model, rectifier.K, camera.width, camera.height)


def add_vision_station(
    builder: DiagramBuilder,
    scenario: Scenario,
    meshcat=None,
    *,
    pose_camera: bool = True,
    odometry_camera: bool = True,
) -> VisionStation:
    added = {}

    def setup(plant, scene_graph, model):
        flange = plant.GetBodyByName(FLANGE_BODY, model).body_frame()
        added["scene"] = add_scene(
            builder, plant, scene_graph, scenario.scene, peg_parent_frame=flange,
            generator=peg_mount_generator(scenario), slab_mount=slab_mount(scenario),
            tolerance_generator=np.random.default_rng([scenario.random_seed, 5]),
            appearance_generator=np.random.default_rng([scenario.random_seed, 6]),
        )

    control = add_crane_control(builder, scenario, meshcat, plant_setup=setup)
    station = control.station
    plant = station.plant
    tcp = plant.GetFrameByName(TCP_FRAME, station.model)
    X_FC = tcp.GetFixedPoseInBodyFrame()
    X_TC_true = draw_camera_mount(scenario.sensing.camera_mount, camera_mount_generator(scenario))
    X_FC_true = X_FC @ X_TC_true
    sensing = scenario.sensing
    pose = odometry = None
    if pose_camera:
        pose = add_camera_stream(builder, station, tcp.body(), X_FC_true, scenario.camera, sensing.pose_camera,
                                 scenario, 0, "camera")
    if odometry_camera:
        odometry = add_camera_stream(builder, station, tcp.body(), X_FC_true, scenario.odometry_camera,
                                     sensing.odometry_camera, scenario, 1, "odometry_camera")
    scene = added["scene"]
    return VisionStation(
        control, scene, pose.render if pose else None, odometry.render if odometry else None, X_FC, scene.X_FO1,
        pose, odometry, X_TC_true, float(np.degrees(X_TC_true.rotation().ToAngleAxis().angle())),
        float(1e3 * np.linalg.norm(X_TC_true.translation())))
