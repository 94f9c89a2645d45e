"""The dataset's render scene: one randomised setting of the room, its lights and materials, the
slab, the peg with a stand-in of the tool holder and the distractors, seen by a free-floating
camera (no crane is simulated: the camera body is placed directly).

`make_render_scene` builds a fresh diagram per setting, drawing its appearance (lights, textures,
materials, distractor shapes and, in the unseen family, occluders; hdlr.perception.appearance) from
the chunk's generator; `RenderScene.render` places the bodies and returns Drake's colour, depth and
label images, rendered by RenderEngineVtk or RenderEngineGl (`DatasetConfig.renderer`). The poses
come from hdlr.perception.pose_sampling.
The scene renders with `render_camera`: the true camera extended by the margin its lens needs
(hdlr.perception.dataset_noise.DatasetCamera), which the sensor model then turns into the image.
"""

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hdlr.diagrams.camera import add_rgbd_sensor
from hdlr.diagrams.scene import (
    add_occluder,
    add_peg_body,
    add_renderer,
    add_room,
    add_slab_body,
    add_slab_stand,
    make_appearance_engine,
    model_instance_named,
    register_material,
    register_visual,
    texture_file,
)
from hdlr.models.objects import PEG_OBJ_ID, PEG_OBJ_PATH, SLAB_OBJ_ID, SLAB_OBJ_PATH, PegGeometry
from hdlr.perception.appearance import Appearance, draw_appearance
from hdlr.perception.dataset_config import DatasetConfig
from hdlr.perception.pose_sampling import X_FC
from hdlr.scenario.vision import CameraConfig, SceneConfig, camera_config_for_size


def dataset_camera(config: DatasetConfig) -> CameraConfig:
    """The camera of the dataset's images: the AE470-like stream of that size (rendered by
    `config.renderer`; the renderer is named after its kind)."""
    camera = camera_config_for_size(config.width, config.height)
    camera.renderer_name = config.renderer
    camera.validate()
    return camera


def render_camera(camera: CameraConfig, render_size, K_render) -> CameraConfig:
    """The pinhole camera the scene renders with: `camera` grown to render_size = (width, height),
    its principal point that of K_render (the true camera's, shifted by the lens margin)."""
    width, height = (int(v) for v in render_size)
    render = replace(camera, width=width, height=height, cx=float(K_render[0, 2]), cy=float(K_render[1, 2]))
    render.validate()
    return render


def bare_object_meshes(folder: Path) -> dict:
    """{obj_id: OBJ path} of the peg and the slab written into `folder` without their material
    libraries, so Drake uses the perception properties' randomised material."""
    paths = {}
    for obj_id, src, name in ((PEG_OBJ_ID, PEG_OBJ_PATH, "peg.obj"), (SLAB_OBJ_ID, SLAB_OBJ_PATH, "slab.obj")):
        lines = [line for line in Path(src).read_text().splitlines() if not line.startswith(("mtllib", "usemtl"))]
        paths[obj_id] = Path(folder) / name
        paths[obj_id].write_text("\n".join(lines) + "\n")
    return paths


@dataclass
class RenderScene:
    """What `make_render_scene` built: the diagram, its context and the bodies a frame places."""

    diagram: object
    context: object
    plant: object
    sensor: object  # the RgbdSensor
    camera_body: object
    peg_body: object
    slab_body: object
    distractor_bodies: list
    appearance: Appearance | None = None  # what the setting drew
    occluder_bodies: list = field(default_factory=list)  # one per appearance.occluders

    def render(self, X_WC, X_WO2, X_CO1, X_WD: list, X_WG: list = ()):
        """(rgb (H, W, 3) uint8, depth (H, W) float32 metres, label (H, W)) with the camera at
        X_WC, the slab at X_WO2, the peg at X_CO1 in the camera, distractor k at X_WD[k] and
        occluder k at X_WG[k]."""
        plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.plant.SetFreeBodyPose(plant_context, self.camera_body, X_WC)
        self.plant.SetFreeBodyPose(plant_context, self.slab_body, X_WO2)
        self.plant.SetFreeBodyPose(plant_context, self.peg_body, X_WC @ X_CO1)
        for body, X in zip(self.distractor_bodies, X_WD, strict=True):
            self.plant.SetFreeBodyPose(plant_context, body, X)
        for body, X in zip(self.occluder_bodies, X_WG, strict=True):
            self.plant.SetFreeBodyPose(plant_context, body, X)
        sensor_context = self.sensor.GetMyContextFromRoot(self.context)
        rgb = np.array(self.sensor.color_image_output_port().Eval(sensor_context).data[:, :, :3])
        depth = np.array(self.sensor.depth_image_32F_output_port().Eval(sensor_context).data[:, :, 0])
        label = np.array(self.sensor.label_image_output_port().Eval(sensor_context).data[:, :, 0])
        return rgb, depth, label


def make_render_scene(config: DatasetConfig, camera: CameraConfig, generator: np.random.Generator,
                      texture_dir: Path, tag: str, obj_paths: dict) -> RenderScene:
    """A fresh diagram with one setting's lights, textures, materials, distractors and occluders:
    an appearance of `config.appearance` (hdlr.perception.appearance) drawn from `generator`,
    rendered by `config.renderer`.

    Textures (and glTF files) are written to `texture_dir`, named by their content; `obj_paths` are
    the meshes of `bare_object_meshes`. `tag` names nothing any more (kept for callers).
    """
    from pydrake.geometry import Box, Cylinder, Sphere
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    del tag
    appearance = draw_appearance(config.appearance, generator, config)
    scene = SceneConfig(renderer=config.renderer)
    scene.renderer_name = camera.renderer_name
    engine = make_appearance_engine(config.renderer, appearance)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    add_renderer(scene_graph, scene, engine)
    scene.floor_rgba = [1.0, 1.0, 1.0, 1.0]
    scene.wall_rgba = [1.0, 1.0, 1.0, 1.0]
    floor_map, wall_map = (str(texture_file(m, texture_dir)) for m in (appearance.floor, appearance.wall))
    add_room(plant, scene_graph, scene, floor_map, wall_map)

    peg_body = add_peg_body(plant, scene_graph, obj_path=obj_paths[PEG_OBJ_ID], material=appearance.peg,
                            folder=texture_dir)
    slab_body = add_slab_body(plant, scene_graph, obj_path=obj_paths[SLAB_OBJ_ID], material=appearance.slab,
                              folder=texture_dir)
    add_slab_stand(plant, scene_graph, slab_body, 3.0)  # reaches below the floor for any slab height

    inertia = SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1)
    camera_body = plant.AddRigidBody("camera", model_instance_named(plant, "camera"), inertia)
    if config.tool_holder:
        # Stand-in of the wrist flange and tool holder, rigid with the camera (both on the flange).
        X_CF = X_FC(config).inverse()
        back = config.p_FO1[0] - PegGeometry().length
        register_visual(plant, scene_graph, camera_body, X_CF @ RigidTransform([back / 2 - 0.005, 0, 0]),
                        Box(back - 0.01, 0.05, 0.05), "tool_holder", appearance.tool_holder_rgba)
        X_CG = X_CF @ RigidTransform(RotationMatrix.MakeYRotation(np.pi / 2), [0.03, 0, 0])  # disc axis: flange x
        register_visual(plant, scene_graph, camera_body, X_CG, Cylinder(0.12, 0.06), "wrist_flange",
                        appearance.flange_rgba)
    distractor_bodies = []
    for k, spec in enumerate(appearance.distractors):
        body = plant.AddRigidBody(f"distractor_{k}", model_instance_named(plant, f"distractor_{k}"), inertia)
        size = spec.size
        shape = (Box(*size) if spec.shape == "box" else Sphere(size[0] / 2) if spec.shape == "sphere"
                 else Cylinder(size[0] / 2, size[1]))
        register_material(plant, scene_graph, body, RigidTransform(), shape, f"distractor_{k}", spec.material,
                          texture_dir)
        distractor_bodies.append(body)
    occluder_bodies = []
    for k, spec in enumerate(appearance.occluders):
        body = plant.AddRigidBody(f"occluder_{k}", model_instance_named(plant, f"occluder_{k}"), inertia)
        add_occluder(plant, scene_graph, body, spec, RigidTransform(), texture_dir, f"occluder_{spec.shape}_{k}")
        occluder_bodies.append(body)
    plant.Finalize()
    sensor = add_rgbd_sensor(builder, scene_graph, plant.GetBodyFrameIdOrThrow(camera_body.index()), RigidTransform(),
                             camera)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    return RenderScene(diagram, context, plant, sensor, camera_body, peg_body, slab_body, distractor_bodies,
                       appearance, occluder_bodies)
