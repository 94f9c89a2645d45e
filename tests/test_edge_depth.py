"""The held peg refined on its edges and its shaft's depth together (hdlr.perception.edge_depth): depth
brings back a pose the edges alone leave too near, biased or contradicting depth cannot drag the
silhouette off the image's edges, and too little depth keeps the pose."""

import cv2
import numpy as np
import pytest
from flat_render import K, render

from hdlr.models.objects import BOP_MODELS_DIR
from hdlr.perception.bop import load_ply
from hdlr.perception.edge_depth import EdgeDepthConfig, refine_with_edges_and_depth, shaft_depth
from hdlr.perception.edge_models import object_edges
from hdlr.perception.edge_refinement import refine_pose_with_edges
from hdlr.perception.estimator_config import EstimatorConfig
from hdlr.perception.surface_codes import ModelRaycaster

MIN_RANGE_MM = 400.0  # the realistic sensor's minimum range: the peg's back end is nearer


@pytest.fixture(scope="module")
def scene():
    """The peg as the wrist camera sees it (12 deg off its axis, tip 0.46 m away), its image, depth
    (0 = no measurement, under the minimum range) and model."""
    axis = np.array([0.0, np.sin(np.radians(12)), np.cos(np.radians(12))])
    x = np.cross([0.0, 1.0, 0.0], axis)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(axis, x), axis], axis=1)
    t = np.array([30.0, 80.0, 450.0])
    image, _, depth = render({1: (R, t)})
    depth = np.where(np.isfinite(depth) & (depth >= MIN_RANGE_MM), depth, 0.0).astype(np.float32)
    vertices, faces = load_ply(BOP_MODELS_DIR / "obj_000001.ply")
    return dict(R=R, t=t, image=image, depth=depth, caster=ModelRaycaster(vertices, faces), vertices=vertices)


def _joint(scene, R0, t0, depth=None, config=None):
    return refine_with_edges_and_depth(R0, t0, scene["image"], K, object_edges(1),
                                       scene["depth"] if depth is None else depth, scene["caster"],
                                       scene["vertices"], config or EdgeDepthConfig(), 0.6)


def _errors(scene, R, t):
    axis_cos = np.clip(R[:, 2] @ scene["R"][:, 2], -1, 1)
    return float(np.linalg.norm(t - scene["t"])), float(np.degrees(np.arccos(axis_cos)))


def _too_near(scene):
    """A start 50 mm nearer along the ray and 3 deg tilted, and where the edges alone leave it."""
    R0 = cv2.Rodrigues(np.radians(3.0) * np.array([1.0, 0.0, 0.0]))[0] @ scene["R"]
    t0 = scene["t"] * (1 - 50.0 / np.linalg.norm(scene["t"]))
    edges_only = refine_pose_with_edges(R0, t0, scene["image"], K, object_edges(1))
    return edges_only.R_CM, edges_only.t_CM_mm


def test_depth_brings_back_a_pose_the_edges_leave_too_near(scene):
    R, t = _too_near(scene)
    assert _errors(scene, R, t)[0] > 10.0  # the edges alone: a local minimum nearer the camera
    R1, t1, applied, note = _joint(scene, R, t)
    assert applied, note
    error_mm, error_deg = _errors(scene, R1, t1)
    assert error_mm < 1.0 and error_deg < 0.2


def test_a_depth_bias_moves_the_pose_by_at_most_about_the_bias(scene):
    # The realistic sensor's per-case bias at the peg's range is a few mm: the pose follows the
    # depth along the ray, the silhouette keeps it on the image's edges.
    biased = np.where(scene["depth"] > 0, scene["depth"] + 5.0, 0.0).astype(np.float32)
    R, t = _too_near(scene)
    R1, t1, applied, note = _joint(scene, R, t, depth=biased)
    assert applied, note
    error_mm, error_deg = _errors(scene, R1, t1)
    assert error_mm < 8.0 and error_deg < 0.6


def test_depth_that_contradicts_the_silhouette_is_refused(scene):
    # Depth 60 mm beyond the peg the image shows (another surface, a wrong depth map): the joint
    # pose would leave the image's edges, so the edge-refined pose is kept.
    far = np.where(scene["depth"] > 0, scene["depth"] + 60.0, 0.0).astype(np.float32)
    R1, t1, applied, note = _joint(scene, scene["R"], scene["t"], depth=far)
    assert not applied and "not confirmed" in note
    np.testing.assert_array_equal(t1, scene["t"])


def test_outlying_depth_pixels_do_not_move_the_pose(scene):
    # A fifth of the shaft's pixels measure the background (flying pixels, multipath).
    noisy = scene["depth"].copy()
    v, u = np.nonzero(noisy > 0)
    pick = np.random.default_rng(0).random(len(v)) < 0.2
    noisy[v[pick], u[pick]] += np.random.default_rng(1).uniform(20.0, 90.0, pick.sum()).astype(np.float32)
    R, t = _too_near(scene)
    R1, t1, applied, note = _joint(scene, R, t, depth=noisy)
    assert applied, note
    error_mm, error_deg = _errors(scene, R1, t1)
    assert error_mm < 1.5 and error_deg < 0.3


@pytest.mark.parametrize("kind", ["none", "nan"])
def test_no_usable_depth_keeps_the_pose(scene, kind):
    depth = np.zeros_like(scene["depth"]) if kind == "none" else np.full_like(scene["depth"], np.nan)
    R, t = _too_near(scene)
    R1, t1, applied, note = _joint(scene, R, t, depth=depth)
    assert not applied and note == "too few shaft depth points"
    np.testing.assert_array_equal(t1, t)
    assert shaft_depth(R, t, depth, K, scene["caster"], scene["vertices"], 20.0, 280.0, 4.0, EdgeDepthConfig()) is None


def test_the_estimator_runs_it_by_default_and_can_turn_it_off():
    assert EstimatorConfig().edge_depth.enabled
    from hdlr.scenario import load_scenario

    scenario = load_scenario(None, data=["{perception: {network: {edge_depth: {enabled: false}}}}"])
    assert not scenario.perception.network.edge_depth.enabled
    with pytest.raises(Exception, match="px_per_mn"):
        load_scenario(None, data=["{perception: {network: {edge_depth: {px_per_mn: 1.0}}}}"])


def test_a_pose_off_along_its_axis_slides_back_to_the_shafts_end(scene):
    # 15 mm along its own axis beyond the real tip, the pose's shaft covers the real one: no shaft
    # point moves, only where the shaft's depth points end tells.
    import dataclasses

    from hdlr.perception.edge_depth import _slide_to_shaft_end

    R, t = scene["R"], scene["t"]
    everything = dataclasses.replace(EdgeDepthConfig(), max_points=1 << 30)
    config = EdgeDepthConfig()

    def slide(t0, support=0.0):
        term = shaft_depth(R, t0, scene["depth"], K, scene["caster"], scene["vertices"], 20.0, 280.0, 4.0, everything)
        return _slide_to_shaft_end(R, t0, support, scene["image"], K, object_edges(1), config, term, 4.0)

    _, t_slid, moved = slide(t + 15.0 * R[:, 2])
    assert moved < -8.0 and np.linalg.norm(t_slid - t) < 3.0
    assert slide(t + 15.0 * R[:, 2], support=1.01)[2] == 0.0  # only where the edges agree better
    assert slide(t)[2] == 0.0  # at the truth the shaft's depth ends where the model's does
    no_points = dataclasses.replace(config, slide_min_mm=0.0)
    assert _slide_to_shaft_end(R, t, 0.0, scene["image"], K, object_edges(1), no_points, None, 4.0)[2] == 0.0
