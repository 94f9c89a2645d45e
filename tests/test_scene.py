"""The work cell: the slab in view of the camera, the peg welded at its (offset) mount."""

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from hdlr.diagrams.camera import add_rgbd_sensor
from hdlr.diagrams.scene import add_scene, nominal_peg_mount, sample_peg_mount
from hdlr.perception.dataset_config import DatasetConfig
from hdlr.perception.pose_sampling import X_FC
from hdlr.scenario.vision import ObjectsConfig, SceneConfig, camera_config_for_size


def test_mount_offset_is_seeded_and_small():
    config = ObjectsConfig()
    a = sample_peg_mount(config, np.random.default_rng(1))
    b = sample_peg_mount(config, np.random.default_rng(1))
    c = sample_peg_mount(config, np.random.default_rng(2))
    assert a.IsExactlyEqualTo(b) and not a.IsExactlyEqualTo(c)
    offset = nominal_peg_mount(config).inverse() @ a
    assert 0 < np.linalg.norm(offset.translation()) < 3 * np.sqrt(3) * config.mount_offset_position_std + 1e-12
    # Nominal: peg axis (O1 +z) along flange +x, tip 0.75 m ahead.
    nominal = nominal_peg_mount(config)
    np.testing.assert_allclose(nominal.rotation().col(2), [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(nominal.translation(), [0.75, 0, 0])


def test_scene_seen_from_the_nominal_tcp():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    # A stand-in wrist flange 4.5 m from the base at 1.5 m height, axes aligned with the world.
    flange = plant.AddRigidBody("wrist_flange", SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1))
    plant.WeldFrames(plant.world_frame(), flange.body_frame(), RigidTransform([4.2, 0.0, 1.35]))
    added = add_scene(builder, plant, scene_graph, SceneConfig(), flange.body_frame(), np.random.default_rng(0))
    plant.Finalize()
    camera = camera_config_for_size(320, 180)
    sensor = add_rgbd_sensor(builder, scene_graph, plant.GetBodyFrameIdOrThrow(flange.index()),
                             X_FC(DatasetConfig()), camera)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    label = sensor.label_image_output_port().Eval(sensor.GetMyContextFromRoot(context)).data[:, :, 0]
    assert (label == 1).sum() > 500 and (label == 2).sum() > 2000  # peg and slab both in view
    X_WO1 = plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(context), added.peg_body)
    X_WO2 = plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(context), added.slab_body)
    # At this pose the peg roughly points at the slab: both z axes nearly parallel (the desired configuration).
    angle = np.degrees(np.arccos(np.clip(X_WO1.rotation().col(2) @ X_WO2.rotation().col(2), -1, 1)))
    assert angle < 10.0
    assert 0.2 < X_WO2.translation()[0] - X_WO1.translation()[0] < 1.0
