"""Synthetic BOP-format training data rendered with Drake, with domain randomization.

The scene is the application's: the camera (C, the crane's TCP frame) with the
peg held in front of it by a stand-in of the wrist's tool holder, and the slab
standing upright 0.6-1.5 m away in a room with randomised walls, floor,
lights, materials and distractors. No crane is simulated: the camera is a free
body placed directly. Each chunk (one BOP scene folder) is drawn from its own
generator seeded with (seed, chunk index), so any chunk can be rendered again,
by any worker, with the same result.

Masks: `mask_visib` is the object's pixels in Drake's label image of the full
scene; `mask` is the full silhouette, rasterised from the model at its
ground-truth pose (united with `mask_visib`); px_count_all counts the
silhouette beyond the image border too, as BOP does.
"""

import hashlib
import math
import os
import shutil
import sys
import tempfile
import time
import traceback
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from hdlr.models.objects import (
    BOP_MODELS_DIR,
    PEG_OBJ_ID,
    PEG_OBJ_PATH,
    SLAB_OBJ_ID,
    SLAB_OBJ_PATH,
    PegGeometry,
    SlabGeometry,
)
from hdlr.perception import bop

DONE_MARKER = "chunk_done.json"
CONFIG_FILE = "dataset_config.json"


@dataclass
class DatasetConfig:
    """What to render and how widely to randomise it (metres and degrees)."""

    # Number of images and the seed that fixes all of them.
    images: int = 1000
    seed: int = 0
    # Image size; 1280x720 and 640x480 use the AE470-like streams of hdlr.diagrams.camera.
    width: int = 1280
    height: int = 720
    # Images per chunk (one BOP scene folder, one task for a worker).
    images_per_chunk: int = 50
    # Lights, textures, materials and distractors are re-drawn every this many images.
    images_per_setting: int = 20
    # BOP depth scale: depth_mm = png_value * depth_scale (0.1 -> up to 6.5 m).
    depth_scale: float = 0.1
    # Camera-to-slab distance (front-face centre), the paper's setup: 0.6-1.5 m.
    slab_distance_min: float = 0.6
    slab_distance_max: float = 1.5
    # Slab yaw about the vertical and tilt about its horizontal axes (upright, roughly facing).
    slab_yaw_max_deg: float = 30.0
    slab_tilt_max_deg: float = 5.0
    # Slab centre height above the floor.
    slab_height_min: float = 0.9
    slab_height_max: float = 1.7
    # Direction from the camera to the slab: azimuth about the slab normal, and elevation
    # (positive: camera above the slab, looking down).
    view_azimuth_max_deg: float = 30.0
    view_elevation_min_deg: float = -10.0
    view_elevation_max_deg: float = 30.0
    # The optical axis aims at the slab centre plus a random offset of up to this (m).
    aim_offset_max: float = 0.25
    # Camera roll about its optical axis.
    camera_roll_max_deg: float = 8.0
    # Largest angle between the optical axis and the slab normal (consistency with the checks).
    view_angle_max_deg: float = 50.0
    # Camera mount on the wrist flange F: X_FC (must match the crane model's tcp frame).
    p_FC: list[float] = field(default_factory=lambda: [0.30, 0.0, 0.15])
    # Camera pitch down about the flange y axis.
    camera_pitch_down_deg: float = 12.0
    # Nominal peg mount X_FO1 (as ObjectsConfig) and the dataset's wider mount range:
    p_FO1: list[float] = field(default_factory=lambda: [0.75, 0.0, 0.0])
    # uniform per-axis position offset in O1 ...
    mount_position_range: float = 0.02
    # ... and uniform tilt of the peg axis (degrees); the spin about the axis is free.
    mount_angle_range_deg: float = 5.0
    # Render the stand-in of the tool holder (box from the flange to the peg's back face).
    tool_holder: bool = True
    # Lights per setting (plus a dim headlight), and their intensity range; each light
    # costs render time (about +15 ms per light at 640x480 on CPU).
    light_count_min: int = 1
    light_count_max: int = 3
    light_intensity_min: float = 0.3
    light_intensity_max: float = 1.2
    # Distractor objects per setting (boxes, spheres, cylinders): 0..distractors_max.
    distractors_max: int = 3
    # Probability that an object gets a brushed-metal texture rather than a plain colour.
    metal_texture_probability: float = 0.7
    # Colour noise (0-255 levels, uniform integer noise of about this std) drawn uniformly in [0, rgb_noise_std_max] per image.
    rgb_noise_std_max: float = 4.0
    # Probability that an image gets the stereo depth noise of CameraConfig.
    depth_noise_probability: float = 0.5
    # Pose samples tried per image before the constraints are declared impossible.
    max_pose_tries: int = 200
    # Approach views, as the crane sees them while aligning positions: this fraction of the
    # images puts the slab right behind the peg, its normal along the peg axis (within
    # approach_tilt_max_deg), the peg tip approach_standoff_min..max in front of a random
    # hole, offset sideways by up to approach_lateral_max (m) and rolled by up to
    # camera_roll_max_deg. The rest are free views of the slab at slab_distance_min..max.
    approach_probability: float = 0.35
    approach_standoff_min: float = 0.005
    approach_standoff_max: float = 0.25
    approach_lateral_max: float = 0.04
    approach_tilt_max_deg: float = 6.0

    def validate(self):
        def need(condition, message):
            if not condition:
                raise ValueError(f"{message}")

        need(isinstance(self.images, int) and self.images > 0, f"images must be a positive integer, got {self.images}")
        need(self.width >= 16 and self.height >= 16, f"image size {self.width}x{self.height} is too small")
        need(self.images_per_chunk > 0 and self.images_per_setting > 0, "images_per_chunk and images_per_setting must be > 0")
        need(0 < self.depth_scale, "depth_scale must be > 0")
        need(0 < self.slab_distance_min <= self.slab_distance_max, "need 0 < slab_distance_min <= slab_distance_max")
        need(self.slab_distance_min > self.p_FO1[0] - self.p_FC[0],
             "slab_distance_min must exceed the peg tip's distance from the camera (the peg would pierce the slab)")
        need(0 <= self.slab_yaw_max_deg < 90 and 0 <= self.slab_tilt_max_deg < 45, "slab yaw must be in [0, 90), tilt in [0, 45)")
        need(self.slab_height_min <= self.slab_height_max and self.slab_height_min > SlabGeometry().height / 2,
             "slab heights must be ordered and keep the slab above the floor")
        need(-89 < self.view_elevation_min_deg <= self.view_elevation_max_deg < 89, "view elevations must be ordered in (-89, 89)")
        need(0 < self.view_angle_max_deg <= 89, "view_angle_max_deg must be in (0, 89]")
        need(1 <= self.light_count_min <= self.light_count_max, "need 1 <= light_count_min <= light_count_max")
        need(0 <= self.light_intensity_min <= self.light_intensity_max, "light intensities must be ordered and >= 0")
        need(self.distractors_max >= 0 and self.rgb_noise_std_max >= 0, "distractors_max and rgb_noise_std_max must be >= 0")
        need(self.max_pose_tries > 0, "max_pose_tries must be > 0")
        need(len(self.p_FC) == 3 and len(self.p_FO1) == 3, "p_FC and p_FO1 need 3 values")
        need(0.0 <= self.approach_probability <= 1.0, "approach_probability must be in [0, 1]")
        need(0.0 < self.approach_standoff_min <= self.approach_standoff_max,
             "need 0 < approach_standoff_min <= approach_standoff_max (the peg may not pierce the slab)")
        need(self.approach_lateral_max >= 0 and 0 <= self.approach_tilt_max_deg < 30,
             "approach_lateral_max must be >= 0 and approach_tilt_max_deg in [0, 30)")

    def chunk_sizes(self) -> list[int]:
        full, rest = divmod(self.images, self.images_per_chunk)
        return [self.images_per_chunk] * full + ([rest] if rest else [])


def camera_config(config: DatasetConfig):
    from hdlr.scenario.vision import camera_config_for_size

    camera = camera_config_for_size(config.width, config.height)
    camera.validate()
    return camera


# ---------------------------------------------------------------- randomization


def _rotation_look_at(z_axis):
    """R_WC whose +z is z_axis and whose +y points as far down (world -z) as possible."""
    from pydrake.math import RotationMatrix

    z = z_axis / np.linalg.norm(z_axis)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return RotationMatrix(np.column_stack([x, y, z]))


def X_FC(config: DatasetConfig):
    """The camera in the flange frame: looking along flange +x, pitched down."""
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    R_F_look = RotationMatrix(RollPitchYaw(np.radians([-90.0, 0.0, -90.0])))
    return RigidTransform(RotationMatrix.MakeYRotation(np.radians(config.camera_pitch_down_deg)) @ R_F_look, config.p_FC)


def sample_X_CO1(config: DatasetConfig, generator: np.random.Generator):
    """Peg pose in the camera frame: nominal mount with the dataset's wider offsets."""
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    R_F_look = RotationMatrix(RollPitchYaw(np.radians([-90.0, 0.0, -90.0])))
    X_FO1_nominal = RigidTransform(R_F_look, config.p_FO1)
    a = np.radians(config.mount_angle_range_deg)
    tilt = RollPitchYaw(generator.uniform(-a, a), generator.uniform(-a, a), generator.uniform(-np.pi, np.pi))
    dp = generator.uniform(-config.mount_position_range, config.mount_position_range, 3)
    return X_FC(config).inverse() @ X_FO1_nominal @ RigidTransform(RotationMatrix(tilt), dp)


def sample_poses(config: DatasetConfig, camera, generator: np.random.Generator, peg_vertices, slab_vertices):
    """(X_WC, X_WO2, X_CO1) within the application's constraints, by rejection sampling.

    Raises ValueError when no sample satisfies the constraints in max_pose_tries tries.
    """
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    K = camera.K()
    R_W_look = RotationMatrix(RollPitchYaw(np.radians([-90.0, 0.0, -90.0])))
    # Drawn once per image (not per try) so the fraction of approach views is exact in law.
    approach = config.approach_probability > 0 and generator.random() < config.approach_probability
    for _ in range(config.max_pose_tries):
        if approach:
            sample = _sample_approach(config, generator, R_W_look)
            if sample is not None:
                return sample
            continue
        yaw = np.radians(generator.uniform(-config.slab_yaw_max_deg, config.slab_yaw_max_deg))
        tilt = np.radians(config.slab_tilt_max_deg)
        R_tilt = RotationMatrix(RollPitchYaw(generator.uniform(-tilt, tilt), generator.uniform(-tilt, tilt), 0.0))
        R_WO2 = RotationMatrix.MakeZRotation(yaw) @ R_W_look @ R_tilt
        p_WO2 = np.array([5.5 + generator.uniform(-0.3, 0.3), generator.uniform(-0.4, 0.4),
                          generator.uniform(config.slab_height_min, config.slab_height_max)])
        X_WO2 = RigidTransform(R_WO2, p_WO2)
        # Camera on the front side of the slab: direction rotated from the slab's -z (its outward normal).
        d = generator.uniform(config.slab_distance_min, config.slab_distance_max)
        azimuth = np.radians(generator.uniform(-config.view_azimuth_max_deg, config.view_azimuth_max_deg))
        elevation = np.radians(generator.uniform(config.view_elevation_min_deg, config.view_elevation_max_deg))
        heading = math.atan2(-R_WO2.col(2)[1], -R_WO2.col(2)[0]) + azimuth
        u = np.array([math.cos(elevation) * math.cos(heading), math.cos(elevation) * math.sin(heading), math.sin(elevation)])
        p_WC = p_WO2 + d * u
        if not 0.3 < p_WC[2] < 3.5:
            continue
        aim = p_WO2 + R_WO2 @ np.array([*generator.uniform(-config.aim_offset_max, config.aim_offset_max, 2), 0.0])
        roll = np.radians(generator.uniform(-config.camera_roll_max_deg, config.camera_roll_max_deg))
        R_WC = _rotation_look_at(aim - p_WC) @ RotationMatrix.MakeZRotation(roll)
        X_WC = RigidTransform(R_WC, p_WC)
        # The slab faces the camera within the allowed angle (its normal is -z_O2).
        cos_view = float(np.dot(R_WC.col(2), R_WO2.col(2)))
        if cos_view < math.cos(np.radians(config.view_angle_max_deg)):
            continue
        X_CO2 = X_WC.inverse() @ X_WO2
        X_CO1 = sample_X_CO1(config, generator)
        # Both objects in front of the near plane; the slab's centre inside the image.
        p_C_slab = slab_vertices @ X_CO2.rotation().matrix().T + X_CO2.translation()
        p_C_peg = peg_vertices @ X_CO1.rotation().matrix().T + X_CO1.translation()
        if p_C_slab[:, 2].min() < 0.3 or p_C_peg[:, 2].min() < camera.clipping_near + 0.02:
            continue
        # The peg stays in front of the slab (it may not pierce it).
        if p_C_peg[:, 2].max() >= p_C_slab[:, 2].min():
            continue
        centre = K @ X_CO2.translation()
        u_px, v_px = centre[:2] / centre[2]
        if not (0 <= u_px < camera.width and 0 <= v_px < camera.height):
            continue
        return X_WC, X_WO2, X_CO1
    raise ValueError(
        f"dataset: no camera/slab pose satisfies the constraints in {config.max_pose_tries} tries; "
        "widen the distance, angle or elevation ranges"
    )


def _sample_approach(config: DatasetConfig, generator: np.random.Generator, R_W_look):
    """(X_WC, X_WO2, X_CO1) of an approach view, or None when this draw breaks a constraint.

    The slab pose follows from the peg's: X_O2O1 = X_O2Hk · X_HkO1 with the tip standing off
    the face and tilted a little; the slab is placed upright in the room and the camera
    follows from X_WC = X_WO2 · X_CO2⁻¹.
    """
    from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

    from hdlr.models.objects import hole_frames

    X_CO1 = sample_X_CO1(config, generator)
    holes = hole_frames()
    X_O2Hk = holes[int(generator.integers(len(holes)))]
    tilt = np.radians(config.approach_tilt_max_deg)
    standoff = generator.uniform(config.approach_standoff_min, config.approach_standoff_max)
    lateral = generator.uniform(-config.approach_lateral_max, config.approach_lateral_max, 2)
    R_HkO1 = RotationMatrix(RollPitchYaw(*generator.uniform(-tilt, tilt, 2), 0.0))
    X_HkO1 = RigidTransform(R_HkO1, [lateral[0], lateral[1], -standoff])
    X_CO2_raw = X_CO1 @ (X_O2Hk @ X_HkO1).inverse()
    # The peg spins freely about its axis: choose the spin that shows the slab upright in the
    # image (its +y along the camera's +y, as after the orientation alignment), then roll.
    z = X_CO2_raw.rotation().col(2)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 0.3:
        return None
    x /= np.linalg.norm(x)
    upright = RotationMatrix(np.column_stack([x, np.cross(z, x), z]))
    roll = np.radians(generator.uniform(-config.camera_roll_max_deg, config.camera_roll_max_deg))
    R_spin = X_CO2_raw.rotation().inverse() @ upright @ RotationMatrix.MakeZRotation(roll)
    # Spinning O2 about its own z through the hole keeps the peg-to-hole geometry.
    p_Hk = X_CO2_raw @ X_O2Hk.translation()
    R_CO2 = X_CO2_raw.rotation() @ R_spin
    X_CO2 = RigidTransform(R_CO2, p_Hk - R_CO2 @ X_O2Hk.translation())
    # The slab upright in the room, the camera where the crane would hold it.
    yaw = np.radians(generator.uniform(-config.slab_yaw_max_deg, config.slab_yaw_max_deg))
    slab_tilt = np.radians(config.slab_tilt_max_deg)
    R_WO2 = RotationMatrix.MakeZRotation(yaw) @ R_W_look @ RotationMatrix(
        RollPitchYaw(*generator.uniform(-slab_tilt, slab_tilt, 2), 0.0))
    p_WO2 = np.array([5.5 + generator.uniform(-0.3, 0.3), generator.uniform(-0.4, 0.4),
                      generator.uniform(config.slab_height_min, config.slab_height_max)])
    X_WO2 = RigidTransform(R_WO2, p_WO2)
    X_WC = X_WO2 @ X_CO2.inverse()
    if not 0.3 < X_WC.translation()[2] < 3.5:
        return None
    # The camera looks at the slab's front (its normal -z_O2 faces the camera).
    if X_CO2.rotation().col(2)[2] < math.cos(np.radians(config.view_angle_max_deg)):
        return None
    return X_WC, X_WO2, X_CO1


def _smooth_noise(generator, size, scale):
    """Tileable low-frequency noise in [0, 1]."""
    coarse = generator.random((max(size // scale, 2),) * 2).astype(np.float32)
    noise = cv2.resize(np.tile(coarse, (3, 3)), (size * 3, size * 3), interpolation=cv2.INTER_CUBIC)[size:2 * size, size:2 * size]
    noise -= noise.min()
    return noise / max(noise.max(), 1e-6)


def make_background_texture(generator: np.random.Generator, size: int = 256) -> np.ndarray:
    """A procedural RGB texture: noise, stripes, checker or bricks in random colours."""
    kind = generator.integers(4)
    c0, c1 = generator.uniform(0.05, 0.95, 3), generator.uniform(0.05, 0.95, 3)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == 0:
        t = _smooth_noise(generator, size, int(generator.integers(4, 32)))
    elif kind == 1:
        frequency = int(generator.integers(2, 16))
        angle = generator.uniform(0, np.pi)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * frequency * (np.cos(angle) * xx + np.sin(angle) * yy))
    elif kind == 2:
        n = int(generator.integers(2, 12))
        t = ((np.floor(xx * n) + np.floor(yy * n)) % 2).astype(np.float32)
    else:
        rows = int(generator.integers(4, 16))
        row = np.floor(yy * rows)
        brick_x = (xx * rows / 2 + 0.5 * (row % 2)) % 1.0
        mortar = (np.abs((yy * rows) % 1.0 - 0.5) > 0.45) | (np.abs(brick_x - 0.5) > 0.47)
        t = np.where(mortar, 1.0, 0.25 * _smooth_noise(generator, size, 8)).astype(np.float32)
    t = t[..., None]
    image = (1 - t) * c0 + t * c1
    image += generator.normal(0, 0.02, image.shape)
    return (np.clip(image, 0, 1) * 255).astype(np.uint8)


def make_metal_texture(generator: np.random.Generator, size: int = 256) -> np.ndarray:
    """Brushed or cast metal look: streaked noise around a grey / tinted base colour."""
    base = generator.uniform(0.35, 0.9) * (1 + generator.uniform(-0.08, 0.08, 3))
    streaks = cv2.blur(generator.random((size, size)).astype(np.float32), (int(generator.integers(15, 60)), 1))
    spots = _smooth_noise(generator, size, int(generator.integers(8, 48)))
    value = base[None, None, :] * (0.8 + 0.25 * streaks[..., None] + 0.15 * (spots[..., None] - 0.5))
    return (np.clip(value, 0, 1) * 255).astype(np.uint8)


def _write_texture(path: Path, rgb: np.ndarray) -> str:
    # Uncompressed: a temporary file that Drake reads once (zlib took ~6 ms per texture).
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), _PNG_FAST)
    return str(path)


def _bare_obj(src: Path, dst: Path) -> Path:
    """The OBJ without its material library, so Drake uses the perception properties' material."""
    lines = [line for line in src.read_text().splitlines() if not line.startswith(("mtllib", "usemtl"))]
    dst.write_text("\n".join(lines) + "\n")
    return dst


# ---------------------------------------------------------------- rendering one setting


@dataclass
class _Setting:
    diagram: object
    context: object
    plant: object
    sensor: object
    camera_body: object
    peg_body: object
    slab_body: object
    distractor_bodies: list


def _random_rgba(generator, low=0.05, high=0.95):
    return [*generator.uniform(low, high, 3), 1.0]


def _object_material(config, generator, texture_dir, name, plain_rgb_range):
    if generator.random() < config.metal_texture_probability:
        return [1.0, 1.0, 1.0, 1.0], _write_texture(texture_dir / f"{name}.png", make_metal_texture(generator))
    return _random_rgba(generator, *plain_rgb_range), None


def _build_setting(config: DatasetConfig, camera, generator, texture_dir: Path, tag: str, obj_paths) -> _Setting:
    """A fresh diagram with this setting's lights, textures, materials and distractors."""
    from pydrake.geometry import Box, Cylinder, LightParameter, Rgba, Sphere
    from pydrake.math import RigidTransform, RotationMatrix
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import SpatialInertia
    from pydrake.systems.framework import DiagramBuilder

    from hdlr.diagrams.camera import add_rgbd_sensor
    from hdlr.scenario.vision import SceneConfig
    from hdlr.diagrams.scene import (
        add_peg_body, add_renderer, add_room, add_slab_body, add_slab_stand,
        make_render_engine_params, model_instance_named, register_visual,
    )

    scene = SceneConfig()
    scene.renderer_name = camera.renderer_name
    params = make_render_engine_params(scene)
    params.default_clear_color = list(generator.uniform(0.2, 0.9, 3))
    lights = []
    for _ in range(int(generator.integers(config.light_count_min, config.light_count_max + 1))):
        colour = Rgba(*generator.uniform(0.7, 1.0, 3), 1.0)
        intensity = float(generator.uniform(config.light_intensity_min, config.light_intensity_max))
        kind = generator.integers(3)
        if kind == 0:  # room light somewhere above the work area
            position = [generator.uniform(3.0, 7.5), generator.uniform(-3.5, 3.5), generator.uniform(2.0, 3.8)]
            lights.append(LightParameter(type="point", color=colour, position=position, frame="world", intensity=intensity))
        elif kind == 1:  # lamp near the camera (moves with it)
            position = generator.uniform(-0.6, 0.6, 3)
            lights.append(LightParameter(type="point", color=colour, position=position, frame="camera", intensity=intensity))
        else:  # sun-like
            direction = [generator.uniform(-1, 1), generator.uniform(-1, 1), -generator.uniform(0.3, 1.0)]
            lights.append(LightParameter(type="directional", color=colour, direction=direction, frame="world", intensity=intensity))
    # A dim headlight always, so no setting is pitch black.
    lights.append(LightParameter(type="directional", frame="camera", intensity=float(generator.uniform(0.15, 0.5))))
    params.lights = lights

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    add_renderer(scene_graph, scene, params)
    scene.floor_rgba = [1.0, 1.0, 1.0, 1.0]
    scene.wall_rgba = [1.0, 1.0, 1.0, 1.0]
    floor_map = _write_texture(texture_dir / f"{tag}_floor.png", np.tile(make_background_texture(generator), (2, 2, 1)))
    wall_map = _write_texture(texture_dir / f"{tag}_wall.png", make_background_texture(generator))
    add_room(plant, scene_graph, scene, floor_map, wall_map)

    peg_rgba, peg_map = _object_material(config, generator, texture_dir, f"{tag}_peg", (0.05, 0.95))
    slab_rgba, slab_map = _object_material(config, generator, texture_dir, f"{tag}_slab", (0.3, 0.9))
    peg_body = add_peg_body(plant, scene_graph, rgba=peg_rgba, obj_path=obj_paths[PEG_OBJ_ID], diffuse_map=peg_map)
    slab_body = add_slab_body(plant, scene_graph, rgba=slab_rgba, obj_path=obj_paths[SLAB_OBJ_ID], diffuse_map=slab_map)
    add_slab_stand(plant, scene_graph, slab_body, 3.0)  # reaches below the floor for any slab height

    inertia = SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.1, 0.1)
    camera_body = plant.AddRigidBody("camera", model_instance_named(plant, "camera"), inertia)
    if config.tool_holder:
        # Stand-in of the wrist flange and tool holder, rigid with the camera (both on the flange).
        X_CF = X_FC(config).inverse()
        back = config.p_FO1[0] - PegGeometry().length
        register_visual(plant, scene_graph, camera_body, X_CF @ RigidTransform([back / 2 - 0.005, 0, 0]),
                        Box(back - 0.01, 0.05, 0.05), "tool_holder", _random_rgba(generator, 0.05, 0.6))
        register_visual(plant, scene_graph, camera_body, X_CF @ RigidTransform(RotationMatrix.MakeYRotation(np.pi / 2), [0.03, 0, 0]),
            Cylinder(0.12, 0.06), "wrist_flange", _random_rgba(generator, 0.05, 0.6))
    distractor_bodies = []
    for k in range(int(generator.integers(0, config.distractors_max + 1))):
        body = plant.AddRigidBody(f"distractor_{k}", model_instance_named(plant, f"distractor_{k}"), inertia)
        size = generator.uniform(0.05, 0.4, 3)
        shape = [Box(*size), Sphere(size[0] / 2), Cylinder(size[0] / 2, size[1])][int(generator.integers(3))]
        texture = None
        if generator.random() < 0.5:
            texture = _write_texture(texture_dir / f"{tag}_distractor_{k}.png", make_background_texture(generator, 64))
        register_visual(plant, scene_graph, body, RigidTransform(), shape, f"distractor_{k}", _random_rgba(generator), texture)
        distractor_bodies.append(body)
    plant.Finalize()
    sensor = add_rgbd_sensor(builder, scene_graph, plant.GetBodyFrameIdOrThrow(camera_body.index()), RigidTransform(), camera)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    return _Setting(diagram, context, plant, sensor, camera_body, peg_body, slab_body, distractor_bodies)


def _place_distractor(generator, X_WC, X_WO2):
    """Somewhere around the slab: beside, behind or on the floor; occasionally between."""
    from pydrake.math import RigidTransform, RollPitchYaw

    p_WO2 = X_WO2.translation()
    choice = generator.random()
    if choice < 0.15:  # between camera and slab: a partial occluder
        t = generator.uniform(0.5, 0.9)
        p = X_WC.translation() + t * (p_WO2 - X_WC.translation()) + generator.uniform(-0.4, 0.4, 3)
    elif choice < 0.6:
        p = p_WO2 + X_WO2.rotation() @ np.array([generator.uniform(-1.5, 1.5), generator.uniform(-0.5, 0.8), generator.uniform(0.1, 1.5)])
    else:
        p = np.array([generator.uniform(4.0, 7.8), generator.uniform(-3.5, 3.5), generator.uniform(0.1, 0.3)])
    return RigidTransform(RollPitchYaw(generator.uniform(-np.pi, np.pi, 3)), p)


# ---------------------------------------------------------------- one chunk


def _union_bbox(a, b):
    boxes = [box for box in (a, b) if box[2] > 0]
    if not boxes:
        return [-1, -1, -1, -1]
    x0 = min(box[0] for box in boxes)
    y0 = min(box[1] for box in boxes)
    x1 = max(box[0] + box[2] for box in boxes)
    y1 = max(box[1] + box[3] for box in boxes)
    return [x0, y0, x1 - x0, y1 - y0]


def _image_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# Images waiting for the writer thread at most (bounds memory; the render is the slower stage).
_WRITE_QUEUE = 2
# PNG row filtering is most of the cost of writing an uncompressed PNG and buys nothing
# without compression; the decoded images are the same as bop.write_depth / write_mask's.
_PNG_FAST = [cv2.IMWRITE_PNG_COMPRESSION, 0, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
_PNG_BILEVEL_FAST = [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]


def _imwrite(path: Path, image: np.ndarray, params) -> None:
    if not cv2.imwrite(str(path), image, params):
        raise OSError(f"could not write image {path}")


def _encode_depth(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """bop.encode_depth, the same values, with fewer temporary arrays (about 40% of its time)."""
    value = np.array(depth_m, dtype=np.float64)
    value *= 1000.0
    value /= depth_scale
    np.round(value, out=value)
    invalid = ~np.isfinite(value)
    invalid |= value <= 0
    invalid |= value > np.iinfo(np.uint16).max
    value[invalid] = 0
    return value.astype(np.uint16)


@dataclass
class _Frame:
    """One rendered image (noise not yet added), its poses and its noise generator: what `_annotate_and_write` needs."""

    im_id: int
    rgb: np.ndarray
    depth: np.ndarray  # metres, float32
    label: np.ndarray
    X_WC: object
    X_WO2: object
    X_CO1: object
    noise_generator: np.random.Generator


def _rasterize_model(vertices_mm, faces, R_m2c, t_m2c_mm, K, width, height, pad):
    """bop.rasterize_model (4 x 4 supersampling): the same mask in about half the time.

    The triangles are filled with 16 instead of 1, so cv2's area resize of the
    supersampled canvas gives each pixel's covered sub-pixel count exactly (in
    place of numpy's much slower strided block sum).
    """
    s = 4
    p_C = np.asarray(vertices_mm, dtype=np.float64) @ np.asarray(R_m2c).T + np.asarray(t_m2c_mm).reshape(1, 3)
    if np.any(p_C[:, 2] <= 0):
        raise ValueError("model vertices behind the camera")
    uv = (p_C @ np.asarray(K, dtype=np.float64).T)[:, :2] / p_C[:, 2:3]
    x0 = int(np.clip(np.floor(uv[:, 0].min()), -pad, width + pad))
    x1 = int(np.clip(np.ceil(uv[:, 0].max()) + 1, -pad, width + pad))
    y0 = int(np.clip(np.floor(uv[:, 1].min()), -pad, height + pad))
    y1 = int(np.clip(np.ceil(uv[:, 1].max()) + 1, -pad, height + pad))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0), dtype=bool), 0, 0
    uv_sub = (uv - [x0, y0] + 0.5) * s - 0.5
    tri = uv_sub[np.asarray(faces)]
    edge1, edge2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    front = edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0] < 0  # image y points down
    shift = 4  # vertex coordinates in 1/16 sub-pixel
    fixed = np.round(np.clip(tri[front], -1e6, 1e6) * (1 << shift)).astype(np.int32)
    canvas = np.zeros(((y1 - y0) * s, (x1 - x0) * s), dtype=np.uint8)
    for triangle in fixed:
        cv2.fillConvexPoly(canvas, triangle, s * s, lineType=cv2.LINE_8, shift=shift)
    coverage = cv2.resize(canvas, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return coverage * 2 >= s * s, x0, y0


def _add_sensor_noise(config: DatasetConfig, camera, generator: np.random.Generator, rgb: np.ndarray, depth: np.ndarray):
    """(rgb, depth) with this image's colour noise and, with depth_noise_probability, stereo depth noise."""
    from hdlr.diagrams.camera import apply_depth_noise

    rgb_std = generator.uniform(0.0, config.rgb_noise_std_max)
    if rgb_std > 0:
        # Uniform integer noise of the drawn std (cheaper than Gaussian, same second moment).
        half_width = max(int(round(rgb_std * math.sqrt(3.0))), 1)
        noise = generator.integers(-half_width, half_width + 1, rgb.shape, dtype=np.int16)
        noise += rgb  # in place: no temporary images
        rgb = np.clip(noise, 0, 255, out=noise).astype(np.uint8)
    if generator.random() < config.depth_noise_probability:
        depth = apply_depth_noise(depth, camera, generator)
    return rgb, depth


def _annotate_and_write(config: DatasetConfig, camera, models, chunk_dir: Path, frame: _Frame):
    """Adds the sensor noise, writes one image's files and returns
    (scene_camera entry, scene_gt entries, scene_gt_info entries, rgb sha256).

    Draws only from the frame's own noise generator, so it runs on the writer thread
    while the next image renders (cv2 and numpy release the GIL for the heavy parts).
    """
    K = camera.K()
    name = f"{frame.im_id:06d}"
    rgb, depth = _add_sensor_noise(config, camera, frame.noise_generator, frame.rgb, frame.depth)
    rgb_path = chunk_dir / "rgb" / f"{name}.jpg"
    bop.write_rgb(rgb_path, rgb)
    depth_values = _encode_depth(depth, config.depth_scale)
    _imwrite(chunk_dir / "depth" / f"{name}.png", depth_values, _PNG_FAST)
    depth_valid = depth_values > 0
    X_CW = frame.X_WC.inverse()
    camera_entry = {
        "cam_K": [float(v) for v in K.reshape(9)],
        "depth_scale": float(config.depth_scale),
        "cam_R_w2c": [float(v) for v in X_CW.rotation().matrix().reshape(9)],
        "cam_t_w2c": [float(v) * 1000.0 for v in X_CW.translation()],
    }
    pad = max(camera.width, camera.height)
    gts, infos = [], []
    for gt_index, (obj_id, X_CO) in enumerate(((PEG_OBJ_ID, frame.X_CO1), (SLAB_OBJ_ID, X_CW @ frame.X_WO2))):
        R, p = X_CO.rotation().matrix(), X_CO.translation()
        gts.append(bop.gt_entry(obj_id, R, p))
        vertices_mm, faces = models[obj_id]
        crop, x0, y0 = _rasterize_model(vertices_mm, faces, R, p * 1000.0, K, camera.width, camera.height, pad)
        visib = frame.label == obj_id
        # The in-image part of the silhouette, united with the visible pixels (mask >= mask_visib).
        in_image = visib.copy()
        ix0, iy0 = max(x0, 0), max(y0, 0)
        ix1, iy1 = min(x0 + crop.shape[1], camera.width), min(y0 + crop.shape[0], camera.height)
        overlap = ix1 > ix0 and iy1 > iy0
        if overlap:
            in_image[iy0:iy1, ix0:ix1] |= crop[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0]
        outside = int(np.count_nonzero(crop)) - (int(np.count_nonzero(crop[iy0 - y0:iy1 - y0, ix0 - x0:ix1 - x0])) if overlap else 0)
        px_all = int(np.count_nonzero(in_image)) + outside
        px_visib = int(np.count_nonzero(visib))
        infos.append({
            "bbox_obj": _union_bbox(bop.mask_bbox(in_image), bop.crop_bbox(crop, x0, y0)),
            "bbox_visib": bop.mask_bbox(visib),
            "px_count_all": px_all,
            "px_count_valid": int(np.count_nonzero(in_image & depth_valid)),
            "px_count_visib": px_visib,
            "visib_fract": float(px_visib / px_all) if px_all else 0.0,
        })
        # 1-bit PNGs as bop.write_mask (read back as 0 / 255).
        mask_name = f"{name}_{gt_index:06d}.png"
        _imwrite(chunk_dir / "mask" / mask_name, in_image.view(np.uint8) * np.uint8(255), _PNG_BILEVEL_FAST)
        _imwrite(chunk_dir / "mask_visib" / mask_name, visib.view(np.uint8) * np.uint8(255), _PNG_BILEVEL_FAST)
    return camera_entry, gts, infos, _image_sha(rgb_path)


def render_chunk(config: DatasetConfig, chunk_index: int, chunk_dir: Path, fail_for_test: bool = False) -> dict:
    """Renders chunk `chunk_index` into `chunk_dir` (a fresh folder) and returns its summary.

    Writes the done marker last. The result depends only on (config, chunk_index).
    """
    if fail_for_test:
        raise RuntimeError(f"chunk {chunk_index}: failure requested by the caller")
    start = time.perf_counter()
    camera = camera_config(config)
    count = config.chunk_sizes()[chunk_index]
    generator = np.random.default_rng([int(config.seed), int(chunk_index)])
    chunk_dir = Path(chunk_dir)
    for sub in ("rgb", "depth", "mask", "mask_visib"):
        (chunk_dir / sub).mkdir(parents=True, exist_ok=True)
    models = {obj_id: bop.load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply") for obj_id in (PEG_OBJ_ID, SLAB_OBJ_ID)}
    vertices_m = {obj_id: v / 1000.0 for obj_id, (v, _) in models.items()}
    scene_camera, scene_gt, scene_gt_info, checksums = {}, {}, {}, {}

    def collect(im_id, future):
        scene_camera[str(im_id)], scene_gt[str(im_id)], scene_gt_info[str(im_id)], checksums[f"{im_id:06d}"] = future.result()

    # Image files and annotations are written on one thread while the next image renders;
    # results are collected in image order and all of them before the JSON files and the marker.
    pending = deque()
    with tempfile.TemporaryDirectory(prefix="hdlr_textures_") as tmp, \
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="hdlr_dataset_writer") as writer:
        texture_dir = Path(tmp)
        obj_paths = {PEG_OBJ_ID: _bare_obj(PEG_OBJ_PATH, texture_dir / "peg.obj"),
                     SLAB_OBJ_ID: _bare_obj(SLAB_OBJ_PATH, texture_dir / "slab.obj")}
        setting = None
        for im_id in range(count):
            if im_id % config.images_per_setting == 0:
                setting = _build_setting(config, camera, generator, texture_dir, f"c{chunk_index}_i{im_id}", obj_paths)
            X_WC, X_WO2, X_CO1 = sample_poses(config, camera, generator, vertices_m[PEG_OBJ_ID], vertices_m[SLAB_OBJ_ID])
            plant_context = setting.plant.GetMyMutableContextFromRoot(setting.context)
            setting.plant.SetFreeBodyPose(plant_context, setting.camera_body, X_WC)
            setting.plant.SetFreeBodyPose(plant_context, setting.slab_body, X_WO2)
            setting.plant.SetFreeBodyPose(plant_context, setting.peg_body, X_WC @ X_CO1)
            for body in setting.distractor_bodies:
                setting.plant.SetFreeBodyPose(plant_context, body, _place_distractor(generator, X_WC, X_WO2))
            sensor_context = setting.sensor.GetMyContextFromRoot(setting.context)
            rgb = np.array(setting.sensor.color_image_output_port().Eval(sensor_context).data[:, :, :3])
            depth = np.array(setting.sensor.depth_image_32F_output_port().Eval(sensor_context).data[:, :, 0])
            label = np.array(setting.sensor.label_image_output_port().Eval(sensor_context).data[:, :, 0])
            # Sensor noise, files and annotations on the writer thread. The noise draws from the
            # image's own child stream of the chunk's seed (not from `generator`), so the result
            # does not depend on the threads' timing. (Not default_rng([seed, chunk, im_id]):
            # SeedSequence ignores trailing zeros, image 0 would repeat the chunk's stream.)
            noise_generator = np.random.default_rng(
                np.random.SeedSequence([int(config.seed), int(chunk_index)], spawn_key=(im_id,)))
            pending.append((im_id, writer.submit(_annotate_and_write, config, camera, models, chunk_dir,
                                                 _Frame(im_id, rgb, depth, label, X_WC, X_WO2, X_CO1, noise_generator))))
            while len(pending) > _WRITE_QUEUE:
                collect(*pending.popleft())
        while pending:
            collect(*pending.popleft())
    bop.write_json(chunk_dir / "scene_camera.json", scene_camera)
    bop.write_json(chunk_dir / "scene_gt.json", scene_gt)
    bop.write_json(chunk_dir / "scene_gt_info.json", scene_gt_info)
    summary = {"chunk": chunk_index, "images": count, "seconds": time.perf_counter() - start, "rgb_sha256": checksums}
    bop.write_json(chunk_dir / DONE_MARKER, summary)  # last: marks the chunk finished
    return summary


# ---------------------------------------------------------------- the whole dataset


@dataclass
class DatasetReport:
    out_dir: Path
    chunks_total: int
    chunks_kept: list[int]
    chunks_rendered: list[int]
    chunks_retried: list[int]
    chunks_failed: dict  # chunk -> last error
    seconds: float


def _chunk_dir(out_dir: Path, chunk_index: int) -> Path:
    return out_dir / "train_pbr" / f"{chunk_index:06d}"


def _run_chunk_task(config_dict: dict, chunk_index: int, out_dir: str, fail_for_test: bool = False) -> dict:
    """Worker entry point: renders into a partial folder, then renames it into place."""
    config = DatasetConfig(**config_dict)
    final = _chunk_dir(Path(out_dir), chunk_index)
    partial = final.with_name(f".{final.name}.partial")
    shutil.rmtree(partial, ignore_errors=True)
    summary = render_chunk(config, chunk_index, partial, fail_for_test)
    shutil.rmtree(final, ignore_errors=True)
    partial.rename(final)
    return summary


def _prepare_out_dir(config: DatasetConfig, out_dir: Path, resume: bool, overwrite: bool) -> list[int]:
    """Checks / clears the output folder; returns the chunks already finished (kept)."""
    if resume and overwrite:
        raise ValueError("choose either resume or overwrite, not both")
    config_path = out_dir / CONFIG_FILE
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"output path {out_dir} exists and is not a folder")
    non_empty = out_dir.is_dir() and any(out_dir.iterdir())
    if non_empty and not (resume or overwrite):
        raise ValueError(f"output folder {out_dir} is not empty; pass --resume or --overwrite")
    if non_empty and not config_path.exists():
        raise ValueError(f"{out_dir} is not empty and holds no {CONFIG_FILE}; refusing to resume into or delete it")
    kept = []
    if non_empty and overwrite:
        shutil.rmtree(out_dir)
    elif non_empty and resume:
        previous = bop.read_json(config_path)
        if previous != asdict(config):
            changed = sorted(k for k in set(previous) | set(asdict(config)) if previous.get(k) != asdict(config).get(k))
            raise ValueError(f"cannot resume {out_dir}: settings differ from the first run ({', '.join(changed)})")
        split = out_dir / "train_pbr"
        if split.is_dir():
            for path in split.iterdir():
                if path.name.endswith(".partial"):
                    shutil.rmtree(path)  # an interrupted chunk: rendered again
                elif path.is_dir() and path.name.isdigit():
                    if (path / DONE_MARKER).is_file() and int(path.name) < len(config.chunk_sizes()):
                        kept.append(int(path.name))
                    else:
                        shutil.rmtree(path)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "train_pbr").mkdir(exist_ok=True)
    bop.write_json(config_path, asdict(config))
    camera = camera_config(config)
    bop.write_json(out_dir / "camera.json", bop.camera_json(camera.K(), camera.width, camera.height, config.depth_scale))
    models = out_dir / "models"
    models.mkdir(exist_ok=True)
    for src in sorted(BOP_MODELS_DIR.iterdir()):
        shutil.copyfile(src, models / src.name)
    return sorted(kept)


def generate_dataset(
    config: DatasetConfig,
    out_dir,
    workers: int | None = None,
    ray_address: str | None = None,
    resume: bool = False,
    overwrite: bool = False,
    retries: int = 1,
    progress: bool = True,
    fail_chunks_once: tuple[int, ...] = (),
) -> DatasetReport:
    """Renders the dataset chunk by chunk: in local processes, or as Ray tasks given ray_address.

    Finished chunks found in out_dir are kept with resume=True. A chunk that
    raises is retried `retries` times; chunks that still fail are reported in
    the returned DatasetReport (and the caller decides; the CLI exits non-zero).
    `fail_chunks_once` makes those chunks fail on their first try (tests).
    """
    from tqdm import tqdm

    config.validate()
    camera = camera_config(config)
    # Pre-flight: constraints that admit no pose are an error now, not a failed chunk later.
    models = {obj_id: bop.load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")[0] / 1000.0 for obj_id in (PEG_OBJ_ID, SLAB_OBJ_ID)}
    sample_poses(config, camera, np.random.default_rng(config.seed), models[PEG_OBJ_ID], models[SLAB_OBJ_ID])
    start = time.perf_counter()
    out_dir = Path(out_dir)
    kept = _prepare_out_dir(config, out_dir, resume, overwrite)
    sizes = config.chunk_sizes()
    todo = [i for i in range(len(sizes)) if i not in kept]
    attempts = {i: 0 for i in todo}
    rendered, retried, failed = [], [], {}
    bar = tqdm(total=config.images, initial=sum(sizes[i] for i in kept), unit="img", desc="dataset",
               disable=not progress, file=sys.stderr)
    config_dict = asdict(config)

    def should_fail(chunk):
        return chunk in fail_chunks_once and attempts[chunk] == 1

    def finished(chunk, error):
        if error is None:
            rendered.append(chunk)
            bar.update(sizes[chunk])
            return False
        if attempts[chunk] <= retries:
            retried.append(chunk)
            print(f"dataset: chunk {chunk} failed ({error}); retrying", file=sys.stderr)
            return True
        failed[chunk] = error
        print(f"dataset: chunk {chunk} failed after {attempts[chunk]} tries: {error}", file=sys.stderr)
        return False

    if ray_address is not None:
        _run_with_ray(ray_address, workers, config_dict, out_dir, todo, attempts, should_fail, finished)
    else:
        _run_with_processes(workers, config_dict, out_dir, todo, attempts, should_fail, finished)
    bar.close()
    return DatasetReport(out_dir, len(sizes), kept, sorted(rendered), sorted(set(retried)), failed,
                         time.perf_counter() - start)


def _error_text(error: BaseException) -> str:
    return f"{type(error).__name__}: {error}"


def _run_with_processes(workers, config_dict, out_dir, todo, attempts, should_fail, finished):
    workers = workers or min(os.cpu_count() or 1, 4)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1:
        queue = list(todo)
        while queue:
            chunk = queue.pop(0)
            attempts[chunk] += 1
            try:
                _run_chunk_task(config_dict, chunk, str(out_dir), should_fail(chunk))
                error = None
            except Exception as exc:  # noqa: BLE001 - any failure of a chunk is retried and reported
                error = _error_text(exc)
                traceback.print_exc()
            if finished(chunk, error):
                queue.append(chunk)
        return
    # "spawn": each worker starts clean (VTK / EGL state is not fork-safe).
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        pending = {}

        def submit(chunk):
            attempts[chunk] += 1
            pending[pool.submit(_run_chunk_task, config_dict, chunk, str(out_dir), should_fail(chunk))] = chunk

        for chunk in todo:
            submit(chunk)
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                chunk = pending.pop(future)
                error = None if future.exception() is None else _error_text(future.exception())
                if finished(chunk, error):
                    submit(chunk)


def _run_with_ray(ray_address, workers, config_dict, out_dir, todo, attempts, should_fail, finished):
    """Ray tasks, one per chunk; out_dir must be storage every Ray node can write."""
    import ray

    if not ray.is_initialized():
        if ray_address == "local":
            ray.init(num_cpus=workers or None, include_dashboard=False)
        else:
            ray.init(address=ray_address)
    task = ray.remote(num_cpus=1, max_retries=0)(_run_chunk_task)
    pending = {}

    def submit(chunk):
        attempts[chunk] += 1
        pending[task.remote(config_dict, chunk, str(out_dir), should_fail(chunk))] = chunk

    for chunk in todo:
        submit(chunk)
    while pending:
        done, _ = ray.wait(list(pending), num_returns=1)
        for ref in done:
            chunk = pending.pop(ref)
            try:
                ray.get(ref)
                error = None
            except Exception as exc:  # noqa: BLE001 - RayTaskError wraps the chunk's exception
                error = _error_text(exc)
            if finished(chunk, error):
                submit(chunk)


def dataset_checksums(out_dir) -> dict:
    """sha256 of scene_gt.json and of every rgb / depth / mask image, per chunk (for reproducibility)."""
    out_dir = Path(out_dir)
    result = {}
    for scene_dir in bop.scene_dirs(out_dir):
        for path in sorted(scene_dir.rglob("*")):
            if path.is_file() and path.name != DONE_MARKER and path.suffix in (".json", ".png", ".jpg"):
                result[str(path.relative_to(out_dir))] = _image_sha(path)
    return result
