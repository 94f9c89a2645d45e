"""The appearance families (hdlr.perception.appearance): the training generator never draws the
unseen family; the unseen family draws what docs/appearance.md promises; its glTF meshes land
where the OBJs do; its occluders keep clear of the peg and of the closed loop's approach."""

import json
from dataclasses import replace

import numpy as np
import pytest

from hdlr.models.objects import PEG_OBJ_PATH, SLAB_OBJ_PATH, SlabGeometry
from hdlr.perception import appearance as appearance_module
from hdlr.perception.appearance import (
    TRAIN,
    UNSEEN,
    UNSEEN_LIGHTINGS,
    UnseenAppearanceConfig,
    draw_appearance,
    draw_unseen_appearance,
)
from hdlr.perception.dataset_config import DatasetConfig
from hdlr.perception.gltf_mesh import read_obj
from hdlr.perception.occluders import PARKED_O2, loop_occluder_pose, sample_occluder_pose
from hdlr.perception.textures import TRAIN_TEXTURE_KINDS
from hdlr.perception.unseen_textures import UNSEEN_TEXTURE_KINDS, draw_unseen_background_texture


def _every_material(a):
    return [a.floor, a.wall, a.peg, a.slab] + [s.material for s in a.distractors + a.occluders]


def test_the_training_family_draws_nothing_of_the_unseen_one():
    configs = [DatasetConfig(), DatasetConfig(distractors_max=6, metal_texture_probability=0.3, tool_holder=False),
               DatasetConfig(light_count_min=3, light_count_max=3)]
    seen = set()
    for config in configs:
        for seed in range(60):
            a = draw_appearance(TRAIN, np.random.default_rng([seed, 0]), config)
            assert a.family == TRAIN and a.lighting == TRAIN and not a.cast_shadows and not a.occluders
            assert not any(m.pbr for m in _every_material(a))
            assert a.texture_kinds() <= set(TRAIN_TEXTURE_KINDS)
            assert all(light.type != "spot" for light in a.lights)
            assert all(min(light.rgb) >= 0.7 for light in a.lights)  # near-white only
            seen |= a.texture_kinds()
    assert seen == set(TRAIN_TEXTURE_KINDS)
    assert not set(TRAIN_TEXTURE_KINDS) & set(UNSEEN_TEXTURE_KINDS)


def test_the_dataset_and_the_loop_draw_the_unseen_family_only_when_asked(tmp_path, monkeypatch):
    """The training generator (the dataset's default) and the default scene never call the unseen
    draw; asked for "unseen" they do."""
    from hdlr.diagrams import scene as scene_module
    from hdlr.experiments.dataset import render_chunk

    calls = []

    def unseen(*args, **kwargs):
        calls.append(args)
        raise AssertionError("the unseen family was drawn")

    monkeypatch.setattr(appearance_module, "draw_unseen_appearance", unseen)
    monkeypatch.setattr(scene_module, "draw_unseen_appearance", unseen)
    tiny = DatasetConfig(images=2, seed=3, width=96, height=64, images_per_chunk=2, images_per_setting=1)
    assert tiny.appearance == TRAIN
    render_chunk(tiny, 0, tmp_path / "train")
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from hdlr.scenario.vision import SceneConfig

    plant, scene_graph = AddMultibodyPlantSceneGraph(DiagramBuilder(), 0.001)
    scene_module.add_scene(None, plant, scene_graph, SceneConfig())
    assert not calls
    with pytest.raises(AssertionError, match="unseen family was drawn"):
        render_chunk(replace(tiny, appearance=UNSEEN), 0, tmp_path / "unseen")


def test_training_refuses_an_unseen_dataset(tmp_path):
    from hdlr.experiments.training import refuse_unseen_appearance

    (tmp_path / "dataset_config.json").write_text(json.dumps({"appearance": "unseen"}))
    with pytest.raises(ValueError, match="evaluation only"):
        refuse_unseen_appearance(tmp_path)
    (tmp_path / "dataset_config.json").write_text(json.dumps({"appearance": "train"}))
    refuse_unseen_appearance(tmp_path)
    (tmp_path / "dataset_config.json").write_text(json.dumps({}))  # before the key existed: train
    refuse_unseen_appearance(tmp_path)


def test_the_unseen_family_draws_what_it_promises():
    config = UnseenAppearanceConfig()
    draws = [draw_unseen_appearance(config, np.random.default_rng([seed, 6]), distractors_max=3)
             for seed in range(40)]
    assert {a.lighting for a in draws} == set(UNSEEN_LIGHTINGS)
    for a in draws:
        assert a.family == UNSEEN and a.texture_kinds() <= set(UNSEEN_TEXTURE_KINDS)
        assert a.slab.pbr and config.slab_metallic[0] <= a.slab.metallic <= config.slab_metallic[1]
        assert a.peg.pbr and a.peg.metallic == 0.0 and a.peg.roughness <= config.peg_roughness[1]
        assert a.cast_shadows == (a.lighting == "hard")
        if a.lighting == "hard":
            assert [light.type for light in a.lights] == ["spot", "directional"]
            assert config.hard_cone_deg[0] <= a.lights[0].cone_angle_deg <= config.hard_cone_deg[1]
        if a.lighting == "dim":  # below the training family's least light (0.3 + a 0.15 headlight)
            assert sum(light.intensity for light in a.lights) < 0.45
        if a.lighting == "coloured":
            assert all(min(light.rgb) <= 1.0 - config.coloured_saturation[0] + 1e-9 for light in a.lights)
        if a.lighting == "back":
            assert a.lights[0].frame == "camera" and a.lights[0].position[2] >= 2.0
    kinds = {o.shape for a in draws for o in a.occluders}
    assert kinds == {"cable", "plate"}
    assert all(o.size[0] <= config.cable_radius_m[1] for a in draws for o in a.occluders if o.shape == "cable")
    # The same seed, the same draw.
    again = draw_unseen_appearance(config, np.random.default_rng([3, 6]), distractors_max=3)
    np.testing.assert_array_equal(again.floor.texture, draws[3].floor.texture)
    assert again.lights == draws[3].lights


def test_unseen_backgrounds_are_other_kinds_than_the_training_ones():
    for kind in ("fine_checker", "fine_stripes"):
        _, texture = draw_unseen_background_texture(np.random.default_rng(1), 256, [kind])
        grey = texture.mean(axis=2)
        assert np.mean((grey < 40) | (grey > 215)) > 0.8  # binary, near black and white
        # Fine: the sign changes along a row or a column are many (the training checker has <= 12 cells).
        flips = max(np.abs(np.diff(grey[128] > 128)).sum(), np.abs(np.diff(grey[:, 128] > 128)).sum())
        assert flips > 30
    _, leaves = draw_unseen_background_texture(np.random.default_rng(2), 256, ["dead_leaves"])
    assert len(np.unique(leaves.reshape(-1, 3) // 32, axis=0)) > 100  # many colours, photographic-like
    with pytest.raises(ValueError, match="unseen background kinds"):
        draw_unseen_background_texture(np.random.default_rng(0), 64, ["checker"])


@pytest.mark.parametrize("bad, message", [
    (dict(lightings=["sunny"]), "lightings"),
    (dict(slab_roughness=[0.5, 0.1]), "slab_roughness"),
    (dict(cable_probability=1.5), "cable_probability"),
    (dict(poster_kinds=["bricks"]), "poster_kinds"),
])
def test_wrong_unseen_ranges_are_refused(bad, message):
    with pytest.raises(ValueError, match=message):
        replace(UnseenAppearanceConfig(), **bad).validate()


@pytest.mark.parametrize("key, value, message", [
    ("appearance", "unsen", "appearance must be one of train, unseen, got 'unsen'"),
    ("renderer", "vulkan", "renderer must be one of vtk, gl, got 'vulkan'"),
])
def test_wrong_keys_are_clear_errors(key, value, message):
    with pytest.raises(ValueError, match=message):
        replace(DatasetConfig(), **{key: value}).validate()
    from hdlr.scenario import load_scenario

    with pytest.raises(ValueError, match=f"scene.{message}"):
        load_scenario(data=f"scene: {{{key}: {value}}}")


@pytest.mark.parametrize("command", [["dataset", "--out", "x", "--images", "1"], ["run", "--out", "x"]])
@pytest.mark.parametrize("option, value", [("--renderer", "vulkan"), ("--appearance", "unsen")])
def test_wrong_command_line_values_are_clear_errors(command, option, value, capsys):
    from hdlr.cli import main

    with pytest.raises(SystemExit) as exit_:
        main(command + [option, value])
    assert exit_.value.code == 2
    assert f"argument {option}: invalid choice: '{value}'" in capsys.readouterr().err


def _render_labels(shapes_and_paths, label=2):
    """Label image (VTK) of meshes registered at one pose: [(geometry, label)]."""
    from pydrake.geometry import GeometryInstance, PerceptionProperties, RenderLabel
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from hdlr.diagrams.camera import add_rgbd_sensor
    from hdlr.diagrams.render_engines import make_render_engine
    from hdlr.perception.appearance import LightSpec
    from hdlr.scenario.vision import camera_config_for_size

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    scene_graph.AddRenderer("vtk", make_render_engine("vtk", [0.5] * 3, [LightSpec("point", "camera")]))
    X = RigidTransform(RollPitchYaw(0.3, 0.4, 0.1), [0.02, 0.01, 0.6])
    for k, shape in enumerate(shapes_and_paths):
        gid = scene_graph.RegisterAnchoredGeometry(plant.get_source_id(), GeometryInstance(X, shape, f"g{k}"))
        properties = PerceptionProperties()
        properties.AddProperty("label", "id", RenderLabel(label))
        scene_graph.AssignRole(plant.get_source_id(), gid, properties)
    plant.Finalize()
    sensor = add_rgbd_sensor(builder, scene_graph, scene_graph.world_frame_id(), RigidTransform(),
                             camera_config_for_size(320, 180))
    diagram = builder.Build()
    context = sensor.GetMyContextFromRoot(diagram.CreateDefaultContext())
    return (sensor.label_image_output_port().Eval(context).data[:, :, 0] == label,
            sensor.color_image_output_port().Eval(context).data[:, :, :3].astype(float))


@pytest.mark.parametrize("obj_path", [SLAB_OBJ_PATH, PEG_OBJ_PATH], ids=["slab", "peg"])
def test_gltf_meshes_land_where_their_objs_do(tmp_path, obj_path):
    """The unseen family's PBR objects are glTF files written from the OBJs (turned for glTF's y-up):
    rendered at one pose they cover the OBJ's pixels; the metal slab shows a highlight."""
    from pydrake.geometry import Box, Mesh

    from hdlr.perception.gltf_mesh import PbrMaterial, box_mesh, write_gltf

    gltf = write_gltf(tmp_path / "object.gltf", *read_obj(obj_path), PbrMaterial([0.9, 0.9, 0.92, 1], 0.9, 0.25))
    obj_mask, _ = _render_labels([Mesh(str(obj_path))])
    gltf_mask, rgb = _render_labels([Mesh(gltf)])
    assert obj_mask.sum() > 300
    assert (obj_mask & gltf_mask).sum() / (obj_mask | gltf_mask).sum() > 0.99
    if obj_path == SLAB_OBJ_PATH:  # specular: the brightest pixels far above the face's median
        grey = rgb[gltf_mask].mean(axis=1)
        assert np.percentile(grey, 99.5) > 1.5 * np.median(grey)
    box = write_gltf(tmp_path / "box.gltf", *box_mesh([0.1, 0.2, 0.05]), PbrMaterial([1, 1, 1, 1], 1.0, 0.3))
    primitive, _ = _render_labels([Box(0.1, 0.2, 0.05)])
    meshed, _ = _render_labels([Mesh(box)])
    assert (primitive & meshed).sum() / (primitive | meshed).sum() > 0.99


def _random_view(generator):
    """A camera 0.6-1.5 m in front of the slab's face looking at it, the peg 0.3-0.45 m ahead of it."""
    from pydrake.math import RigidTransform, RollPitchYaw

    p_O2C = np.array([generator.uniform(-0.2, 0.2), generator.uniform(-0.2, 0.2), -generator.uniform(0.6, 1.5)])
    X_O2C = RigidTransform(RollPitchYaw(generator.uniform(-0.2, 0.2, 3)), p_O2C)
    X_CO1 = RigidTransform(RollPitchYaw(generator.uniform(-0.1, 0.1, 3)),
                           [generator.uniform(-0.05, 0.05), 0.1, generator.uniform(0.3, 0.45)])
    return X_O2C, X_CO1


def test_dataset_occluders_keep_clear_of_the_peg_and_the_camera():
    peg_points = read_obj(PEG_OBJ_PATH)[0]
    generator = np.random.default_rng(0)
    config = UnseenAppearanceConfig(cable_probability=1.0, plate_probability=1.0)
    placed = 0
    for _ in range(40):
        a = draw_unseen_appearance(config, generator)
        X_O2C, X_CO1 = _random_view(generator)
        peg_O2 = (X_O2C @ X_CO1).multiply(peg_points.T).T
        for spec in a.occluders:
            X = sample_occluder_pose(spec, generator, X_O2C, X_CO1, peg_points)
            if np.allclose(X.translation(), PARKED_O2):
                continue
            placed += 1
            local = (np.vstack([peg_O2, X_O2C.translation()]) - X.translation()) @ X.rotation().matrix()
            assert X.translation()[2] < 0  # in front of the face
            if spec.shape == "cable":
                assert np.hypot(local[:, 0], local[:, 1]).min() > spec.size[0]
            else:
                assert not np.all(np.abs(local) < spec.size / 2, axis=1).any()
    assert placed >= 60


def test_loop_occluders_keep_off_every_holes_approach():
    """Fixed to the slab in the closed loop: no cable or plate within the peg's radius of any hole's
    axis, from the face out to 0.3 m (the peg's length and more)."""
    slab = SlabGeometry()
    generator = np.random.default_rng(1)
    config = UnseenAppearanceConfig(cable_probability=1.0, plate_probability=1.0)
    axis_points = np.array([[x, y, -z] for x, y in slab.hole_centres_xy for z in np.linspace(0, 0.3, 61)])
    specs = [spec for _ in range(10) for spec in draw_unseen_appearance(config, generator).occluders]
    for _ in range(20):
        for spec in specs:
            X = loop_occluder_pose(spec, generator)
            assert X.translation()[2] < 0
            local = (axis_points - X.translation()) @ X.rotation().matrix()
            if spec.shape == "cable":
                assert np.hypot(local[:, 0], local[:, 1]).min() > spec.size[0] + 0.020
            else:
                assert not np.all(np.abs(local) < spec.size / 2 + np.array([0.020, 0.020, 0.0]), axis=1).any()


def _initial_view_labels(scenario):
    """The pose camera's label image at the case's initial configuration (VTK)."""
    from pydrake.systems.framework import DiagramBuilder

    from hdlr.diagrams.crane_station import set_crane_configuration
    from hdlr.diagrams.vision_station import add_vision_station
    from hdlr.experiments.simulate import initial_configuration

    builder = DiagramBuilder()
    vision = add_vision_station(builder, scenario, odometry_camera=False)
    context = builder.Build().CreateDefaultContext()
    set_crane_configuration(vision.control.station, context, initial_configuration(scenario, vision.control.station))
    camera = vision.camera
    return vision, camera.label_image_output_port().Eval(camera.GetMyContextFromRoot(context)).data[:, :, 0]


def test_the_closed_loops_scene_in_the_unseen_family():
    """Seed 5 draws the hard light and a cable: the cable hides a strip of the slab in the first view
    (the same slab, the same view as the training family's scene of that seed)."""
    from hdlr.diagrams.calibration_diagram import unseen_odometry_texture
    from hdlr.scenario import load_scenario
    from hdlr.scenario.vision import OdometrySceneConfig

    train, train_labels = _initial_view_labels(load_scenario(data="random_seed: 5"))
    unseen, unseen_labels = _initial_view_labels(load_scenario(data=["random_seed: 5", "scene: {appearance: unseen}"]))
    assert train.scene.appearance is None
    assert unseen.scene.appearance.lighting == "hard" and [o.shape for o in unseen.scene.appearance.occluders] == [
        "cable"]
    slab_train, slab_unseen = train_labels == 2, unseen_labels == 2
    assert slab_train.sum() > 20000
    assert not np.any(slab_unseen & ~slab_train)  # the same slab, where it is not hidden
    assert 0.005 < 1 - slab_unseen.sum() / slab_train.sum() < 0.2  # a thin cable across it
    np.testing.assert_array_equal(unseen_labels == 1, train_labels == 1)  # the peg is never hidden
    # The odometry's posters in the unseen family: photographic-like, not the training blobs.
    path = unseen_odometry_texture(OdometrySceneConfig(texture_size=128), 0, ["dead_leaves"])
    assert "unseen_" in path and path.endswith(".png")
