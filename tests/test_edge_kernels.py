"""The compiled twins of the edge refinement (hdlr._edge_kernels, `EdgeRefinementConfig.compiled`)
against the numpy code they replace, piece by piece and whole."""

from dataclasses import replace

import cv2
import numpy as np
import pytest
from test_edge_refinement import POSES, K, _angle, _perturbed, _render

from hdlr import _edge_kernels
from hdlr.perception.edge_models import object_edges
from hdlr.perception.edge_refinement import (
    EdgeRefinementConfig,
    _Problem,
    _robust_step,
    refine_pose_with_edges,
)
from hdlr.perception.edge_search import Gradient, search_edges

POSES_R = {i: (cv2.Rodrigues(r)[0], t) for i, (r, t) in POSES.items()}


def _problem(obj_id, compiled):
    """The refinement's problem on a render of the object at its test pose, gradient over the image."""
    image, _ = _render(obj_id, *POSES_R[obj_id])
    config = EdgeRefinementConfig(compiled=compiled)
    problem = _Problem(image, K, object_edges(obj_id), config, None, ())
    problem.grad = Gradient(image, (0, 0, image.shape[1], image.shape[0]), config.color)
    return problem


@pytest.mark.parametrize("obj_id", [1, 2])
def test_compiled_projection_keeps_the_same_samples_at_the_same_pixels(obj_id):
    R, t = _perturbed(*POSES_R[obj_id], 1.5, [2.0, -1.0, 6.0])
    numpy_, compiled = _problem(obj_id, False), _problem(obj_id, True)
    P_n, uv_n, n_n = numpy_.visible(R, t)
    P_c, uv_c, n_c = compiled.visible(R, t)
    assert len(P_n) > 50 and np.array_equal(P_n, P_c)
    assert np.allclose(uv_n, uv_c, atol=1e-9) and np.allclose(n_n, n_c, atol=1e-9)


@pytest.mark.parametrize("obj_id", [1, 2])
def test_compiled_search_finds_the_same_edges(obj_id):
    R, t = _perturbed(*POSES_R[obj_id], 1.5, [2.0, -1.0, 6.0])
    problem = _problem(obj_id, False)
    _, uv, normals = problem.visible(R, t)
    config = problem.config
    for search_px in (16.0, 4.0, 2.0):
        bounds = (np.where(np.arange(len(uv)) % 3 == 0, -1.5, -np.inf), np.full(len(uv), np.inf))
        for b in (None, bounds):
            offset_n, found_n = search_edges(problem.grad, uv, normals, search_px, config, b)
            offset_c, found_c = search_edges(problem.grad, uv, normals, search_px, replace(config, compiled=True), b)
            # cv2.remap rounds the sampling points to 1/32 px; the compiled bilinear does not.
            agree = found_n == found_c
            assert agree.mean() > 0.97 and found_n.sum() > 50
            both = found_n & found_c
            close = np.abs(offset_n[both] - offset_c[both]) < 0.1
            assert close.mean() > 0.97, (search_px, np.abs(offset_n[both] - offset_c[both]).max())


@pytest.mark.parametrize("obj_id", [1, 2])
def test_compiled_step_is_the_numpy_step(obj_id):
    rng = np.random.default_rng(obj_id)
    R, t = _perturbed(*POSES_R[obj_id], 1.0, [1.0, 2.0, -3.0])
    edges = object_edges(obj_id)
    problem = _problem(obj_id, False)
    P, uv, n = problem.visible(R, t)
    target = np.einsum("ij,ij->i", uv + rng.normal(0, 1.0, (len(uv), 1)) * n, n)
    target[::17] += 30.0  # outliers the Tukey weights drop
    config = EdgeRefinementConfig()
    R_n, t_n = _robust_step(R, t, P, n, target, K, edges.centre_M, edges.symmetry_axis_M, config)
    R_c, t_c = _robust_step(R, t, P, n, target, K, edges.centre_M, edges.symmetry_axis_M,
                            replace(config, compiled=True))
    assert np.linalg.norm(t_n - t) > 0.01  # it moved
    assert np.allclose(R_n, R_c, atol=1e-10) and np.allclose(t_n, t_c, atol=1e-8)
    # Fewer samples than unknowns: both keep the pose.
    R_k, t_k = _robust_step(R, t, P[:3], n[:3], target[:3], K, edges.centre_M, None, replace(config, compiled=True))
    assert np.array_equal(R_k, R) and np.array_equal(t_k, t)


def test_compiled_solve_and_rotation():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    A = A @ A.T + np.eye(6)
    b = rng.normal(size=6)
    x, ok = _edge_kernels._solve(A, b)
    assert ok and np.allclose(x, np.linalg.solve(A, b), atol=1e-12)
    assert not _edge_kernels._solve(np.zeros((5, 5)), b[:5])[1]
    omega = np.array([0.03, -0.2, 0.11])
    assert np.allclose(_edge_kernels._rotation(omega), cv2.Rodrigues(omega)[0], atol=1e-14)
    assert np.array_equal(_edge_kernels._rotation(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("obj_id,dt", [(1, [2.0, -2.0, 12.0]), (2, [4.0, -3.0, 15.0])])
def test_compiled_refinement_ends_where_the_numpy_one_does(obj_id, dt):
    R, t = POSES_R[obj_id]
    image, _ = _render(obj_id, R, t)
    R0, t0 = _perturbed(R, t, 2.0, dt)
    numpy_ = refine_pose_with_edges(R0, t0, image, K, object_edges(obj_id))
    compiled = refine_pose_with_edges(R0, t0, image, K, object_edges(obj_id), EdgeRefinementConfig(compiled=True))
    assert numpy_.applied and compiled.applied, (numpy_.reason, compiled.reason)
    assert np.linalg.norm(compiled.t_CM_mm - numpy_.t_CM_mm) < 0.05
    assert _angle(obj_id, compiled.R_CM, numpy_.R_CM) < 0.01
    assert abs(compiled.support_after - numpy_.support_after) < 0.02
