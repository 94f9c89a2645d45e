"""The crane station with its eye: the scene, the peg on the wrist and the RGB-D camera.

Adds to the controlled crane (`add_crane_control`) the room, the slab and the peg (welded to
the wrist flange with this case's unknown mount offset, drawn from the scenario seed) and two
`RgbdSensor` streams at the crane's `tcp` frame: 1280x720 for pose estimation and 640x480 for
visual odometry. The camera rides on the bending crane, so its true pose is X_BC = X_BT_true.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import RgbdSensor

from hdlr.diagrams.camera import add_rgbd_sensor
from hdlr.diagrams.crane_control import CraneControl, add_crane_control
from hdlr.diagrams.crane_station import FLANGE_BODY, TCP_FRAME
from hdlr.diagrams.faults import slab_mount
from hdlr.diagrams.scene import SceneObjects, add_scene
from hdlr.scenario import Scenario


@dataclasses.dataclass
class VisionStation:
    control: CraneControl
    scene: SceneObjects
    camera: RgbdSensor | None  # pose-estimation stream
    odometry_camera: RgbdSensor | None  # visual-odometry stream
    X_FC: RigidTransform  # camera (= nominal tcp) in the wrist flange frame
    X_FO1: RigidTransform  # true peg mount in the wrist flange frame (evaluation only)


def peg_mount_generator(scenario: Scenario) -> np.random.Generator:
    """The per-case draw of the unknown peg mount offset comes from the scenario seed."""
    return np.random.default_rng([scenario.random_seed, 1])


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
        )

    control = add_crane_control(builder, scenario, meshcat, plant_setup=setup)
    station = control.station
    plant, scene_graph = station.plant, station.scene_graph
    tcp = plant.GetFrameByName(TCP_FRAME, station.model)
    flange_id = plant.GetBodyFrameIdOrThrow(tcp.body().index())
    X_FC = tcp.GetFixedPoseInBodyFrame()
    camera = odometry = None
    if pose_camera:
        camera = add_rgbd_sensor(builder, scene_graph, flange_id, X_FC, scenario.camera, "camera")
    if odometry_camera:
        odometry = add_rgbd_sensor(
            builder, scene_graph, flange_id, X_FC, scenario.odometry_camera, "odometry_camera"
        )
    scene = added["scene"]
    return VisionStation(control, scene, camera, odometry, X_FC, scene.X_FO1)
