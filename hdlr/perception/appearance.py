"""Appearance families: the lights, materials, textures and occluders of a rendered setting.

- "train": what the training generator draws (hdlr.diagrams.render_scene; the draws and their order
  are today's, bit-identical): 1-3 near-white lights and a headlight, procedural backgrounds
  (hdlr.perception.textures), Phong plain or brushed-metal objects, distractor shapes.
- "unseen": drawn only for evaluation, never by the training generator: one of four lightings
  ("hard": one spot light with sharp shadow maps; "dim"; "coloured": saturated lights; "back": a
  strong light behind the slab), the slab as specular PBR aluminium and the peg as glossy PBR
  plastic (glTF, hdlr.perception.gltf_mesh), backgrounds of other kinds
  (hdlr.perception.unseen_textures) and occluders in front of the slab (a cable, a plate).

`draw_appearance(family, generator, config)` draws one setting as plain data; the diagram builders
turn it into Drake geometry. docs/appearance.md lists every parameter.
"""

import colorsys
import math
from dataclasses import dataclass, field

import numpy as np

from hdlr.perception.textures import draw_background_texture, make_metal_texture
from hdlr.perception.unseen_textures import (
    UNSEEN_BACKGROUND_KINDS,
    draw_unseen_background_texture,
    make_brushed_aluminium_texture,
)

TRAIN, UNSEEN = "train", "unseen"
APPEARANCE_FAMILIES = (TRAIN, UNSEEN)
UNSEEN_LIGHTINGS = ("hard", "dim", "coloured", "back")
OCCLUDER_KINDS = ("cable", "plate")
# Drake's render engines a scene can be rendered with: RenderEngineVtk (the default) and
# RenderEngineGl (needs an X display: hdlr.diagrams.virtual_display).
RENDERERS = ("vtk", "gl")


def check_family(family: str, key: str = "appearance") -> None:
    if family not in APPEARANCE_FAMILIES:
        raise ValueError(f"{key} must be one of {', '.join(APPEARANCE_FAMILIES)}, got {family!r}")


def check_renderer(renderer: str, key: str = "renderer") -> None:
    if renderer not in RENDERERS:
        raise ValueError(f"{key} must be one of {', '.join(RENDERERS)}, got {renderer!r}")


@dataclass
class UnseenAppearanceConfig:
    """Ranges ([low, high], uniform) of the unseen family; docs/appearance.md says why each."""

    # Lightings drawn from, uniformly, one per setting.
    lightings: list[str] = field(default_factory=lambda: list(UNSEEN_LIGHTINGS))
    # "hard": one spot light beside the camera (moves with it) aimed ~1 m ahead, its cone and
    # intensity; shadow map texels (VTK casts shadows; RenderEngineGl has none).
    hard_intensity: list[float] = field(default_factory=lambda: [1.5, 2.5])
    hard_cone_deg: list[float] = field(default_factory=lambda: [20.0, 35.0])
    shadow_map_size: int = 1024
    # "dim": one room light and the headlight, together below the training family's least (0.45).
    dim_intensity: list[float] = field(default_factory=lambda: [0.05, 0.15])
    dim_headlight: list[float] = field(default_factory=lambda: [0.02, 0.08])
    # "coloured": 1-3 lights of saturated hue (training lights: every channel >= 0.7).
    coloured_saturation: list[float] = field(default_factory=lambda: [0.6, 1.0])
    coloured_intensity: list[float] = field(default_factory=lambda: [0.5, 1.3])
    # "back": a strong point light 2-3 m ahead of the camera (behind the slab) and a weak headlight.
    back_intensity: list[float] = field(default_factory=lambda: [2.5, 4.0])
    back_headlight: list[float] = field(default_factory=lambda: [0.05, 0.15])
    # Background textures of the room and the distractors (hdlr.perception.unseen_textures) ...
    background_kinds: list[str] = field(default_factory=lambda: list(UNSEEN_BACKGROUND_KINDS))
    # ... and of the closed loop's posters and clutter boxes, which the visual odometry tracks
    # (photographic-like only by default: the fine periodic patterns alias the odometry's matching).
    poster_kinds: list[str] = field(default_factory=lambda: ["dead_leaves"])
    # The slab: PBR aluminium (brushed base colour), metalness and roughness.
    slab_metallic: list[float] = field(default_factory=lambda: [0.5, 0.9])
    slab_roughness: list[float] = field(default_factory=lambda: [0.15, 0.45])
    # The peg: glossy 3D-printed plastic of a saturated colour (PBR, not metallic).
    peg_roughness: list[float] = field(default_factory=lambda: [0.05, 0.25])
    # Occluders in front of the slab: a cable (thin cylinder) and a plate (a second object),
    # each present with its probability.
    cable_probability: float = 0.6
    cable_radius_m: list[float] = field(default_factory=lambda: [0.003, 0.008])
    plate_probability: float = 0.6

    def validate(self) -> None:
        ranges = {name: value for name, value in vars(self).items()
                  if isinstance(value, list) and name not in ("lightings", "background_kinds", "poster_kinds")}
        for name, value in ranges.items():
            if len(value) != 2 or not 0 <= value[0] <= value[1]:
                raise ValueError(f"unseen appearance: {name} must be [low, high] with 0 <= low <= high, got {value}")
        if not self.lightings or set(self.lightings) - set(UNSEEN_LIGHTINGS):
            raise ValueError(f"unseen appearance: lightings must be among {UNSEEN_LIGHTINGS}, got {self.lightings}")
        for name in ("background_kinds", "poster_kinds"):
            kinds = getattr(self, name)
            if not kinds or set(kinds) - set(UNSEEN_BACKGROUND_KINDS):
                raise ValueError(f"unseen appearance: {name} must be among {UNSEEN_BACKGROUND_KINDS}, got {kinds}")
        for name in ("cable_probability", "plate_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"unseen appearance: {name} must be in [0, 1]")
        if self.shadow_map_size < 64:
            raise ValueError("unseen appearance: shadow_map_size must be >= 64")


@dataclass(frozen=True)
class LightSpec:
    """One light, as Drake's LightParameter (the defaults are LightParameter's)."""

    type: str  # point | spot | directional
    frame: str  # world | camera
    rgb: tuple = (1.0, 1.0, 1.0)
    intensity: float = 1.0
    position: tuple = (0.0, 0.0, 0.0)
    direction: tuple = (0.0, 0.0, 1.0)
    cone_angle_deg: float = 0.0


@dataclass
class MaterialSpec:
    """A surface: Phong diffuse colour times an optional texture, or, with `metallic` set, a PBR
    metallic-roughness material (rendered through glTF)."""

    rgba: list
    texture: np.ndarray | None = None
    texture_kind: str | None = None
    metallic: float | None = None
    roughness: float | None = None

    @property
    def pbr(self) -> bool:
        return self.metallic is not None


@dataclass
class ShapeSpec:
    """A distractor or occluder: "box" (size x, y, z), "sphere" (diameter size[0]), "cylinder"
    (diameter size[0], length size[1]) or the occluders "cable" (radius, length) and "plate" (box)."""

    shape: str
    size: np.ndarray
    material: MaterialSpec


@dataclass
class Appearance:
    """One setting's look. `kinds` names everything drawn, so a test can tell the families apart."""

    family: str
    lighting: str
    clear_rgb: list
    lights: list[LightSpec]
    cast_shadows: bool
    shadow_map_size: int
    floor: MaterialSpec
    wall: MaterialSpec
    peg: MaterialSpec
    slab: MaterialSpec
    tool_holder_rgba: list | None
    flange_rgba: list | None
    distractors: list[ShapeSpec]
    occluders: list[ShapeSpec] = field(default_factory=list)

    def texture_kinds(self) -> set[str]:
        materials = [self.floor, self.wall, self.peg, self.slab] + [
            s.material for s in self.distractors + self.occluders]
        return {m.texture_kind for m in materials if m.texture_kind is not None}


def _random_rgba(generator, low=0.05, high=0.95):
    return [*generator.uniform(low, high, 3), 1.0]


def _train_object_material(config, generator, plain_rgb_range) -> MaterialSpec:
    if generator.random() < config.metal_texture_probability:
        return MaterialSpec([1.0, 1.0, 1.0, 1.0], make_metal_texture(generator), "metal")
    return MaterialSpec(_random_rgba(generator, *plain_rgb_range))


def _train_background(generator, size=256, tile=1) -> MaterialSpec:
    kind, texture = draw_background_texture(generator, size)
    return MaterialSpec([1.0, 1.0, 1.0, 1.0], np.tile(texture, (tile, tile, 1)) if tile > 1 else texture, kind)


def draw_train_appearance(config, generator: np.random.Generator) -> Appearance:
    """The training family (config: a DatasetConfig); the generator's draws in today's order."""
    clear_rgb = list(generator.uniform(0.2, 0.9, 3))
    lights = []
    for _ in range(int(generator.integers(config.light_count_min, config.light_count_max + 1))):
        rgb = tuple(generator.uniform(0.7, 1.0, 3))
        intensity = float(generator.uniform(config.light_intensity_min, config.light_intensity_max))
        kind = generator.integers(3)
        if kind == 0:  # room light somewhere above the work area
            position = (generator.uniform(3.0, 7.5), generator.uniform(-3.5, 3.5), generator.uniform(2.0, 3.8))
            lights.append(LightSpec("point", "world", rgb, intensity, position=position))
        elif kind == 1:  # lamp near the camera (moves with it)
            lights.append(LightSpec("point", "camera", rgb, intensity, position=tuple(generator.uniform(-0.6, 0.6, 3))))
        else:  # sun-like
            direction = (generator.uniform(-1, 1), generator.uniform(-1, 1), -generator.uniform(0.3, 1.0))
            lights.append(LightSpec("directional", "world", rgb, intensity, direction=direction))
    # A dim headlight always, so no setting is pitch black.
    lights.append(LightSpec("directional", "camera", intensity=float(generator.uniform(0.15, 0.5))))
    floor = _train_background(generator, tile=2)
    wall = _train_background(generator)
    peg = _train_object_material(config, generator, (0.05, 0.95))
    slab = _train_object_material(config, generator, (0.3, 0.9))
    holder = flange = None
    if config.tool_holder:
        holder, flange = _random_rgba(generator, 0.05, 0.6), _random_rgba(generator, 0.05, 0.6)
    distractors = []
    for _ in range(int(generator.integers(0, config.distractors_max + 1))):
        size = generator.uniform(0.05, 0.4, 3)
        shape = ("box", "sphere", "cylinder")[int(generator.integers(3))]
        kind = texture = None
        if generator.random() < 0.5:
            kind, texture = draw_background_texture(generator, 64)
        distractors.append(ShapeSpec(shape, size, MaterialSpec(_random_rgba(generator), texture, kind)))
    return Appearance(TRAIN, TRAIN, clear_rgb, lights, False, 256, floor, wall, peg, slab, holder, flange,
                      distractors)


def _u(generator, bounds):
    return float(generator.uniform(bounds[0], bounds[1]))


def _saturated_rgb(generator, saturation) -> tuple:
    return tuple(colorsys.hsv_to_rgb(generator.random(), _u(generator, saturation), 1.0))


def _unseen_lights(config: UnseenAppearanceConfig, lighting: str, generator) -> list[LightSpec]:
    if lighting == "hard":
        position = np.array([generator.choice([-1, 1]) * _u(generator, [0.3, 0.8]), -_u(generator, [0.2, 0.8]),
                             _u(generator, [-0.2, 0.2])])
        aim = np.array([0.0, 0.0, _u(generator, [0.8, 1.3])])
        direction = (aim - position) / math.hypot(*(aim - position))  # not BLAS: the same bits on every CPU
        return [LightSpec("spot", "camera", intensity=_u(generator, config.hard_intensity),
                          position=tuple(position), direction=tuple(direction),
                          cone_angle_deg=_u(generator, config.hard_cone_deg)),
                LightSpec("directional", "camera", intensity=0.03)]
    if lighting == "dim":
        position = (_u(generator, [3.0, 7.5]), _u(generator, [-3.5, 3.5]), _u(generator, [2.0, 3.8]))
        return [LightSpec("point", "world", intensity=_u(generator, config.dim_intensity), position=position),
                LightSpec("directional", "camera", intensity=_u(generator, config.dim_headlight))]
    if lighting == "coloured":
        lights = []
        for _ in range(int(generator.integers(1, 4))):
            rgb = _saturated_rgb(generator, config.coloured_saturation)
            intensity = _u(generator, config.coloured_intensity)
            if generator.random() < 0.5:
                position = (_u(generator, [3.0, 7.5]), _u(generator, [-3.5, 3.5]), _u(generator, [2.0, 3.8]))
                lights.append(LightSpec("point", "world", rgb, intensity, position=position))
            else:
                direction = (_u(generator, [-1, 1]), _u(generator, [-1, 1]), -_u(generator, [0.3, 1.0]))
                lights.append(LightSpec("directional", "world", rgb, intensity, direction=direction))
        return lights + [LightSpec("directional", "camera", _saturated_rgb(generator, config.coloured_saturation),
                                   _u(generator, [0.15, 0.4]))]
    # "back": behind the slab (seen from the camera), lighting what faces away from the camera.
    position = (_u(generator, [-0.3, 0.3]), _u(generator, [-0.3, 0.3]), _u(generator, [2.0, 3.0]))
    return [LightSpec("point", "camera", intensity=_u(generator, config.back_intensity), position=position),
            LightSpec("directional", "camera", intensity=_u(generator, config.back_headlight))]


def _unseen_background(config, generator, size=256, tile=1) -> MaterialSpec:
    kind, texture = draw_unseen_background_texture(generator, size, config.background_kinds)
    return MaterialSpec([1.0, 1.0, 1.0, 1.0], np.tile(texture, (tile, tile, 1)) if tile > 1 else texture, kind)


def _glossy_material(generator, roughness) -> MaterialSpec:
    rgb = colorsys.hsv_to_rgb(generator.random(), _u(generator, [0.5, 1.0]), _u(generator, [0.4, 0.95]))
    return MaterialSpec([*rgb, 1.0], metallic=0.0, roughness=_u(generator, roughness))


def draw_unseen_appearance(config: UnseenAppearanceConfig, generator: np.random.Generator,
                           distractors_max: int = 0, tool_holder: bool = True) -> Appearance:
    """The unseen family: for evaluation splits and scenes, never for training."""
    config.validate()
    lighting = config.lightings[int(generator.integers(len(config.lightings)))]
    clear_rgb = list(generator.uniform(0.0, 0.15, 3) if generator.random() < 0.5 else generator.uniform(0.9, 1.0, 3))
    lights = _unseen_lights(config, lighting, generator)
    floor = _unseen_background(config, generator, tile=2)
    wall = _unseen_background(config, generator)
    slab = MaterialSpec([1.0, 1.0, 1.0, 1.0], make_brushed_aluminium_texture(generator), "brushed_aluminium",
                        metallic=_u(generator, config.slab_metallic), roughness=_u(generator, config.slab_roughness))
    peg = _glossy_material(generator, config.peg_roughness)
    holder = flange = None
    if tool_holder:
        holder, flange = _random_rgba(generator, 0.02, 0.3), _random_rgba(generator, 0.6, 0.95)
    distractors = []
    for _ in range(int(generator.integers(0, distractors_max + 1))):
        size = generator.uniform(0.05, 0.4, 3)
        shape = ("box", "sphere", "cylinder")[int(generator.integers(3))]
        if generator.random() < 0.5:
            material = _unseen_background(config, generator, 64)
        else:
            material = _glossy_material(generator, config.peg_roughness)
            material.metallic = None  # primitives render Phong: plain colour
        distractors.append(ShapeSpec(shape, size, material))
    occluders = []
    if generator.random() < config.cable_probability:
        dark = generator.random() < 0.6
        rgb = (generator.uniform(0.02, 0.12, 3) if dark  # black rubber, or an orange / yellow jacket
               else np.array(colorsys.hsv_to_rgb(_u(generator, [0.0, 0.17]), 0.9, 0.9)))
        occluders.append(ShapeSpec("cable", np.array([_u(generator, config.cable_radius_m), 3.0, 0.0]),
                                   MaterialSpec([*rgb, 1.0])))
    if generator.random() < config.plate_probability:
        size = np.array([_u(generator, [0.08, 0.2]), _u(generator, [0.1, 0.3]), _u(generator, [0.005, 0.03])])
        material = (MaterialSpec([0.9, 0.9, 0.92, 1.0], metallic=1.0, roughness=_u(generator, [0.15, 0.5]))
                    if generator.random() < 0.5 else _unseen_background(config, generator, 64))
        occluders.append(ShapeSpec("plate", size, material))
    return Appearance(UNSEEN, lighting, clear_rgb, lights, lighting == "hard", config.shadow_map_size, floor, wall,
                      peg, slab, holder, flange, distractors, occluders)


def draw_appearance(family: str, generator: np.random.Generator, config) -> Appearance:
    """One setting of `family` (config: a DatasetConfig, whose `unseen` holds the unseen ranges)."""
    check_family(family)
    if family == TRAIN:
        return draw_train_appearance(config, generator)
    return draw_unseen_appearance(config.unseen, generator, config.distractors_max, config.tool_holder)
