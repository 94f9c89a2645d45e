import numpy as np
import pytest
from pydrake.geometry import (
    Box,
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    GeometryInstance,
    MakeRenderEngineVtk,
    PerceptionProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    RenderLabel,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from hdlr.perception.odometry import (
    RgbdOdometryAccumulator,
    VisualOdometryConfig,
    filtered_depth,
    initial_odometry_state,
    odometry_step,
)

WIDTH, HEIGHT = 640, 480
# The dense odometry's settings before the filtered ICP became the default: keyframes 12 mm apart.
DENSE = dict(depth_filter="none", keyframe_translation=0.012, keyframe_rotation_deg=1.2)


def _texture(path, seed):
    """Multi-scale random blobs: texture at every scale the image pyramid looks at."""
    import cv2

    rng = np.random.default_rng(seed)
    image = np.zeros((512, 512, 3), np.float32)
    for size in (4, 16, 64):
        noise = rng.uniform(0, 1, (size, size, 3)).astype(np.float32)
        image += cv2.resize(noise, (512, 512), interpolation=cv2.INTER_CUBIC)
    image = 255 * (image - image.min()) / np.ptp(image)
    cv2.imwrite(str(path), image.astype(np.uint8))
    return str(path)


def _add_textured_box(plant, body, X_BG, size, name, texture, label):
    instance = GeometryInstance(X_BG, Box(*size), name)
    properties = PerceptionProperties()
    properties.AddProperty("phong", "diffuse_map", texture)
    properties.AddProperty("label", "id", RenderLabel(label))
    instance.set_perception_properties(properties)
    plant.RegisterVisualGeometry(body, instance)


class _Scene:
    """A textured box room, a free camera body and a tool box fixed to it, seen by an RgbdSensor."""

    def __init__(self, tmp_path, with_tool):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
        world = plant.world_body()
        walls = {  # name: (size, centre)
            "front": ([4.0, 0.1, 3.0], [0.0, 2.0, 0.0]), "back": ([4.0, 0.1, 3.0], [0, -2.0, 0]),
            "left": ([0.1, 4.0, 3.0], [-2.0, 0, 0]), "right": ([0.1, 4.0, 3.0], [2.0, 0, 0]),
            "floor": ([4.0, 4.0, 0.1], [0, 0, -1.5]), "ceiling": ([4.0, 4.0, 0.1], [0, 0, 1.5]),
        }
        for i, (name, (size, centre)) in enumerate(walls.items()):
            texture = _texture(tmp_path / f"{name}.png", i)
            _add_textured_box(plant, world, RigidTransform(centre), size, name, texture, i + 1)
        # A few boxes inside the room give depth structure for the ICP part.
        rng = np.random.default_rng(10)
        for i in range(6):
            centre = [rng.uniform(-1, 1), rng.uniform(1.2, 1.8), rng.uniform(-0.8, 0.8)]
            _add_textured_box(
                plant, world, RigidTransform(RollPitchYaw(*rng.uniform(-0.5, 0.5, 3)), centre),
                rng.uniform(0.15, 0.4, 3), f"block{i}",
                _texture(tmp_path / f"block{i}.png", 20 + i), 10 + i)
        self.camera = plant.AddRigidBody("camera", SpatialInertia.SolidBoxWithMass(0.1, 0.05, 0.05, 0.05))
        if with_tool:  # moves with the camera: must be masked out
            _add_textured_box(plant, self.camera, RigidTransform([0.0, 0.12, 0.35]),
                              [0.12, 0.12, 0.3], "tool", _texture(tmp_path / "tool.png", 99), 50)
        plant.Finalize()
        info = CameraInfo(WIDTH, HEIGHT, np.radians(60.0))
        core = RenderCameraCore("vtk", info, ClippingRange(0.05, 10.0), RigidTransform())
        sensor = builder.AddSystem(RgbdSensor(
            plant.GetBodyFrameIdOrThrow(self.camera.index()), RigidTransform(),
            ColorRenderCamera(core, False), DepthRenderCamera(core, DepthRange(0.1, 8.0))))
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        self.plant, self.sensor = plant, sensor
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.K = info.intrinsic_matrix()

    def render(self, X_WC):
        plant_context = self.plant.GetMyMutableContextFromRoot(self.context)
        self.plant.SetFreeBodyPose(plant_context, self.camera, X_WC)
        sensor_context = self.sensor.GetMyContextFromRoot(self.context)
        color = self.sensor.color_image_output_port().Eval(sensor_context).data
        depth = self.sensor.depth_image_32F_output_port().Eval(sensor_context).data
        label = self.sensor.label_image_output_port().Eval(sensor_context).data
        return np.array(color), np.array(depth[:, :, 0]), np.array(label[:, :, 0])


def _camera_trajectory(n=20):
    """The camera looks along world +y (at the front wall) and drifts a few cm with small turns."""
    R_WC0 = RotationMatrix(RollPitchYaw(-np.pi / 2, 0.0, 0.0))  # camera z → world +y
    poses = []
    for k in range(n):
        s = k / (n - 1)
        p = [0.04 * s, 0.02 * np.sin(np.pi * s), -0.03 * s]
        R = R_WC0.multiply(RotationMatrix(RollPitchYaw(0.01 * s, -0.015 * s, 0.005 * s)))
        poses.append(RigidTransform(R, p))
    return poses


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    scene = _Scene(tmp_path_factory.mktemp("room"), with_tool=True)
    poses = _camera_trajectory()
    frames = [scene.render(X) for X in poses]
    return scene, poses, frames


def _drift(accumulator, poses, frames, mask):
    """Largest position [m] and rotation [deg] error of the accumulated X_C0C along the run."""
    errors, angles = [], []
    for X_WC, (color, depth, _) in zip(poses, frames):
        status = accumulator.add_frame(color, depth, mask)
        assert status.success, status.reason
        X_C0C_true = poses[0].inverse().multiply(X_WC)
        errors.append(np.linalg.norm(status.X_C0C.translation() - X_C0C_true.translation()))
        rotation = X_C0C_true.rotation().inverse().multiply(status.X_C0C.rotation())
        angles.append(np.degrees(abs(rotation.ToAngleAxis().angle())))
    return max(errors), max(angles)


@pytest.mark.parametrize("backend", ["opencv", "open3d"])
def test_masked_odometry_follows_the_camera(rendered, backend):
    scene, poses, frames = rendered
    # The static mask: pixels of the tool, which is fixed to the camera (taken from the first
    # frame's labels here; a real system projects the tool's CAD model).
    static_mask = frames[0][2] != 50
    assert 0.02 < 1 - static_mask.mean() < 0.3
    accumulator = RgbdOdometryAccumulator(scene.K, VisualOdometryConfig(backend=backend, **DENSE),
                                          static_mask=static_mask)
    # Open3D takes ~0.5 s a frame here: track every other frame (steps of ~5 mm) to stay quick.
    step = 1 if backend == "opencv" else 2
    drift, rotation_drift = _drift(accumulator, poses[::step], frames[::step], None)
    # Measured: OpenCV 0.2 mm / 0.02° over 20 frames; Open3D 3.8 mm / 0.3° over 10.
    assert drift < (0.002 if backend == "opencv" else 0.005), drift
    assert rotation_drift < (0.1 if backend == "opencv" else 0.4), rotation_drift
    assert accumulator.num_failures == 0
    true_motion = np.linalg.norm(poses[0].inverse().multiply(poses[-1]).translation())
    assert true_motion > 0.04


def test_feature_odometry_follows_the_camera(rendered):
    """KLT corners of the keyframe, lifted with its depth, and PnP: the "features" backend."""
    scene, poses, frames = rendered
    config = VisualOdometryConfig(backend="features", keyframe_translation=0.05, keyframe_rotation_deg=5.0)
    accumulator = RgbdOdometryAccumulator(scene.K, config, static_mask=frames[0][2] != 50)
    drift, rotation_drift = _drift(accumulator, poses, frames, None)
    # Measured: 0.9 mm / 0.03 deg over the 50 mm of 20 frames.
    assert drift < 0.002 and rotation_drift < 0.1, (drift, rotation_drift)


def _noisy(frames, seed=0):
    """The frames with zero-mean axial depth noise growing with z^2 (realistic preset's model)."""
    rng = np.random.default_rng(seed)
    noisy = []
    for color, depth, label in frames:
        sigma = 0.0012 + 0.0019 * (depth - 0.4) ** 2
        noise = rng.standard_normal(depth.shape).astype(np.float32) * sigma
        noisy.append((color, np.where(depth > 0, depth + noise, 0).astype(np.float32), label))
    return noisy


def test_depth_filter_smooths_noise_and_keeps_edges():
    height, width = 120, 160
    truth = np.full((height, width), 2.0, np.float32)
    truth[:, width // 2:] = 2.5  # a 0.5 m step
    truth[:10, :10] = 0.0  # invalid
    rng = np.random.default_rng(1)
    noisy = np.where(truth > 0, truth + rng.normal(0.0, 0.01, truth.shape), 0).astype(np.float32)
    config = VisualOdometryConfig(depth_filter="bilateral", depth_filter_px=9, depth_filter_range_m=0.03)
    smoothed = filtered_depth(noisy, config)
    inner = np.s_[20:-20, 10:width // 2 - 6]
    assert np.std(smoothed[inner] - truth[inner]) < 0.3 * np.std(noisy[inner] - truth[inner])
    # The step stays a step: 2 px beside it the depth is its own side's, not a blend.
    assert np.all(np.abs(smoothed[20:-20, width // 2 - 2] - 2.0) < 0.01)
    assert np.all(np.abs(smoothed[20:-20, width // 2 + 1] - 2.5) < 0.01)
    assert np.all(smoothed[:10, :10] == 0.0)
    assert filtered_depth(noisy, VisualOdometryConfig(depth_filter="none")) is noisy
    with pytest.raises(ValueError, match="depth_filter"):
        filtered_depth(noisy, VisualOdometryConfig(depth_filter="gaussian"))


def test_adaptive_depth_filter_follows_the_measured_noise():
    """The default filter smooths in inverse depth with a range std of a multiple of the noise it
    measures in the image: realistic noise is removed, noise-free depth (a slanted plane and a
    step) passes unchanged."""
    from hdlr.perception.odometry import inverse_depth_noise

    height, width = 120, 160
    v, u = np.mgrid[0:height, 0:width]
    truth = (1.5 + 0.004 * u + 0.002 * v).astype(np.float32)  # a slanted plane 1.5-2.4 m away
    truth[:, width // 2:] += 0.4
    config = VisualOdometryConfig(depth_filter="adaptive", depth_filter_px=15)
    np.testing.assert_allclose(filtered_depth(truth, config), truth, rtol=1e-6)
    rng = np.random.default_rng(2)
    inverse = 1.0 / truth + rng.normal(0.0, 0.0015, truth.shape)  # a stereo sensor's noise
    noisy = (1.0 / inverse).astype(np.float32)
    assert inverse_depth_noise(inverse.astype(np.float32)) == pytest.approx(0.0015, rel=0.15)
    smoothed = filtered_depth(noisy, config)
    inner = np.s_[20:-20, 20:width // 2 - 10]
    # Measured 0.35 of the noise is left (on this steep a slope the range std narrows the window).
    assert np.std(smoothed[inner] - truth[inner]) < 0.4 * np.std(noisy[inner] - truth[inner])
    assert np.all(np.abs(smoothed[20:-20, width // 2 + 2] - truth[20:-20, width // 2 + 2]) < 0.01)


def test_filtered_icp_odometry_ignores_depth_noise(rendered):
    """Against the path start, ICP on noisy depth is off by about a millimetre over 50 mm; with
    the depth smoothed first it tracks as on clean depth (docs/sensing.md, calibration)."""
    scene, poses, frames = rendered
    mask = frames[0][2] != 50
    noisy = _noisy(frames)[::2]
    config = VisualOdometryConfig()  # the default: backend icp on filtered depth
    assert config.backend == "icp" and config.depth_filter == "adaptive"
    accumulator = RgbdOdometryAccumulator(scene.K, config, static_mask=mask)
    drift, rotation_drift = _drift(accumulator, poses[::2], noisy, None)
    # Measured: 0.23 mm / 0.011 deg (unfiltered: 1.06 mm / 0.044 deg; on clean depth 0.42 mm).
    assert drift < 0.0006 and rotation_drift < 0.02, (drift, rotation_drift)


def test_filtered_icp_odometry_refuses_garbage_frames(rendered):
    """The odometry_failure fault (docs/faults.md): frames of uniform noise must fail, not move
    the camera, so the calibrator can count them."""
    from hdlr.faults import garbage_depth, garbage_image

    scene, poses, frames = rendered
    accumulator = RgbdOdometryAccumulator(scene.K, VisualOdometryConfig(), static_mask=frames[0][2] != 50)
    assert accumulator.add_frame(frames[0][0], frames[0][1]).success
    rng = np.random.default_rng(3)
    for k in range(3):
        status = accumulator.add_frame(garbage_image(frames[1][0], rng), garbage_depth(frames[1][1], rng))
        assert not status.success and "did not converge" in status.reason
        assert status.num_failures == k + 1 and status.X_C0C.IsExactlyEqualTo(RigidTransform())
    status = accumulator.add_frame(frames[4][0], frames[4][1])
    X_true = poses[0].inverse() @ poses[4]
    assert status.success and np.linalg.norm(status.X_C0C.translation() - X_true.translation()) < 0.001


def test_unmasked_tool_corrupts_odometry(rendered):
    scene, poses, frames = rendered
    dense = VisualOdometryConfig(backend="opencv", **DENSE)
    accumulator = RgbdOdometryAccumulator(scene.K, dense)
    errors = []
    for X_WC, (color, depth, _) in zip(poses, frames):
        accumulator.add_frame(color, depth)
        errors.append(np.linalg.norm(accumulator.X_C0C.translation()
                                     - poses[0].inverse().multiply(X_WC).translation()))
    masked = RgbdOdometryAccumulator(scene.K, dense, static_mask=frames[0][2] != 50)
    masked_drift, _ = _drift(masked, poses, frames, None)
    assert max(errors) > 0.002 > masked_drift


def test_failed_frames_keep_the_pose_and_are_counted(rendered):
    scene, poses, frames = rendered
    config = VisualOdometryConfig(backend="opencv", **DENSE)
    mask = frames[0][2] != 50
    state = initial_odometry_state()
    state, status = odometry_step(state, frames[0][0], frames[0][1], scene.K, config, mask)
    assert status.success
    state, status = odometry_step(state, frames[1][0], frames[1][1], scene.K, config, mask)
    assert status.success
    X_before = status.X_C0C
    bad = [
        (frames[2][0], np.full_like(frames[2][1], np.nan), "valid depth"),  # NaN depth
        (np.zeros((0, 0, 3), np.uint8), frames[2][1], "empty"),  # empty image
        (frames[2][0], frames[2][1][:100], "sizes differ"),  # mismatched sizes
        (frames[2][0], np.zeros_like(frames[2][1]), "valid depth"),  # no depth at all
    ]
    for i, (color, depth, reason) in enumerate(bad):
        state, status = odometry_step(state, color, depth, scene.K, config, mask)
        assert not status.success and reason in status.reason
        assert status.num_failures == i + 1
        np.testing.assert_array_equal(status.X_C0C.GetAsMatrix4(), X_before.GetAsMatrix4())
    # The next good frame is tracked against the last good one.
    state, status = odometry_step(state, frames[2][0], frames[2][1], scene.K, config, mask)
    assert status.success and state.num_frames == 7
    X_true = poses[0].inverse().multiply(poses[2])
    assert np.linalg.norm(status.X_C0C.translation() - X_true.translation()) < 0.001


def test_unknown_backend_raises(rendered):
    scene, _, frames = rendered
    accumulator = RgbdOdometryAccumulator(scene.K, VisualOdometryConfig(backend="orb"))
    accumulator.add_frame(frames[0][0], frames[0][1])
    with pytest.raises(ValueError, match="unknown odometry backend"):
        accumulator.add_frame(frames[1][0], frames[1][1])


def _fresh_opencv_odometry(src, dst, K, config):
    """The step as it was before the configured cv2.Odometry was kept: a new one per pair."""
    import cv2

    settings = cv2.OdometrySettings()
    settings.setCameraMatrix(np.asarray(K, dtype=np.float32))
    settings.setMinDepth(config.min_depth)
    settings.setMaxDepth(config.max_depth)
    settings.setMaxDepthDiff(config.max_depth_difference)
    settings.setMaxTranslation(config.max_translation_per_frame)
    settings.setMaxRotation(config.max_rotation_per_frame_deg)
    settings.setIterCounts(np.array(config.iteration_counts, dtype=np.int32).reshape(-1, 1))
    terms = {"depth": cv2.OdometryType_DEPTH, "rgb_depth": cv2.OdometryType_RGB_DEPTH, "rgb": cv2.OdometryType_RGB}
    odometry = cv2.Odometry(terms[config.terms], settings, cv2.OdometryAlgoType_COMMON)
    frames = [cv2.OdometryFrame(image=cv2.cvtColor(f.gray, cv2.COLOR_GRAY2BGR), depth=f.depth,
                                mask=np.where(f.depth > 0, 255, 0).astype(np.uint8))
              for f in (src, dst)]
    odometry.prepareFrames(*frames)
    ok, Rt = odometry.compute(*frames)
    return bool(ok), np.asarray(Rt, dtype=float)


def test_kept_opencv_odometry_repeats_a_fresh_one_exactly(rendered):
    """The configured cv2.Odometry is kept between frames (for speed: cv2 then reuses its
    normals computer); every result is bit for bit what a fresh one gives, in any order and
    with other settings in between."""
    from hdlr.perception.odometry import _odometry_opencv, prepare_rgbd_frame

    scene, _, frames = rendered
    mask = frames[0][2] != 50
    config = VisualOdometryConfig(depth_filter="none")
    other = VisualOdometryConfig(max_depth_difference=0.05, iteration_counts=[5, 5, 5], terms="rgb_depth")
    prepared = [prepare_rgbd_frame(color, depth, mask, config)[0] for color, depth, _ in frames]
    pairs = [(i, i - 1) for i in range(1, 6)] + [(4, 0), (2, 5), (1, 0)]
    for k, (i, j) in enumerate(pairs):
        settings = other if k % 3 == 2 else config
        ok, Rt = _odometry_opencv(prepared[i], prepared[j], scene.K, settings)
        ok_fresh, Rt_fresh = _fresh_opencv_odometry(prepared[i], prepared[j], scene.K, settings)
        assert ok == ok_fresh
        np.testing.assert_array_equal(Rt, Rt_fresh)
