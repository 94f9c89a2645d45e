import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from hdlr.diagrams.calibration_diagram import make_calibration_diagram
from hdlr.diagrams.crane_station import set_crane_configuration
from hdlr.models.objects import PEG_OBJ_ID
from hdlr.perception.odometry import RgbdOdometryAccumulator, VisualOdometryConfig
from hdlr.perception.tool_mask import (
    ToolMaskConfig,
    box_vertices,
    cylinder_vertices,
    mount_hypotheses,
    project_convex_part,
    tool_mask,
)
from hdlr.scenario import load_scenario

K = np.array([[400.0, 0.0, 319.5], [0.0, 400.0, 239.5], [0.0, 0.0, 1.0]])


def test_projected_box_has_the_pinhole_area():
    # A 0.2 m square facing the camera at 2 m is 400 * 0.2 / 2 = 40 px wide: 1600 px.
    p_CV = box_vertices([0.2, 0.2, 0.001]) + [0.0, 0.0, 2.0]
    covered = project_convex_part(p_CV, K, 640, 480, 0.02) > 0
    assert covered.sum() == pytest.approx(1600, rel=0.15)
    assert covered[240, 320] and not covered[240, 345]


def test_margin_and_near_plane():
    p_CV = box_vertices([0.2, 0.2, 0.001]) + [0.0, 0.0, 2.0]
    tight = tool_mask([p_CV], K, 640, 480, ToolMaskConfig(margin_px=0))
    wide = tool_mask([p_CV], K, 640, 480, ToolMaskConfig(margin_px=5))
    assert (~wide).sum() > (~tight).sum() + 4 * 40 * 5 * 0.9
    behind = box_vertices([0.2, 0.2, 0.2]) + [0.0, 0.0, -1.0]
    assert tool_mask([behind], K, 640, 480).all()  # nothing behind the camera is masked


def test_cylinder_hull_contains_the_circle():
    p = cylinder_vertices(0.1, 0.5, num_sides=8)
    assert np.all(np.linalg.norm(p[:, :2], axis=1) >= 0.1)
    assert set(np.round(p[:, 2], 6)) == {-0.25, 0.25}


def test_mount_hypotheses_span_the_offset():
    X = RigidTransform(RollPitchYaw(0.1, 0.2, 0.3), [0.75, 0.0, 0.0])
    hypotheses = mount_hypotheses(X, 0.003, 1.0, 3.0)
    assert len(hypotheses) == 13
    assert hypotheses[0].IsExactlyEqualTo(X)
    offsets = [np.linalg.norm((X.inverse() @ H).translation()) for H in hypotheses[1:7]]
    assert offsets == pytest.approx([0.009] * 6)


@pytest.fixture(scope="module")
def rendered():
    """The calibration scene seen by the odometry camera while the slew turns in small steps
    (4.5 mm sideways and 0.06 deg each): (station, frames, true X_C0C, label of frame 0).

    Only the six low boxes of the odometry scene: the fewer static surfaces, the more the peg
    weighs in the unmasked odometry (with all ten boxes it is 0.5 mm off instead of 3.4 mm)."""
    scenario = load_scenario(data="{random_seed: 3, sensing: {preset: ideal}}")  # the render's grid: the label's
    # The full-colour posters these figures were measured with; with the default two-colour ones the
    # tool disturbs the odometry less (measured: 0.19 mm unmasked against 0.014 mm masked).
    textures = scenario.scene.odometry_textures
    textures.boxes, textures.palette = textures.boxes[:6], "full"
    diagram, station = make_calibration_diagram(scenario)
    context = diagram.CreateDefaultContext()
    crane = station.vision.control.station
    camera = station.vision.odometry_camera
    camera_context = camera.GetMyContextFromRoot(context)
    probe = crane.tcp_probe
    q0 = np.radians(scenario.crane.initial_joint_angles_deg)
    frames, poses = [], []
    for k in range(8):
        q = q0.copy()
        q[0] += 0.001 * k
        set_crane_configuration(crane, context, q)
        frames.append((camera.color_image_output_port().Eval(camera_context).data.copy(),
                       camera.depth_image_32F_output_port().Eval(camera_context).data[:, :, 0]
                       .copy()))
        poses.append(RigidTransform(probe.X_AF_output.Eval(probe.GetMyContextFromRoot(context))))
        if k == 0:
            label = camera.label_image_output_port().Eval(camera_context).data[:, :, 0].copy()
    truth = [poses[0].inverse() @ X for X in poses]
    return scenario, station, frames, truth, label


def test_mask_covers_the_peg_without_the_label_image(rendered):
    _, station, _, _, label = rendered
    peg = label == PEG_OBJ_ID
    assert peg.sum() > 5000  # the peg is in view
    assert not np.any(peg & station.valid_mask)  # every peg pixel is masked ...
    assert (~station.valid_mask).sum() < 3 * peg.sum()  # ... and not much else


def _error_mm(frames, truth, K, mask, config=None):
    accumulator = RgbdOdometryAccumulator(K, config or VisualOdometryConfig(), static_mask=mask)
    for color, depth in frames:
        accumulator.add_frame(color, depth)
    return 1e3 * np.linalg.norm(accumulator.X_C0C.translation() - truth[-1].translation())


def test_odometry_needs_the_mask(rendered):
    scenario, station, frames, truth, _ = rendered
    K = scenario.odometry_camera.K()
    assert np.linalg.norm(truth[-1].translation()) > 0.03
    # The dense odometry (OpenCV ICP on depth against 12 mm keyframes): measured 0.0005 mm masked,
    # 0.035 mm unmasked over 31 mm; the tool still pulls, far less than it pulled the photometric term.
    dense = VisualOdometryConfig(backend="opencv", depth_filter="none", keyframe_translation=0.012,
                                 keyframe_rotation_deg=1.2)
    masked = _error_mm(frames, truth, K, station.valid_mask, dense)
    unmasked = _error_mm(frames, truth, K, None, dense)
    assert masked < 0.1 and unmasked > 10.0 * masked
    # Frame-to-frame ICP + photometric terms: measured 0.5 mm masked, 3.0 mm unmasked.
    photometric = VisualOdometryConfig(backend="opencv", depth_filter="none", terms="rgb_depth",
                                       keyframe_translation=0.0, keyframe_rotation_deg=0.0)
    masked = _error_mm(frames, truth, K, station.valid_mask, photometric)
    unmasked = _error_mm(frames, truth, K, None, photometric)
    assert masked < 1.0
    assert unmasked > max(4.0 * masked, 2.0)



def test_flange_geometry_and_meshes_become_vertex_sets(rendered):
    from pydrake.geometry import Box, Mesh

    from hdlr.diagrams.calibration_diagram import flange_parts, shape_vertices
    from hdlr.models.objects import PEG_OBJ_PATH

    _, station, _, _, _ = rendered
    parts = flange_parts(station.vision)
    assert len(parts) == 3  # plate, camera bracket, camera body of the SDFormat
    assert shape_vertices(Box(1.0, 2.0, 3.0)).max(axis=0) == pytest.approx([0.5, 1.0, 1.5])
    peg = shape_vertices(Mesh(str(PEG_OBJ_PATH), 2.0))
    assert peg.shape[1] == 3 and np.ptp(peg[:, 2]) == pytest.approx(2 * 0.28, rel=0.01)
