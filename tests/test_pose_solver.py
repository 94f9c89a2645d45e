"""Crops map pixels both ways; ground-truth code labels decoded and solved give back the pose."""

import cv2
import numpy as np
import pytest

from hdlr.models.objects import BOP_MODELS_DIR
from hdlr.perception.bop import load_ply
from hdlr.perception.pose_solver import PnpConfig, SquareCrop, correspondences_from_codes, solve_pnp
from hdlr.perception.surface_codes import ModelRaycaster, SurfaceCodeConfig, build_surface_codes

K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])


def test_crop_maps_pixels_both_ways():
    crop = SquareCrop.around_box([100, 50, 40, 80], scale=1.5)
    assert crop.side == pytest.approx(120)
    uv = np.array([[0.0, 0.0], [63.0, 63.0], [10.5, 20.25]])
    image_uv = crop.to_image(uv, 64)
    back = cv2.transform(image_uv[None], crop.affine(64))[0]
    assert np.allclose(back, uv)
    # A bright pixel at the box centre lands at the crop centre.
    image = np.zeros((200, 300), np.uint8)
    image[89:91, 119:121] = 255
    cut = crop.cut(image, 120)
    i, j = np.unravel_index(np.argmax(cut), cut.shape)
    assert abs(i - 59.5) <= 1 and abs(j - 59.5) <= 1


# The shipped code lengths: 12 bits for the peg, 14 for the slab (12 leave the slab's rotation at ~1-2 deg).
@pytest.mark.parametrize("obj_id,t,bits", [(1, [30.0, 120.0, 450.0], 12), (2, [-50.0, 40.0, 1000.0], 14)])
def test_ground_truth_codes_give_back_the_pose(obj_id, t, bits):
    v, f = load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
    codes = build_surface_codes(v, f, SurfaceCodeConfig(bits=bits, points_per_leaf=2))
    R, _ = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))
    t = np.array(t)
    uv_all = (v @ R.T + t) @ K.T
    uv_all = uv_all[:, :2] / uv_all[:, 2:]
    box = [uv_all[:, 0].min(), uv_all[:, 1].min(), np.ptp(uv_all[:, 0]), np.ptp(uv_all[:, 1])]
    crop = SquareCrop.around_box(box, 1.3)
    n = 64
    hit, p = ModelRaycaster(v, f).cast(crop.pixel_centres(n).reshape(-1, 2), K, R, t)
    leaf = np.zeros(n * n, int)
    leaf[hit] = codes.nearest_leaf(p[hit])
    bits = codes.code_bits(leaf).reshape(n, n, -1).transpose(2, 0, 1).astype(float)
    uv, p_M, _ = correspondences_from_codes(hit.reshape(n, n).astype(float), bits, crop, codes.leaf_centroids,
                                            PnpConfig())
    result = solve_pnp(uv, p_M, K, PnpConfig())
    assert result.R_CM is not None and result.inlier_ratio > 0.3  # 3 px at 640 px focal length
    assert np.linalg.norm(result.t_CM_mm - t) < 0.005 * t[2] + 1.0
    angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ result.R_CM) - 1) / 2, -1, 1)))
    if obj_id == 1:  # symmetric about z: compare the axes only
        angle = np.degrees(np.arccos(np.clip(R[:, 2] @ result.R_CM[:, 2], -1, 1)))
    assert angle < 1.0


def test_too_few_or_random_correspondences_give_no_pose():
    few = solve_pnp(np.zeros((5, 2)), np.zeros((5, 3)), K, PnpConfig())
    assert few.R_CM is None and "too few" in few.reason
    rng = np.random.default_rng(0)
    noise = solve_pnp(rng.uniform(0, 1280, (300, 2)), rng.uniform(-100, 100, (300, 3)), K, PnpConfig(min_inliers=100))
    assert noise.R_CM is None and noise.reason


def _depth_of(obj_id, R, t):
    """A depth image (mm) of the model alone at (R, t), and the pixels that see it."""
    v, f = load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
    caster = ModelRaycaster(v, f)
    uv = (v @ R.T + t) @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int), [1279, 719])
    u, w = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
    pixels = np.stack([u.ravel(), w.ravel()], axis=1).astype(float)
    hit, p_M = caster.cast(pixels, K, R, t)
    hit &= p_M[:, 2] > -279.0  # the tool holder hides the peg's back face
    depth = np.zeros((720, 1280))
    depth[pixels[hit, 1].astype(int), pixels[hit, 0].astype(int)] = (p_M[hit] @ R.T + t)[:, 2]
    return depth, pixels[hit], caster


def _perturbed(R, t, angle_deg, dt):
    dR, _ = cv2.Rodrigues(np.radians(angle_deg) * np.array([0.6, 0.7, 0.4]))
    return dR @ R, t + np.asarray(dt)


@pytest.mark.parametrize("obj_id,t,dt", [(2, [-60.0, 30.0, 1000.0], [4.0, -3.0, 25.0]),
                                         (1, [10.0, 60.0, 460.0], [2.0, 2.0, 12.0])])
def test_depth_fit_recovers_what_depth_sees(obj_id, t, dt):
    from hdlr.perception.depth_refinement import DepthRefinementConfig, refine_pose_with_depth
    from hdlr.perception.estimator import depth_primitives

    # Poses like the dataset's: the slab roughly facing the camera, the peg pointing away, seen from above.
    R, _ = cv2.Rodrigues(np.array([0.25, -0.35, 0.05]) if obj_id == 2 else np.array([0.22, -0.16, 1.72]))
    t = np.array(t)
    depth, pixels, caster = _depth_of(obj_id, R, t)
    R0, t0 = _perturbed(R, t, 2.0, dt)
    for method in ("ray", "fit"):
        result = refine_pose_with_depth(R0, t0, depth, pixels, K, caster, DepthRefinementConfig(method=method),
                                        primitive=depth_primitives()[obj_id])
        assert result.applied
    axis = R[:, 2]
    tilt = np.degrees(np.arccos(np.clip(result.R_CM[:, 2] @ axis, -1, 1)))
    tilt0 = np.degrees(np.arccos(np.clip(R0[:, 2] @ axis, -1, 1)))
    assert tilt < 0.2 < tilt0
    if obj_id == 2:  # the plane fixes tilt and distance, the face's outline position and spin
        assert np.linalg.norm(result.t_CM_mm - t) < 1.5, result.t_CM_mm - t
        assert np.degrees(np.arccos(np.clip((np.trace(R.T @ result.R_CM) - 1) / 2, -1, 1))) < 0.3
    else:  # the shaft fixes the axis' offset, its visible end the position along it
        assert np.linalg.norm(result.t_CM_mm - t) < 3.0, result.t_CM_mm - t
