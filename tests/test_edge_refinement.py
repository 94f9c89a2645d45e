"""Edge refinement pulls a perturbed pose back onto a rendering's contours, keeps the pose where the
image has nothing to offer, and is switched by the estimator's `rgb_refine` flag."""

from dataclasses import replace

import cv2
import numpy as np
import pytest

from hdlr import _kernels
from hdlr.models.objects import BOP_MODELS_DIR
from hdlr.perception.bop import load_ply
from hdlr.perception.edge_depth import EdgeDepthConfig
from hdlr.perception.edge_models import object_edges
from hdlr.perception.edge_refinement import MaskSampler, refine_pose_with_edges
from hdlr.perception.pose_tracker import PoseTrackerConfig
from hdlr.perception.surface_codes import ModelRaycaster

K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])
H, W = 720, 1280
# Poses like the dataset's: the peg pointing away from the camera, the slab roughly facing it.
POSES = {1: (np.array([0.22, -0.16, 1.72]), np.array([10.0, 60.0, 460.0])),
         2: (np.array([0.1, -0.15, 0.02]), np.array([-60.0, 30.0, 900.0]))}
_CASTERS = {}


def _caster(obj_id):
    if obj_id not in _CASTERS:
        _CASTERS[obj_id] = (ModelRaycaster(*load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")),
                            load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")[0])
    return _CASTERS[obj_id]


def partner_bounds(uv, normals, spacing_px: float, angle_cos: float):
    """(lo (M,) <= 0, hi (M,) >= 0): how far each sample may search along its normal before it is
    nearer another model edge than its own: half the distance, along the normal, to the nearest
    sample of a parallel edge that crosses the normal line (within half the sample spacing of it);
    -inf / inf where there is none. Samples of the same edge lie about a spacing apart along it.
    The plain-numpy twin of hdlr._kernels.partner_bounds, which the refinement runs."""
    M = len(uv)
    lo, hi = np.full(M, -np.inf), np.full(M, np.inf)
    if M < 2:
        return lo, hi
    dx = uv[None, :, 0] - uv[:, None, 0]  # [i, j]: uv_j - uv_i
    dy = uv[None, :, 1] - uv[:, None, 1]
    nx, ny = normals[:, 0:1], normals[:, 1:2]
    along = nx * dx + ny * dy
    across = np.abs(-ny * dx + nx * dy)
    parallel = np.abs(nx * normals[None, :, 0] + ny * normals[None, :, 1]) >= angle_cos
    partner = parallel & (across <= 0.5 * spacing_px) & (np.abs(along) > 0.25)
    np.fill_diagonal(partner, False)
    hi = np.min(np.where(partner & (along > 0), 0.5 * along, np.inf), axis=1)
    lo = np.max(np.where(partner & (along < 0), 0.5 * along, -np.inf), axis=1)
    return lo, hi


def _render(obj_id, R, t):
    """A flat-shaded RGB rendering of the model alone (faces of different grey levels, blurred like
    anti-aliasing) on a dark background, and its hit mask."""
    caster, v = _caster(obj_id)
    uv = (v @ R.T + t) @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 2, 0)
    x1, y1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 2, [W - 1, H - 1])
    u, w = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
    pixels = np.stack([u.ravel(), w.ravel()], axis=1).astype(float)
    hit, p = caster.cast(pixels, K, R, t)
    z = p[:, 2]
    if obj_id == 1:  # tip face, chamfer, shaft, back face
        shade = np.where(z > -0.01, 210, np.where(z > -4.01, 180, np.where(z < -279.99, 120, 150)))
    else:  # front face, back face, sides and hole walls
        shade = np.where(z < 0.01, 160, np.where(z > 19.99, 90, 110))
    image = np.full((H, W), 50.0, np.float32)
    mask = np.zeros((H, W), bool)
    image[pixels[hit, 1].astype(int), pixels[hit, 0].astype(int)] = shade[hit]
    mask[pixels[hit, 1].astype(int), pixels[hit, 0].astype(int)] = True
    image = cv2.GaussianBlur(image, (0, 0), 0.8)
    return np.repeat(np.clip(image, 0, 255).astype(np.uint8)[..., None], 3, axis=2), mask


def _perturbed(R, t, angle_deg, dt):
    axis = np.array([0.6, 0.7, 0.4]) / np.linalg.norm([0.6, 0.7, 0.4])
    return cv2.Rodrigues(np.radians(angle_deg) * axis)[0] @ R, t + np.asarray(dt)


def _angle(obj_id, A, B):
    if obj_id == 1:  # symmetric about its z axis: the axes' angle
        return np.degrees(np.arccos(np.clip(A[:, 2] @ B[:, 2], -1, 1)))
    return np.degrees(np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1)))


@pytest.mark.parametrize("obj_id,dt", [(1, [2.0, -2.0, 12.0]), (2, [4.0, -3.0, 15.0])])
def test_perturbed_pose_is_pulled_back_onto_the_edges(obj_id, dt):
    R, _ = cv2.Rodrigues(POSES[obj_id][0])
    t = POSES[obj_id][1]
    image, _ = _render(obj_id, R, t)
    R0, t0 = _perturbed(R, t, 2.0, dt)
    result = refine_pose_with_edges(R0, t0, image, K, object_edges(obj_id))
    assert result.applied, result.reason
    assert result.support_after > 0.9 > result.support_before
    # The tip (peg) / the front face centre (slab) within 1 mm (from 12-15 mm), the axis / the rotation
    # within 0.3 deg (from 2 deg).
    assert np.linalg.norm(result.t_CM_mm - t) < 1.0, result.t_CM_mm - t
    assert _angle(obj_id, result.R_CM, R) < 0.3 < _angle(obj_id, R0, R)


def test_peg_spin_is_not_a_parameter():
    R, _ = cv2.Rodrigues(POSES[1][0])
    t = POSES[1][1]
    image, _ = _render(1, R, t)
    R0, t0 = _perturbed(R, t, 2.0, [2.0, -2.0, 12.0])
    spin = cv2.Rodrigues(np.array([0.0, 0.0, 0.5]))[0]  # 29 deg about the peg's own axis
    a = refine_pose_with_edges(R0, t0, image, K, object_edges(1))
    b = refine_pose_with_edges(R0 @ spin, t0, image, K, object_edges(1))
    assert a.applied and b.applied
    # The same axis and position (up to the rims' sampling, which spins with the model) ...
    assert _angle(1, a.R_CM, b.R_CM) < 0.01 and np.linalg.norm(a.t_CM_mm - b.t_CM_mm) < 0.1
    # ... and the spin itself is left alone: still 0.5 rad between the two.
    assert np.allclose(a.R_CM.T @ b.R_CM, spin, atol=1e-3)
    assert np.allclose(a.R_CM.T @ R0, np.eye(3), atol=0.05)  # and a's spin is (nearly) R0's


@pytest.mark.parametrize("kind", ["uniform", "black", "nan", "elsewhere"])
def test_nothing_to_match_keeps_the_pose(kind):
    R, _ = cv2.Rodrigues(POSES[2][0])
    t = POSES[2][1]
    R0, t0 = _perturbed(R, t, 2.0, [4.0, -3.0, 15.0])
    if kind == "uniform":
        image = np.full((H, W, 3), 128, np.uint8)
    elif kind == "black":
        image = np.zeros((H, W, 3), np.uint8)
    elif kind == "nan":
        image = np.full((H, W, 3), np.nan, np.float32)
    else:  # the object is somewhere else entirely: a lone peg far from the slab's contour
        image, _ = _render(1, cv2.Rodrigues(POSES[1][0])[0], np.array([-400.0, 200.0, 900.0]))
    result = refine_pose_with_edges(R0, t0, image, K, object_edges(2))
    assert not result.applied and result.reason
    assert np.array_equal(result.R_CM, R0) and np.array_equal(result.t_CM_mm, t0)


def test_masks_drop_hidden_samples():
    """Samples another object's mask covers are not matched: a mask over the whole slab leaves none."""
    R, _ = cv2.Rodrigues(POSES[2][0])
    t = POSES[2][1]
    image, _ = _render(2, R, t)
    R0, t0 = _perturbed(R, t, 2.0, [4.0, -3.0, 15.0])
    everywhere = MaskSampler(np.ones((8, 8), np.float32), np.array([[8.0 / W, 0, 0], [0, 8.0 / H, 0]]))
    covered = refine_pose_with_edges(R0, t0, image, K, object_edges(2), occluders=[everywhere])
    assert not covered.applied and "too few" in covered.reason
    own = refine_pose_with_edges(R0, t0, image, K, object_edges(2), mask=everywhere)  # own mask: all object
    assert own.applied


def _pipeline_inputs(obj_id, R, t, bits):
    """Ground-truth mask and code maps of a crop around the object (what a perfect network gives)."""
    from hdlr.perception.pose_solver import SquareCrop
    from hdlr.perception.surface_codes import SurfaceCodeConfig, build_surface_codes

    v, f = load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
    codes = build_surface_codes(v, f, SurfaceCodeConfig(bits=bits, points_per_leaf=2))
    uv = (v @ R.T + t) @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    box = (uv[:, 0].min(), uv[:, 1].min(), np.ptp(uv[:, 0]), np.ptp(uv[:, 1]))
    crop = SquareCrop.around_box(box, 1.3)
    n = 64
    hit, p = _caster(obj_id)[0].cast(crop.pixel_centres(n).reshape(-1, 2), K, R, t)
    leaf = np.zeros(n * n, int)
    leaf[hit] = codes.nearest_leaf(p[hit])
    code_prob = codes.code_bits(leaf).reshape(n, n, -1).transpose(2, 0, 1).astype(np.float32)
    return crop, hit.reshape(n, n).astype(np.float32), code_prob, codes.leaf_centroids, box


def test_estimator_flag_switches_edge_refinement():
    from types import SimpleNamespace

    from hdlr.perception.estimator import EstimatorConfig, PoseEstimatorPipeline

    obj_id = 2
    R, _ = cv2.Rodrigues(POSES[obj_id][0])
    t = POSES[obj_id][1]
    image, _ = _render(obj_id, R, t)
    crop, mask_prob, code_prob, centroids, box = _pipeline_inputs(obj_id, R, t, bits=12)
    # Leaf centroids off by 6 mm: PnP's pose is off by as much, the image's edges are not.
    shifted = centroids + np.array([6.0, -4.0, 0.0])
    det = SimpleNamespace(box_xywh=box, score=0.9)
    errors = {}
    for flag in (False, True):
        pipeline = PoseEstimatorPipeline(None, {}, {obj_id: shifted}, EstimatorConfig(rgb_refine=flag))
        estimate = pipeline._estimate_object(obj_id, det, crop, mask_prob, code_prob, K, 1.0, K, None, image, [])
        assert estimate.ok and estimate.edge_refined == flag
        assert estimate.source == ("zebrapose-cpu+edges" if flag else "zebrapose-cpu")
        # The score verifies the pose: the contour found on edges when refined, else PnP inliers.
        verification = estimate.edge_support if flag else estimate.inlier_ratio
        assert estimate.score == pytest.approx(0.9 * verification)
        assert (estimate.edge_support > 0.8) if flag else (estimate.edge_support == 0.0)
        errors[flag] = np.linalg.norm(estimate.X_CO.translation() * 1000.0 - t)
    assert errors[False] > 4.0 and errors[True] < 1.5, errors


def test_prior_pose_rescues_a_failed_pnp_and_is_never_taken_unconfirmed():
    """The peg's nominal mount as a second start: when the network's codes are garbage (PnP fails
    or lands far off), the refined prior wins on edge support ("+prior"); on an image without the
    object the prior gives no estimate rather than a made-up pose."""
    from types import SimpleNamespace

    from pydrake.math import RigidTransform, RotationMatrix

    from hdlr.perception.estimator import EstimatorConfig, PoseEstimatorPipeline

    obj_id = 1
    R, _ = cv2.Rodrigues(POSES[obj_id][0])
    t = POSES[obj_id][1]
    image, _ = _render(obj_id, R, t)
    crop, mask_prob, code_prob, centroids, box = _pipeline_inputs(obj_id, R, t, bits=12)
    garbage = np.random.default_rng(0).random(code_prob.shape).astype(np.float32)
    R_prior, t_prior = _perturbed(R, t, 1.5, [3.0, -2.0, 4.0])  # a mount offset of a few mm, deg
    prior = RigidTransform(RotationMatrix(R_prior), t_prior / 1000.0)
    det = SimpleNamespace(box_xywh=box, score=0.5)
    pipeline = PoseEstimatorPipeline(None, {}, {obj_id: centroids}, EstimatorConfig())
    plain = pipeline._estimate_object(obj_id, det, crop, mask_prob, garbage, K, 1.0, K, None, image, [])
    helped = pipeline._estimate_object(obj_id, det, crop, mask_prob, garbage, K, 1.0, K, None, image, [],
                                       prior)
    assert helped.ok and helped.from_prior and "+prior+edges" in helped.source
    assert np.linalg.norm(helped.X_CO.translation() * 1000.0 - t) < 1.5
    assert _angle(obj_id, helped.X_CO.rotation().matrix(), R) < 0.3
    assert not plain.ok or np.linalg.norm(plain.X_CO.translation() * 1000.0 - t) > 10.0
    blank = np.full_like(image, 50)
    nothing = pipeline._estimate_object(obj_id, det, crop, mask_prob, garbage, K, 1.0, K, None, blank, [], prior)
    assert not nothing.ok or not nothing.from_prior
    if not nothing.ok:
        assert nothing.reason


def test_a_start_as_far_off_as_the_camera_mount_allows_is_searched_wider_and_starts_are_scored_alike():
    """The peg's nominal-mount prior is off by the camera's mounting error (here 20 mm sideways,
    ~28 px): the default 16 px search does not bring it back, the prior's 48 px search does; a
    GatedPrior keeps the default search. `edge_support` scores poses alike, without a mask."""
    from pydrake.math import RigidTransform, RotationMatrix

    from hdlr.perception.edge_refinement import EdgeRefinementConfig, edge_support
    from hdlr.perception.priors import GatedPrior, prior_search

    R, _ = cv2.Rodrigues(POSES[1][0])
    t = POSES[1][1]
    image, _ = _render(1, R, t)
    edges = object_edges(1)
    t0 = t + [0.0, 20.0, 0.0]
    default = EdgeRefinementConfig()
    prior = RigidTransform(RotationMatrix(R), t0 / 1000.0)
    wide = prior_search(default, prior, 48.0)
    assert wide.search_ranges() == [48.0, 24.0, 12.0, 6.0, 3.0] and default.search_ranges() == [16.0, 8.0, 4.0, 3.0]
    assert prior_search(default, GatedPrior(prior, 15.0, 2.5), 48.0) is default
    narrow = refine_pose_with_edges(R, t0, image, K, edges, default)
    widened = refine_pose_with_edges(R, t0, image, K, edges, wide)
    assert np.linalg.norm(widened.t_CM_mm - t) < 1.0, widened.t_CM_mm - t
    assert np.linalg.norm(narrow.t_CM_mm - t) > 3.0, narrow.t_CM_mm - t
    support, visible = edge_support(R, t, image, K, edges)
    assert support > 0.9 and visible >= 20
    assert edge_support(narrow.R_CM, narrow.t_CM_mm, image, K, edges)[0] < support
    assert edge_support(R, [0.0, 0.0, -1.0], image, K, edges) == (0.0, 0)


def test_the_depth_guard_moves_only_a_peg_pose_the_edges_confirmed():
    """The peg's depth `guard` corrects an edge-confirmed RGB pose whose range depth contradicts;
    a pose the edges could not confirm (here: no edges at all) may sit beside the peg, so depth
    does not move it (a test case's raw PnP pose had been moved 34 mm onto the background)."""
    from types import SimpleNamespace

    from hdlr.perception.estimator import EstimatorConfig, PoseEstimatorPipeline

    obj_id = 1
    R, _ = cv2.Rodrigues(POSES[obj_id][0])
    t = POSES[obj_id][1]
    image, _ = _render(obj_id, R, t)
    crop, mask_prob, code_prob, centroids, box = _pipeline_inputs(obj_id, R, t, bits=12)
    # Depth of the peg 15 mm further along its ray than the image shows it (a range error of RGB).
    far = t * (1.0 + 15.0 / np.linalg.norm(t))
    caster = _caster(obj_id)[0]
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).astype(float)
    hit, p = caster.cast(pixels, K, R, far)
    depth = np.zeros((H, W), np.float32)
    depth[pixels[hit, 1].astype(int), pixels[hit, 0].astype(int)] = (p[hit] @ R.T + far)[:, 2]
    det = SimpleNamespace(box_xywh=box, score=0.9)
    # The guard alone (the joint edge and depth refinement before it: tests/test_edge_depth.py).
    pipeline = PoseEstimatorPipeline(None, {}, {obj_id: centroids + [0.0, 0.0, 4.0]},
                                     EstimatorConfig(depth_refine=True, edge_depth=EdgeDepthConfig(enabled=False)))
    assert pipeline.config.depth.method_for(obj_id) == "guard"
    seen = pipeline._estimate_object(obj_id, det, crop, mask_prob, code_prob, K, 1.0, K, depth, image, [])
    assert seen.edge_refined and seen.depth_refined and seen.source.endswith("+edges+depth")
    assert np.linalg.norm(seen.X_CO.translation() * 1000.0 - far) < 2.0
    blank = np.full_like(image, 50)
    unconfirmed = pipeline._estimate_object(obj_id, det, crop, mask_prob, code_prob, K, 1.0, K, depth, blank, [])
    assert unconfirmed.ok and not unconfirmed.edge_refined and not unconfirmed.depth_refined
    assert unconfirmed.source == "zebrapose-cpu"


def test_the_joint_edge_and_depth_refinement_runs_before_the_guard():
    """With depth, an edge-confirmed peg pose is refined on its edges and shaft depth together first
    (hdlr.perception.edge_depth); with a 3 mm depth bias (the realistic sensor's are of that size) it
    stays within about the bias of the pose the image shows."""
    from types import SimpleNamespace

    from hdlr.perception.estimator import EstimatorConfig, PoseEstimatorPipeline

    obj_id = 1
    R, _ = cv2.Rodrigues(POSES[obj_id][0])
    t = POSES[obj_id][1]
    image, _ = _render(obj_id, R, t)
    crop, mask_prob, code_prob, centroids, box = _pipeline_inputs(obj_id, R, t, bits=12)
    caster = _caster(obj_id)[0]
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).astype(float)
    hit, p = caster.cast(pixels, K, R, t)
    depth = np.zeros((H, W), np.float32)
    depth[pixels[hit, 1].astype(int), pixels[hit, 0].astype(int)] = (p[hit] @ R.T + t)[:, 2] + 3.0  # a 3 mm bias
    det = SimpleNamespace(box_xywh=box, score=0.9)
    pipeline = PoseEstimatorPipeline(None, {}, {obj_id: centroids + [0.0, 0.0, 4.0]},
                                     EstimatorConfig(depth_refine=True))
    seen = pipeline._estimate_object(obj_id, det, crop, mask_prob, code_prob, K, 1.0, K, depth, image, [])
    assert seen.edge_refined and "+edges+edge-depth" in seen.source, seen.source
    assert np.linalg.norm(seen.X_CO.translation() * 1000.0 - t) < 4.0


def test_a_side_face_seen_nearly_edge_on_does_not_pull_its_front_edge_onto_its_back_edge():
    # The slab far off-axis (the bench_tracker sweep's frame 185): its right side face projects
    # about 1.7 px wide, a dark strip between the darker-green front face and a bright wall. Every
    # sample searching the full range, the front crease's samples take the strip's strong outer edge
    # (1.7 px away): from the true pose the refinement slid 1.0 mm and 0.5 deg off. Each sample's
    # search stopping halfway to the next model edge keeps the true pose.
    R, _ = cv2.Rodrigues(np.array([0.3023, 0.0662, 0.1466]))
    t = np.array([-243.6, -382.5, 1114.7])
    caster, v = _caster(2)
    u, w = np.meshgrid(np.arange(W), np.arange(H))
    pixels = np.stack([u.ravel(), w.ravel()], axis=1).astype(float)
    hit, p = caster.cast(pixels, K, R, t)
    shade = np.where(p[:, 2] < 0.01, 60.0, 15.0)  # front face, side and hole walls
    image = np.full(H * W, 170.0, np.float32)  # the wall behind, also seen through the holes
    image[hit] = shade[hit]
    image = np.repeat(image.reshape(H, W).astype(np.uint8)[..., None], 3, axis=2)
    config = PoseTrackerConfig().edges
    off = refine_pose_with_edges(R, t, image, K, object_edges(2), replace(config, partner_bounds=False))
    kept = refine_pose_with_edges(R, t, image, K, object_edges(2), config)
    assert np.linalg.norm(off.t_CM_mm - t) > 0.6 or _angle(2, off.R_CM, R) > 0.3  # the failure shown
    assert np.linalg.norm(kept.t_CM_mm - t) < 0.3, kept.t_CM_mm - t
    assert _angle(2, kept.R_CM, R) < 0.1


def test_partner_bounds_stop_halfway_to_a_parallel_edge_and_ignore_the_edges_own_samples():
    # Two parallel horizontal edges 3 px apart (normals +y), samples every 4 px, and one crossing edge.
    top = np.stack([np.arange(0.0, 40.0, 4.0), np.full(10, 10.0)], axis=1)
    bottom = top + [1.0, 3.0]
    crossing = np.array([[20.0, 11.5]])
    uv = np.concatenate([top, bottom, crossing])
    normals = np.concatenate([np.tile([0.0, 1.0], (20, 1)), [[1.0, 0.0]]])
    lo, hi = partner_bounds(uv, normals, spacing_px=4.0, angle_cos=0.8)
    assert np.allclose(hi[:10], 1.5) and np.all(np.isinf(lo[:10]))  # the top edge: halfway down
    assert np.allclose(lo[10:20], -1.5) and np.all(np.isinf(hi[10:20]))
    assert np.isinf(lo[20]) and np.isinf(hi[20])  # no parallel edge on its normal line


def test_partner_bounds_twins_agree():
    rng = np.random.default_rng(3)
    uv = rng.uniform(0, 60, (120, 2))
    normals = rng.normal(size=(120, 2))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    for spacing in (2.0, 4.0, 8.0):
        numpy_twin = partner_bounds(uv, normals, spacing, 0.8)
        compiled = _kernels.partner_bounds(uv, normals, spacing, 0.8)
        assert np.array_equal(numpy_twin[0], compiled[0]) and np.array_equal(numpy_twin[1], compiled[1])
        assert np.isfinite(numpy_twin[1]).any()  # some partners found
