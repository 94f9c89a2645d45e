"""Scenario sections of what the camera sees: the two RGB-D streams and the work cell.

The eye-in-hand RGB-D camera: intrinsics, the Drake RgbdSensor, depth noise.

Camera values (LIPSedge AE470-like). The AE470 is an active-stereo IR camera on
the Intel RealSense D4 vision processor with a D455-class module: a
global-shutter 1 MP colour sensor (OV9782, 1280x800, nominal 90 x 65 degree
field of view), a 95 mm stereo baseline and a specified depth range of about
0.4-6 m. The paper used it at 1280x720 for pose estimation and 640x480 for
ORB-SLAM3. The nominal pinhole values below follow from that field of view:
  1280x720: 90 degrees horizontal -> fx = fy = 640 / tan(45 deg) = 640 px
            (a crop of the 1280x800 sensor, 58.7 degrees vertical).
  640x480:  the 4:3 crop of the sensor scaled by 0.6 -> fx = fy = 384 px
            (79.6 x 64.0 degrees); D455-class units report 380-390 px here.
The principal point is the image centre with Drake's / OpenCV's convention that
pixel centres sit at integer coordinates (cx = (width - 1) / 2). These are
nominal data-sheet values, not a calibration of the paper's unit (which is not
published); a real unit's calibration replaces them in the scenario YAML.

Frames: the camera frame C follows Drake's convention (+z optical axis, +x
right, +y down). On the crane C is the tool centre point frame `tcp`.
"""

from dataclasses import dataclass, field

import numpy as np

from hdlr.perception.appearance import TRAIN, UnseenAppearanceConfig, check_family, check_renderer


@dataclass
class CameraConfig:
    """Pinhole intrinsics and image size of one RGB-D stream (what the real camera makes of it:
    `sensing`, hdlr/scenario/sensing.py)."""

    # Image width and height in pixels (pose estimation stream: 1280x720).
    width: int = 1280
    height: int = 720
    # Focal lengths in pixels (90-degree horizontal field of view at 1280 px).
    fx: float = 640.0
    fy: float = 640.0
    # Principal point in pixels; pixel centres at integer coordinates.
    cx: float = 639.5
    cy: float = 359.5
    # Render clipping planes in metres (must contain the depth range).
    clipping_near: float = 0.05
    clipping_far: float = 20.0
    # Valid depth range in metres (AE470 data sheet: about 0.4-6 m optimal;
    # 0.1 m kept as the near limit so the held peg still has depth).
    depth_min: float = 0.1
    depth_max: float = 6.0
    # Name of the SceneGraph renderer the sensor uses.
    renderer_name: str = "vtk"
    # Whether to show the rendering in a VTK window (never in tests).
    show_window: bool = False
    def validate(self):
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera: image size must be positive, got {self.width}x{self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError("camera: focal lengths must be positive")
        if not 0 < self.clipping_near <= self.depth_min < self.depth_max <= self.clipping_far:
            raise ValueError("camera: need 0 < clipping_near <= depth_min < depth_max <= clipping_far")

    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def pose_estimation_camera() -> CameraConfig:
    """The 1280x720 stream used for detection and pose estimation."""
    return CameraConfig()


def odometry_camera() -> CameraConfig:
    """The 640x480 stream used for visual odometry (the paper: ORB-SLAM3 at 30 FPS)."""
    return CameraConfig(width=640, height=480, fx=384.0, fy=384.0, cx=319.5, cy=239.5)


def camera_config_for_size(width: int, height: int) -> CameraConfig:
    """The stream of that size; another size keeps the 1280x720 horizontal field of view."""
    for config in (pose_estimation_camera(), odometry_camera()):
        if (config.width, config.height) == (width, height):
            return config
    if width <= 0 or height <= 0:
        raise ValueError(f"camera: image size must be positive, got {width}x{height}")
    f = 640.0 * width / 1280.0
    return CameraConfig(width=width, height=height, fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2)



@dataclass
class OdometrySceneConfig:
    """Texture and clutter for the odometry to track. The default room is plain grey: a
    feature-less wall and floor leave lateral motion unobservable (measured: the OpenCV RGB-D
    odometry saw 0.5 of 53 mm of sideways motion), as the paper warns for SLAM in untextured
    surroundings. This dresses the room like a lab: textured posters on the back wall and the
    floor, and textured boxes that give the depth term surfaces facing sideways."""

    enabled: bool = True
    # Random multi-scale texture: image size [px], blob scales [cells across], seed.
    texture_size: int = 1024
    texture_scales: list[int] = field(default_factory=lambda: [16, 64, 256])
    texture_seed: int = 7
    # "two_colour": the blobs blend two random colours per texture (the family of the dataset's
    # background textures, so the pose networks have seen such surfaces); "full": independent
    # random colours per blob (harder for the pose networks; measured: the peg was lost in 4 of
    # 5 campaign cases' first views).
    palette: str = "two_colour"
    # Clutter boxes standing on the floor: x, y [m] of the centre, width and height [m] each
    # (low ones near the slab, tall ones further out so a camera looking level sees some too).
    boxes: list[list[float]] = field(default_factory=lambda: [
        [5.6, -0.9, 0.4, 0.8], [5.3, 0.9, 0.3, 1.1], [6.2, -1.6, 0.5, 1.5],
        [6.4, 1.5, 0.5, 1.8], [5.0, -0.5, 0.25, 0.5], [4.9, 0.6, 0.3, 0.6],
        [7.0, -0.6, 0.4, 2.8], [7.2, 0.8, 0.5, 3.2], [6.8, -2.4, 0.6, 3.0],
        [6.9, 2.3, 0.6, 2.6]])



# Orientation that maps a frame's +z onto the parent's +x, +y onto parent -z
# (down) and +x onto parent -y: a camera-like frame looking along parent +x.
RPY_LOOK_ALONG_X_DEG = [-90.0, 0.0, -90.0]


@dataclass
class ObjectsConfig:
    """Where the peg and the slab are."""

    # Nominal peg mount X_FO1 in the wrist flange frame F: tip 0.75 m ahead, on the flange axis.
    p_FO1: list[float] = field(default_factory=lambda: [0.75, 0.0, 0.0])
    # Nominal roll-pitch-yaw of O1 in F in degrees: peg +z along flange +x.
    rpy_FO1_deg: list[float] = field(default_factory=lambda: list(RPY_LOOK_ALONG_X_DEG))
    # Std of the unknown mount offset (per axis, in O1), metres; truncated at 3 std.
    mount_offset_position_std: float = 0.003
    # Std of the unknown mount offset angles (roll, pitch, yaw in O1), degrees; truncated at 3 std.
    mount_offset_angle_std_deg: float = 1.0
    # Slab pose X_WO2: front-face centre about 1 m in front of the nominal camera.
    p_WO2: list[float] = field(default_factory=lambda: [5.5, 0.0, 1.3])
    # Slab roll-pitch-yaw in W in degrees: upright, +z (into the slab) along world +x.
    rpy_WO2_deg: list[float] = field(default_factory=lambda: list(RPY_LOOK_ALONG_X_DEG))
    # Whether a stand (box from the floor to the slab's lower edge) carries the slab.
    slab_stand: bool = True
    # Manufacturing tolerance of the rendered objects against their CAD (docs/sensing.md, "World
    # tolerance"; 0 = exact CAD), drawn per case from the scenario seed. Each hole centre is
    # offset uniformly within +- this per face axis, metres (ISO 2768-1 class m: +-0.3 mm for
    # the 70-110 mm from the plate's centre or edges to its holes).
    hole_position_tolerance_m: float = 0.0003
    # The peg's radius and its length each differ uniformly within +- this, metres (FDM print).
    peg_size_tolerance_m: float = 0.0002


@dataclass
class SceneConfig:
    """Room and lights around the objects."""

    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    # Floor extent (square, centred under the work area at x = floor_centre_x), metres.
    floor_size: float = 16.0
    floor_centre_x: float = 4.0
    # Back wall distance along +x from the world origin, and side walls at +-side_wall_y.
    back_wall_x: float = 8.0
    side_wall_y: float = 4.0
    # Wall height, metres.
    wall_height: float = 4.0
    # Colours (RGBA) of the floor and the walls.
    floor_rgba: list[float] = field(default_factory=lambda: [0.45, 0.45, 0.42, 1.0])
    wall_rgba: list[float] = field(default_factory=lambda: [0.75, 0.74, 0.70, 1.0])
    # Lights: world-frame point lights above the work area (x, y, z triples, flattened) ...
    light_positions: list[float] = field(default_factory=lambda: [4.0, -2.0, 3.5, 6.0, 2.0, 3.5])
    # ... with this intensity each, plus a camera-frame headlight of headlight_intensity.
    light_intensity: float = 0.6
    headlight_intensity: float = 0.5
    # Background colour where nothing is rendered (RGB in [0, 1]).
    clear_rgb: list[float] = field(default_factory=lambda: [0.8, 0.85, 0.9])
    # SceneGraph renderer name (the cameras' renderer_name must match).
    renderer_name: str = "vtk"
    # Which Drake render engine that is: "vtk" (RenderEngineVtk, the default) or "gl"
    # (RenderEngineGl; hdlr starts a virtual X display where none is set). Same cameras.
    renderer: str = "vtk"
    # Appearance family (docs/appearance.md): "train" (this room, its lights and the objects' own
    # materials) or "unseen" (evaluation only: other lights, PBR aluminium slab, glossy peg, other
    # textures, a cable and a plate in front of the slab), drawn per case from the scenario seed.
    appearance: str = TRAIN
    unseen_appearance: UnseenAppearanceConfig = field(default_factory=UnseenAppearanceConfig)
    # Textured posters and clutter boxes for the visual odometry to track.
    odometry_textures: OdometrySceneConfig = field(default_factory=OdometrySceneConfig)

    def validate(self):
        check_renderer(self.renderer, "scene.renderer")
        check_family(self.appearance, "scene.appearance")
        self.unseen_appearance.validate()


