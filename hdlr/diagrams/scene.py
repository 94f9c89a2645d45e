"""The work cell: floor, background walls, lights, the slab in the workspace, the held peg.

World frame W: the crane base at the origin, z up, the crane faces +x. The
camera works about 4-5 m from the base at about 1.5 m height, looking roughly
along +x; the slab stands upright 0.6-1.5 m in front of it, its front face
towards the camera.

The peg is held by the wrist: its frame O1 sits at X_FO1 in the wrist flange
frame F (nominal: axis along flange +x, tip 0.75 m in front of the flange
origin) times an unknown per-case mount offset drawn from the scenario seed.

The rendered slab and peg are the manufactured objects, not the CAD: given a tolerance
generator, `add_scene` draws this case's hole offsets and peg size deviation
(`ObjectsConfig.hole_position_tolerance_m`, `peg_size_tolerance_m`) and renders meshes made
from them. Perception keeps the CAD; the evaluation reads the truth from `SceneObjects`.
"""

import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from hdlr.diagrams.render_engines import make_render_engine
from hdlr.models.objects import (
    PEG_OBJ_ID,
    PEG_OBJ_PATH,
    SLAB_OBJ_ID,
    SLAB_OBJ_PATH,
    ManufacturingDeviation,
    PegGeometry,
    SlabGeometry,
    hole_frames,
    sample_manufacturing_deviation,
)
from hdlr.models.objects.make_objects import manufactured_obj_paths
from hdlr.perception.appearance import UNSEEN, Appearance, LightSpec, MaterialSpec, ShapeSpec, draw_unseen_appearance
from hdlr.perception.gltf_mesh import PbrMaterial, box_mesh, content_name, read_obj, write_gltf
from hdlr.perception.occluders import loop_occluder_pose
from hdlr.perception.textures import write_texture
from hdlr.scenario.vision import ObjectsConfig, SceneConfig

# Where the closed loop's unseen-family textures and glTF files go (named by content, written once).
LOOP_ASSET_DIR = Path(tempfile.gettempdir()) / "hdlr_appearance"


@dataclass
class SceneObjects:
    """What `add_scene` added. The `*_true` fields are the manufactured objects as rendered
    (evaluation only: perception uses the CAD)."""

    slab_body: object
    peg_body: object | None
    X_FO1: object | None  # the peg mount actually used (nominal times offset)
    # X_O2Hk of every rendered hole (the CAD's hole_frames() shifted by the manufacturing offsets).
    X_O2Hk_true: list = field(default_factory=hole_frames)
    peg_geometry_true: PegGeometry = field(default_factory=PegGeometry)
    slab_geometry_true: SlabGeometry = field(default_factory=SlabGeometry)
    manufacturing: ManufacturingDeviation = field(default_factory=ManufacturingDeviation)
    appearance: Appearance | None = None  # the unseen family's draw (None: the train room)


def _rgba(values):
    from pydrake.geometry import Rgba

    return Rgba(*values)


def register_visual(
    plant, scene_graph, body, X_BG, shape, name, rgba=None, diffuse_map: str | None = None, label=None,
    perception_rgba="same",
):
    """Registers illustration + perception geometry on a plant body with an explicit render label.

    Drake's MultibodyPlant would label geometry by body index; BOP needs the
    object id, so the geometry goes to SceneGraph directly under the plant's source.
    `perception_rgba` None leaves a mesh's own materials (its MTL) to the renderer.
    Returns the GeometryId.
    """
    from pydrake.geometry import GeometryInstance, IllustrationProperties, PerceptionProperties, RenderLabel

    frame_id = plant.GetBodyFrameIdOrThrow(body.index())
    geometry_id = scene_graph.RegisterGeometry(plant.get_source_id(), frame_id, GeometryInstance(X_BG, shape, name))
    rgba = rgba if rgba is not None else [0.8, 0.8, 0.8, 1.0]
    illustration = IllustrationProperties()
    illustration.AddProperty("phong", "diffuse", _rgba(rgba))
    scene_graph.AssignRole(plant.get_source_id(), geometry_id, illustration)
    perception = PerceptionProperties()
    perception_rgba = rgba if isinstance(perception_rgba, str) else perception_rgba
    if perception_rgba is not None:
        perception.AddProperty("phong", "diffuse", _rgba(perception_rgba))
    if diffuse_map is not None:
        perception.AddProperty("phong", "diffuse_map", str(diffuse_map))
    perception.AddProperty("label", "id", label if label is not None else RenderLabel.kDontCare)
    scene_graph.AssignRole(plant.get_source_id(), geometry_id, perception)
    return geometry_id


def scene_lights(config: SceneConfig) -> list[LightSpec]:
    """The room's lights: the world point lights of `config` and the camera headlight."""
    positions = np.asarray(config.light_positions, dtype=float)
    if positions.size % 3:
        raise ValueError("scene: light_positions must hold x, y, z triples")
    lights = [LightSpec("point", "world", intensity=config.light_intensity, position=tuple(p))
              for p in positions.reshape(-1, 3)]
    if config.headlight_intensity > 0:
        lights.append(LightSpec("directional", "camera", intensity=config.headlight_intensity))
    return lights


def add_renderer(scene_graph, config: SceneConfig, engine=None):
    """Adds the render engine `config.renderer` ("vtk" or "gl") under `config.renderer_name`, with
    the room's lights unless an engine is given, once."""
    if not scene_graph.HasRenderer(config.renderer_name):
        scene_graph.AddRenderer(config.renderer_name, engine or make_render_engine(
            config.renderer, config.clear_rgb, scene_lights(config)))


def texture_file(material: MaterialSpec, folder: Path) -> Path | None:
    """The PNG of the material's texture in `folder`, named by its content (written once); None
    without a texture."""
    if material.texture is None:
        return None
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"texture_{content_name(material.texture)}.png"
    if not path.is_file():
        write_texture(path, material.texture)
    return path


def make_appearance_engine(renderer: str, appearance: Appearance):
    """The render engine of an appearance: its clear colour, lights and shadows."""
    return make_render_engine(renderer, appearance.clear_rgb, appearance.lights, appearance.cast_shadows,
                              appearance.shadow_map_size)


def register_material(plant, scene_graph, body, X_BG, shape, name, material: MaterialSpec, folder: Path,
                      label=None, obj_path: Path | None = None):
    """Registers `shape` on `body` with `material`: Phong colour and texture through `register_visual`,
    or a PBR material through a glTF file written into `folder` (of the OBJ at `obj_path`, or of a
    Box `shape`). Files are named by their content (written once). Returns the GeometryId."""
    from pydrake.geometry import Box, GeometryInstance, IllustrationProperties, Mesh, PerceptionProperties, RenderLabel

    texture = texture_file(material, folder)
    if not material.pbr:
        return register_visual(plant, scene_graph, body, X_BG, shape, name, material.rgba,
                               None if texture is None else str(texture), label)
    if obj_path is not None:
        mesh = read_obj(obj_path)
    elif isinstance(shape, Box):
        mesh = box_mesh([shape.width(), shape.depth(), shape.height()])
    else:
        raise ValueError(f"{name}: a PBR material needs a mesh or a box, got {type(shape).__name__}")
    pbr = PbrMaterial(material.rgba, material.metallic, material.roughness, texture and texture.name)
    path = folder / f"{name}_{content_name(*mesh, repr(pbr))}.gltf"
    if not path.is_file():
        write_gltf(path, *mesh, pbr)
    frame_id = plant.GetBodyFrameIdOrThrow(body.index())
    geometry_id = scene_graph.RegisterGeometry(plant.get_source_id(), frame_id,
                                               GeometryInstance(X_BG, Mesh(str(path)), name))
    illustration = IllustrationProperties()
    illustration.AddProperty("phong", "diffuse", _rgba(material.rgba))
    scene_graph.AssignRole(plant.get_source_id(), geometry_id, illustration)
    perception = PerceptionProperties()  # the glTF's own material: no Phong properties beside it
    perception.AddProperty("label", "id", label if label is not None else RenderLabel.kDontCare)
    scene_graph.AssignRole(plant.get_source_id(), geometry_id, perception)
    return geometry_id


def transform_from(p, rpy_deg):
    from pydrake.math import RigidTransform, RollPitchYaw

    return RigidTransform(RollPitchYaw(np.radians(rpy_deg)), np.asarray(p, dtype=float))


def nominal_peg_mount(config: ObjectsConfig):
    """X_FO1 without the unknown offset."""
    return transform_from(config.p_FO1, config.rpy_FO1_deg)


def sample_peg_mount(config: ObjectsConfig, generator: np.random.Generator):
    """X_FO1 = nominal * offset, offset drawn from a Gaussian truncated at 3 std (per case)."""
    from pydrake.math import RigidTransform, RollPitchYaw

    dp = np.clip(generator.standard_normal(3), -3, 3) * config.mount_offset_position_std
    drpy = np.clip(generator.standard_normal(3), -3, 3) * np.radians(config.mount_offset_angle_std_deg)
    return nominal_peg_mount(config) @ RigidTransform(RollPitchYaw(drpy), dp)


def model_instance_named(plant, name):
    """The model instance called `name`, added if missing (each object is its own model)."""
    if plant.HasModelInstanceNamed(name):
        return plant.GetModelInstanceByName(name)
    return plant.AddModelInstance(name)


def add_peg_body(plant, scene_graph, name="peg", rgba=None, obj_path: Path = PEG_OBJ_PATH, diffuse_map=None,
                 material: MaterialSpec | None = None, folder: Path | None = None):
    """A peg body (mass 0.35 kg, PLA) with its mesh in O1 and render label PEG_OBJ_ID; `material`
    (files in `folder`) replaces rgba / diffuse_map."""
    from pydrake.geometry import Mesh, RenderLabel
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    # PLA cylinder: centre of mass half way along the body, i.e. at z = -length/2 in O1.
    mass, radius, length = 0.35, 0.02, 0.28
    inertia = SpatialInertia(
        mass, [0, 0, -length / 2],
        UnitInertia.SolidCylinder(radius, length, [0, 0, 1]).ShiftFromCenterOfMass([0, 0, length / 2]),
    )
    body = plant.AddRigidBody(name, model_instance_named(plant, name), inertia)
    from pydrake.math import RigidTransform

    if material is not None:
        register_material(plant, scene_graph, body, RigidTransform(), Mesh(str(obj_path)), name, material, folder,
                          RenderLabel(PEG_OBJ_ID), obj_path)
        return body
    register_visual(plant, scene_graph, body, RigidTransform(), Mesh(str(obj_path)), name,
                    rgba or [0.85, 0.85, 0.80, 1.0], diffuse_map, RenderLabel(PEG_OBJ_ID),
                    perception_rgba="same" if rgba is not None or diffuse_map is not None else None)
    return body


def add_slab_body(plant, scene_graph, name="slab", rgba=None, obj_path: Path = SLAB_OBJ_PATH, diffuse_map=None,
                  material: MaterialSpec | None = None, folder: Path | None = None):
    """A slab body (aluminium, 6 kg) with its mesh in O2 and render label SLAB_OBJ_ID; `material`
    (files in `folder`) replaces rgba / diffuse_map."""
    from pydrake.geometry import Mesh, RenderLabel
    from pydrake.math import RigidTransform
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    slab = SlabGeometry()
    mass = 2700.0 * slab.width * slab.height * slab.thickness
    inertia = SpatialInertia(
        mass, [0, 0, slab.thickness / 2],
        UnitInertia.SolidBox(slab.width, slab.height, slab.thickness)
        .ShiftFromCenterOfMass([0, 0, -slab.thickness / 2]),
    )
    body = plant.AddRigidBody(name, model_instance_named(plant, name), inertia)
    if material is not None:
        register_material(plant, scene_graph, body, RigidTransform(), Mesh(str(obj_path)), name, material, folder,
                          RenderLabel(SLAB_OBJ_ID), obj_path)
        return body
    register_visual(plant, scene_graph, body, RigidTransform(), Mesh(str(obj_path)), name,
                    rgba or [0.70, 0.72, 0.75, 1.0], diffuse_map, RenderLabel(SLAB_OBJ_ID),
                    perception_rgba="same" if rgba is not None or diffuse_map is not None else None)
    return body


def weld_peg(plant, scene_graph, parent_frame, X_PO1, name="peg", obj_path: Path = PEG_OBJ_PATH,
             material: MaterialSpec | None = None, folder: Path | None = None):
    """Adds the peg and welds O1 at X_PO1 in parent_frame (e.g. the crane's `wrist_flange`)."""
    body = add_peg_body(plant, scene_graph, name, obj_path=obj_path, material=material, folder=folder)
    plant.WeldFrames(parent_frame, body.body_frame(), X_PO1)
    return body


def add_room(plant, scene_graph, config: SceneConfig, floor_map=None, wall_map=None):
    """Floor (top at z=0) and three background walls, attached to the world."""
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform

    world = plant.world_body()
    t = 0.1
    h = config.wall_height
    register_visual(plant, scene_graph, world, RigidTransform([config.floor_centre_x, 0, -t / 2]),
                    Box(config.floor_size, config.floor_size, t), "floor", config.floor_rgba, floor_map)
    register_visual(plant, scene_graph, world, RigidTransform([config.back_wall_x + t / 2, 0, h / 2]),
                    Box(t, 2 * config.side_wall_y, h), "back_wall", config.wall_rgba, wall_map)
    length = config.back_wall_x
    for side in (-1, 1):
        register_visual(plant, scene_graph, world,
                        RigidTransform([config.back_wall_x / 2, side * (config.side_wall_y + t / 2), h / 2]),
                        Box(length, t, h), f"side_wall_{'left' if side > 0 else 'right'}", config.wall_rgba, wall_map)


def add_occluder(plant, scene_graph, body, spec: ShapeSpec, X_BG, folder: Path, name: str):
    """An occluder of the unseen family (a "cable" Cylinder or a "plate" Box) on `body`, unlabelled."""
    from pydrake.geometry import Box, Cylinder

    size = np.asarray(spec.size, float)
    shape = Cylinder(size[0], size[1]) if spec.shape == "cable" else Box(*size)
    return register_material(plant, scene_graph, body, X_BG, shape, name, spec.material, folder)


def add_slab_stand(plant, scene_graph, slab_body, height, name="slab_stand"):
    """A post of `height` metres hanging from the slab's lower edge (to the floor), on slab_body."""
    from pydrake.geometry import Box
    from pydrake.math import RigidTransform

    slab = SlabGeometry()
    height = max(height, 0.05)
    # O2 +y points down on an upright slab; the post sits behind the front face.
    p_O2post = [0.0, slab.height / 2 + height / 2, slab.thickness / 2]
    register_visual(plant, scene_graph, slab_body, RigidTransform(p_O2post), Box(0.08, height, 0.08), name,
                    [0.2, 0.2, 0.22, 1.0])


def manufactured_objects(config: ObjectsConfig, tolerance_generator: np.random.Generator | None
                         ) -> ManufacturingDeviation:
    """This case's deviation of the slab and peg from CAD; the exact CAD without a generator."""
    if tolerance_generator is None:
        return ManufacturingDeviation()
    return sample_manufacturing_deviation(tolerance_generator, config.hole_position_tolerance_m,
                                          config.peg_size_tolerance_m)


def add_scene(builder, plant, scene_graph, config: SceneConfig, peg_parent_frame=None, generator=None,
              slab_mount=None, tolerance_generator=None, appearance_generator=None):
    """Adds the renderer, room, slab (welded to the world at X_WO2) and, if given a frame, the peg.

    `slab_mount(plant, slab_body, X_WO2)`, if given, mounts the slab instead of the weld (the
    slab-bump fault's joint, hdlr.diagrams.faults.slab_mount).
    Call before plant.Finalize(). The peg mount is the nominal X_FO1 times an
    offset drawn from `generator` (np.random.Generator; no offset without one). The slab's
    holes and the peg's size deviate from CAD by the manufacturing tolerance drawn from
    `tolerance_generator` (exact CAD without one). With `config.appearance` "unseen", the lights,
    room textures, the objects' materials and the occluders are drawn from `appearance_generator`
    (hdlr.perception.appearance; files in LOOP_ASSET_DIR).
    Returns SceneObjects.
    """
    del builder  # everything added here lives in the plant / scene graph
    appearance = None
    if config.appearance == UNSEEN:
        appearance = draw_unseen_appearance(config.unseen_appearance, appearance_generator or np.random.default_rng(0),
                                            tool_holder=False)
        add_renderer(scene_graph, config, make_appearance_engine(config.renderer, appearance))
        floor, wall = (str(texture_file(m, LOOP_ASSET_DIR)) for m in (appearance.floor, appearance.wall))
        add_room(plant, scene_graph, replace(config, floor_rgba=[1.0] * 4, wall_rgba=[1.0] * 4), floor, wall)
    else:
        add_renderer(scene_graph, config)
        add_room(plant, scene_graph, config)
    objects = config.objects
    manufacturing = manufactured_objects(objects, tolerance_generator)
    peg_obj, slab_obj = manufactured_obj_paths(manufacturing)
    X_WO2 = transform_from(objects.p_WO2, objects.rpy_WO2_deg)
    slab_body = add_slab_body(plant, scene_graph, obj_path=slab_obj, material=appearance and appearance.slab,
                              folder=LOOP_ASSET_DIR)
    if slab_mount is None:
        plant.WeldFrames(plant.world_frame(), slab_body.body_frame(), X_WO2)
    else:
        slab_mount(plant, slab_body, X_WO2)
    if objects.slab_stand:
        add_slab_stand(plant, scene_graph, slab_body, X_WO2.translation()[2] - SlabGeometry().height / 2)
    for k, spec in enumerate(appearance.occluders if appearance is not None else []):
        add_occluder(plant, scene_graph, slab_body, spec, loop_occluder_pose(spec, appearance_generator),
                     LOOP_ASSET_DIR, f"occluder_{spec.shape}_{k}")
    peg_body, X_FO1 = None, None
    if peg_parent_frame is not None:
        X_FO1 = sample_peg_mount(objects, generator) if generator is not None else nominal_peg_mount(objects)
        peg_body = weld_peg(plant, scene_graph, peg_parent_frame, X_FO1, obj_path=peg_obj,
                            material=appearance and appearance.peg, folder=LOOP_ASSET_DIR)
    slab_true = manufacturing.slab()
    return SceneObjects(slab_body=slab_body, peg_body=peg_body, X_FO1=X_FO1,
                        X_O2Hk_true=hole_frames(slab_true), peg_geometry_true=manufacturing.peg(),
                        slab_geometry_true=slab_true, manufacturing=manufacturing, appearance=appearance)
