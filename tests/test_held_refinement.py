"""The held peg refined on several images at once (hdlr.perception.held_refinement)."""

import cv2
import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from test_edge_refinement import POSES, K, _angle, _perturbed, _render

from hdlr.perception.edge_models import object_edges
from hdlr.perception.edge_refinement import EdgeRefinementConfig, refine_pose_with_edges
from hdlr.perception.estimator_config import EstimatorConfig
from hdlr.perception.held_refinement import (
    HeldRefinementConfig,
    held_gradient,
    keep_frame,
    refine_estimate_on_earlier,
    refine_held_pose,
)
from hdlr.perception.pose_estimate import PoseEstimate


def _peg():
    R, _ = cv2.Rodrigues(POSES[1][0])
    return R, POSES[1][1].astype(float)


def _with_clutter(image, R, t, seed):
    """The image with a bright line beside one of the peg's generators, 4-8 px outside it on a
    side and at an offset that differ from image to image: a false edge the search can take."""
    out = image.copy()
    rng = np.random.default_rng(seed)
    tip, back = K @ t, K @ (R @ [0, 0, -280.0] + t)
    a, b = tip[:2] / tip[2], back[:2] / back[2]
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]])
    half = [12.0, 17.0]  # the shaft's half width at the tip and the back (px, roughly)
    side, offset = rng.choice([-1, 1]), rng.uniform(4.0, 8.0)
    p0, p1 = a + side * (half[0] + offset) * n, b + side * (half[1] + offset) * n
    cv2.line(out, tuple(int(v) for v in p0), tuple(int(v) for v in p1), (200, 200, 200), 2)
    return cv2.GaussianBlur(out, (0, 0), 0.7)


def test_keep_frame_keeps_one_per_interval_and_the_newest_count():
    config = HeldRefinementConfig(count=3, interval_s=2.0)
    frames = ()
    for t in np.arange(0.0, 12.0, 0.5):
        frames = keep_frame(frames, float(t), f"g{t}", config)
    assert [t for t, _ in frames] == [6.0, 8.0, 10.0]
    assert keep_frame(frames, 20.0, None, config) == frames  # an image that did not confirm the pose


def test_earlier_images_with_other_clutter_outvote_the_current_images():
    R, t = _peg()
    clean, _ = _render(1, R, t)
    edges, config = object_edges(1), EdgeRefinementConfig(compiled=True)
    X = RigidTransform(RotationMatrix(R), t / 1000.0)
    est = EstimatorConfig()
    earlier = [held_gradient(X, _with_clutter(clean, R, t, seed), K, edges, est) for seed in range(4)]
    assert all(g is not None for g in earlier)
    current = _with_clutter(clean, R, t, 99)
    R0, t0 = _perturbed(R, t, 1.5, [1.0, -1.0, 8.0])
    single = refine_pose_with_edges(R0, t0, current, K, edges, config)
    held = refine_held_pose(R0, t0, current, K, edges, config, earlier)
    assert held.applied, held.reason
    assert np.linalg.norm(held.t_CM_mm - t) < 1.5, held.t_CM_mm - t
    assert _angle(1, held.R_CM, R) < 0.3
    if single.usable:
        assert _angle(1, held.R_CM, R) <= _angle(1, single.R_CM, R) + 0.05


def test_an_image_that_does_not_confirm_the_pose_is_not_kept_and_estimates_without_edges_pass_through():
    R, t = _peg()
    blank = np.full((720, 1280, 3), 50, np.uint8)
    X = RigidTransform(RotationMatrix(R), t / 1000.0)
    est = EstimatorConfig()
    assert held_gradient(X, blank, K, object_edges(1), est) is None
    raw = PoseEstimate(1, X, 0.5, edge_refined=False)
    image, _ = _render(1, R, t)
    g = held_gradient(X, image, K, object_edges(1), est)
    assert refine_estimate_on_earlier(raw, [g], image, K, object_edges(1), est) is raw


def test_refined_estimates_say_so_and_keep_this_images_support():
    R, t = _peg()
    image, _ = _render(1, R, t)
    est = EstimatorConfig()
    edges = object_edges(1)
    X = RigidTransform(RotationMatrix(R), t / 1000.0)
    g = held_gradient(X, image, K, edges, est)
    R0, t0 = _perturbed(R, t, 0.8, [0.5, 0.5, 4.0])
    raw = PoseEstimate(1, RigidTransform(RotationMatrix(R0), t0 / 1000.0), 0.4, edge_refined=True, edge_support=0.5,
                       detection_score=0.8)
    out = refine_estimate_on_earlier(raw, [g], image, K, edges, est)
    assert out.source.endswith("+held") and out.edge_support > 0.9
    assert np.isclose(out.score, 0.4 * out.edge_support / 0.5)
    assert np.linalg.norm(1000.0 * out.X_CO.translation() - t) < 1.0


def test_the_estimator_uses_earlier_images_only_without_depth():
    from hdlr.perception.estimator import PoseEstimatorPipeline

    rgb = EstimatorConfig()
    rgbd = EstimatorConfig(depth_refine=True)
    assert PoseEstimatorPipeline(None, {}, {}, rgb).uses_earlier_images == rgb.held.enabled
    assert not PoseEstimatorPipeline(None, {}, {}, rgbd).uses_earlier_images
