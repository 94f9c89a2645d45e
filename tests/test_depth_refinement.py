"""Point-to-plane ICP (own k-d tree, no spin about the peg's axis) recovers a perturbed peg pose."""

import cv2
import numpy as np

from hdlr.models.objects import BOP_MODELS_DIR
from hdlr.perception.bop import load_ply
from hdlr.perception.depth_refinement import DepthRefinementConfig, model_tree, refine_pose_with_depth
from hdlr.perception.estimator import EstimatorConfig, PoseEstimatorPipeline, depth_primitives
from hdlr.perception.primitive_fits import model_pixels
from hdlr.perception.surface_codes import ModelRaycaster

K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])


def _model_depth(obj_file, R, t):
    v, f = load_ply(BOP_MODELS_DIR / obj_file)
    caster = ModelRaycaster(v, f)
    uv = (v @ R.T + t) @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int), [1279, 719])
    u, w = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
    pixels = np.stack([u.ravel(), w.ravel()], axis=1).astype(float)
    hit, p_M = caster.cast(pixels, K, R, t)
    depth = np.zeros((720, 1280), np.float32)
    depth[pixels[hit, 1].astype(int), pixels[hit, 0].astype(int)] = (p_M[hit] @ R.T + t)[:, 2]
    return depth, pixels[hit], caster


def _peg_depth(R, t):
    return _model_depth("obj_000001.ply", R, t)


def test_icp_recovers_the_peg_and_the_cached_tree_changes_nothing():
    R, _ = cv2.Rodrigues(np.array([0.22, -0.16, 1.72]))
    t = np.array([10.0, 60.0, 460.0])
    depth, pixels, caster = _peg_depth(R, t)
    dR, _ = cv2.Rodrigues(np.radians(1.0) * np.array([0.6, 0.7, 0.4]))
    R0, t0 = dR @ R, t + np.array([1.0, -1.0, 3.0])
    points, normals, tree = PoseEstimatorPipeline(None, {}, {}, EstimatorConfig())._icp_target(1)
    config = DepthRefinementConfig(method="icp")
    primitive = depth_primitives()[1]
    cached = refine_pose_with_depth(R0, t0, depth, pixels, K, caster, config, points, normals, primitive=primitive,
                                    model_tree=tree)
    fresh = refine_pose_with_depth(R0, t0, depth, pixels, K, caster, config, points, normals, primitive=primitive)
    assert cached.applied
    np.testing.assert_allclose(cached.R_CM, fresh.R_CM, atol=1e-12)
    np.testing.assert_allclose(cached.t_CM_mm, fresh.t_CM_mm, atol=1e-9)
    axis_error = np.degrees(np.arccos(np.clip(cached.R_CM[:, 2] @ R[:, 2], -1, 1)))
    axis_error0 = np.degrees(np.arccos(np.clip(R0[:, 2] @ R[:, 2], -1, 1)))
    assert axis_error < 0.1 < axis_error0
    # The shaft fixes the axis' offset; along the axis only the tip's few pixels pull (the original
    # Open3D ICP ends 1.5 mm off along it here too).
    e = cached.t_CM_mm - t
    assert np.linalg.norm(e - (e @ R[:, 2]) * R[:, 2]) < 0.1
    assert np.linalg.norm(e) < 2.0 < np.linalg.norm(t0 - t)
    # The spin about the axis is no ICP parameter: it stays the input's.
    spin = lambda A: np.arctan2(A[:, 0] @ np.cross(A[:, 2], R0[:, 0]), A[:, 0] @ R0[:, 0])  # noqa: E731
    assert abs(np.degrees(spin(cached.R_CM))) < 1.5
    assert model_tree(points).n == len(points)


def test_non_finite_depth_is_missing_depth():
    R, _ = cv2.Rodrigues(np.array([0.22, -0.16, 1.72]))
    t = np.array([10.0, 60.0, 460.0])
    depth, pixels, caster = _peg_depth(R, t)
    clean = refine_pose_with_depth(R, t + [0, 0, 5.0], depth, pixels, K, caster, DepthRefinementConfig(method="ray"))
    depth[::2] = np.nan
    depth[1::4] = np.inf
    result = refine_pose_with_depth(R, t + [0, 0, 5.0], depth, pixels, K, caster, DepthRefinementConfig(method="ray"))
    assert result.applied and np.all(np.isfinite(result.t_CM_mm))
    assert np.linalg.norm(result.t_CM_mm - clean.t_CM_mm) < 0.5


def test_the_guard_keeps_an_rgb_peg_pose_that_depth_agrees_with_and_moves_one_off_in_range():
    # The held peg seen nearly along its axis (12 deg off the optical axis, its tip 0.47 m away).
    R = np.array([[1.0, 0.0, 0.0], [0.0, 0.978148, -0.207912], [0.0, 0.207912, 0.978148]])
    t = np.array([-4.0, 60.0, 462.0])
    depth, _, caster = _peg_depth(R, t)
    depth[depth < 400.0] = 0.0  # the sensor's minimum range: only the tip's last few cm are measured
    ray = t / np.linalg.norm(t)
    pixels_at = lambda t0: model_pixels(caster, _peg_vertices(), R, t0, K, depth.shape)  # noqa: E731
    config = DepthRefinementConfig(method="guard")
    near = t + 4.0 * ray
    kept = refine_pose_with_depth(R, near, depth, pixels_at(near), K, caster, config)
    assert not kept.applied and kept.reason == "depth agrees with the RGB range"
    np.testing.assert_array_equal(kept.t_CM_mm, near)
    far = t + 15.0 * ray
    moved = refine_pose_with_depth(R, far, depth, pixels_at(far), K, caster, config)
    assert moved.applied and np.linalg.norm(moved.t_CM_mm - t) < 2.0, moved.t_CM_mm - t
    np.testing.assert_array_equal(moved.R_CM, R)


def _peg_vertices():
    return load_ply(BOP_MODELS_DIR / "obj_000001.ply")[0]


def test_tilt_takes_the_slab_normal_from_biased_depth_and_keeps_the_rgb_translation():
    """A depth scale bias (1 %, as an uncalibrated sensor's) moves the plane but does not tilt it:
    "tilt" turns the RGB pose onto the measured normal about its face centre; "fit" inherits the
    bias in its position; "none" returns the RGB pose untouched."""
    R, _ = cv2.Rodrigues(np.array([0.35, -0.2, 0.05]))
    t = np.array([-40.0, 30.0, 1100.0])
    depth, pixels, caster = _model_depth("obj_000002.ply", R, t)
    biased = depth * np.float32(1.01)
    dR, _ = cv2.Rodrigues(np.radians(0.8) * np.array([0.8, -0.6, 0.0]))
    R0, t0 = dR @ R, t + np.array([0.5, -0.5, 1.0])  # an RGB estimate 0.8 deg tilted
    primitive = depth_primitives()[2]
    assert primitive.kind == "plane"
    tilt = refine_pose_with_depth(R0, t0, biased, pixels, K, caster, DepthRefinementConfig(method="tilt"),
                                  primitive=primitive)
    assert tilt.applied
    normal_error = lambda A: np.degrees(np.arccos(np.clip(A[:, 2] @ R[:, 2], -1, 1)))  # noqa: E731
    assert normal_error(tilt.R_CM) < 0.05 < 0.7 < normal_error(R0)
    face = np.asarray(primitive.axis_M) * primitive.size_mm
    np.testing.assert_allclose(tilt.R_CM @ face + tilt.t_CM_mm, R0 @ face + t0, atol=1e-9)
    fit = refine_pose_with_depth(R0, t0, biased, pixels, K, caster, DepthRefinementConfig(method="fit"),
                                 primitive=primitive)
    assert fit.applied and np.linalg.norm(fit.t_CM_mm - t) > 8.0  # ~1 % of 1.1 m
    # An RGB pose 100 mm too far along its ray (edges matched at the wrong scale): depth disagrees
    # beyond tilt_max_shift_mm, and the pose is moved onto the depth as by "fit".
    far = t0 * (t0[2] + 100.0) / t0[2]
    moved = refine_pose_with_depth(R0, far, biased, pixels, K, caster, DepthRefinementConfig(method="tilt"),
                                   primitive=primitive)
    assert moved.applied and abs(moved.shift_mm + 100.0) < 20.0
    assert np.linalg.norm(moved.t_CM_mm - t) < 15.0 < 100.0 - 15.0 < np.linalg.norm(far - t)
    # 100 mm sideways in the face's plane (a hole-grid alias): the measured outline says so.
    side = t0 + 100.0 * R[:, 0]
    moved = refine_pose_with_depth(R0, side, biased, pixels, K, caster, DepthRefinementConfig(method="tilt"),
                                   primitive=primitive)
    assert moved.applied and np.linalg.norm(moved.t_CM_mm - t) < 15.0
    off = refine_pose_with_depth(R0, t0, biased, pixels, K, caster, DepthRefinementConfig(method="none"),
                                 primitive=primitive)
    assert not off.applied and np.array_equal(off.R_CM, R0) and np.array_equal(off.t_CM_mm, t0)


def test_unknown_depth_methods_are_refused():
    import pytest

    with pytest.raises(ValueError, match="method must be one of"):
        DepthRefinementConfig(method="magic").validate()
    with pytest.raises(ValueError, match=r"auto_methods\['1'\]"):
        DepthRefinementConfig(auto_methods={"1": "magic", "2": "tilt"}).validate()


def test_model_pixels_are_the_silhouette_at_the_pose():
    """A pose from the prior start gets its depth pixels from the model at that pose (the network's
    mask was not the object): a grid on the rendered silhouette, capped in number."""
    from hdlr.perception.bop import project_model_mask
    from hdlr.perception.primitive_fits import model_pixels

    estimator = PoseEstimatorPipeline(None, {}, {}, EstimatorConfig())
    R, _ = cv2.Rodrigues(np.array([0.35, -0.2, 0.05]))
    t = np.array([-40.0, 30.0, 1100.0])
    v, f = estimator.model(2)
    pixels = model_pixels(estimator._raycaster(2), v, R, t, K, (720, 1280))
    mask = project_model_mask(v, f, R, t, K, 1280, 720, supersample=1)
    assert 1000 < len(pixels) <= 4400
    inside = mask[pixels[:, 1].astype(int), pixels[:, 0].astype(int)]
    assert inside.mean() > 0.98
    assert len(model_pixels(estimator._raycaster(2), v, R, t + [0, 0, -2000.0], K, (720, 1280))) == 0  # behind


def test_the_outline_corrects_a_slab_pose_one_hole_pitch_sideways_with_its_mask():
    """A slab pose 180 mm sideways (one hole pitch: a test-campaign case's first look) and the mask
    with it: the measured face lies half outside the mask's window, which then widens, and "fit"
    puts the pose back on the face; a face whose measured edge pixels reach 2 px further (the
    sensor's lateral jitter and flying pixels) still counts as the face."""
    from hdlr.perception.primitive_fits import model_pixels

    R, _ = cv2.Rodrigues(np.array([0.3, -0.25, 0.04]))
    t = np.array([-30.0, 40.0, 1150.0])
    depth, _, caster = _model_depth("obj_000002.ply", R, t)
    vertices, _ = load_ply(BOP_MODELS_DIR / "obj_000002.ply")
    alias = t + 180.0 * R[:, 0]
    mask = model_pixels(caster, vertices, R, alias, K, depth.shape)
    primitive = depth_primitives()[2]
    config = DepthRefinementConfig(method="fit")
    for measured in (depth, _widened_plane(depth, R, t, primitive, 2)):
        fixed = refine_pose_with_depth(R, alias, measured, mask, K, caster, config, primitive=primitive)
        assert fixed.applied
        assert np.linalg.norm(fixed.t_CM_mm - t) < 5.0 < 175.0 < np.linalg.norm(alias - t)


def _widened_plane(depth, R, t, primitive, pixels):
    """The depth image with the face's plane continued `pixels` beyond its silhouette."""
    n = R @ np.asarray(primitive.axis_M, float)
    offset = n @ (R @ (np.asarray(primitive.axis_M, float) * primitive.size_mm) + t)
    grown = cv2.dilate((depth > 0).astype(np.uint8), np.ones((2 * pixels + 1, 2 * pixels + 1), np.uint8))
    v, u = np.nonzero(grown & (depth == 0))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(len(u))], axis=1)
    out = depth.copy()
    out[v, u] = offset / (rays @ n)
    return out
