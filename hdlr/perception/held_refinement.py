"""Edge refinement of a held object on several images at once (hdlr.perception.edge_refinement).

The peg is held by the wrist flange that also carries the camera, so its pose in the camera frame
C is the same in every image of a case (its mount and the camera's are rigid; only their unknown
offsets are seeded). One image's contour leaves the peg a family of poses (seen near its own axis,
a pitch about its tip changes little but the shaft's taper), and which member an image's edges
pick depends on what lies behind the peg: the slab's hole rims behind its tip in the last looks,
the ground in the first. Refined on the stacked contour residuals of several earlier images with
different backgrounds, the clutter of each is outvoted by the others, while the true contour is
where every image has its edge.

`held_gradient` cuts an image's colour gradient around the held object's contour where the image
confirms the pose, `keep_frame` keeps one per `interval_s` (the newest `count`), and
`refine_held_pose` runs the coarse-to-fine robust refinement of edge_refinement on all of them and
the current image together.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np

from hdlr.perception.edge_refinement import (
    EdgeRefinementConfig,
    EdgeRefinementResult,
    _Problem,
    _robust_step,
    _within_limits,
    prepare_problem,
)
from hdlr.perception.edge_search import Gradient, search_edges


@dataclass
class HeldRefinementConfig:
    """Multi-image refinement of the held peg (estimator: `EstimatorConfig.held`)."""

    # Off: each look's peg pose is its own image's. Only without depth (with depth, the peg's edges
    # and depth points are refined together: hdlr.perception.edge_depth).
    enabled: bool = True
    # Earlier images kept, and the least time between two kept ones (s).
    count: int = 8
    interval_s: float = 4.0
    # Margin (px) of a kept gradient window around the held object's contour.
    margin_px: float = 40.0


def held_gradient(X_CO, image, K, edges, config):
    """The image's gradient in a window `config.held.margin_px` around the object's contour at X_CO
    (a RigidTransform, m), or None where fewer than `config.min_verification` of its contour samples
    lie on the image's edges. `config`: the EstimatorConfig."""
    edge_config = config.edges
    problem = _Problem(np.asarray(image), np.asarray(K, dtype=np.float64), edges, edge_config, None, ())
    R, t = X_CO.rotation().matrix(), 1000.0 * np.asarray(X_CO.translation(), dtype=np.float64)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and t[2] > 0):
        return None
    _, uv, _ = problem.visible(R, t)
    window = problem.window(uv, config.held.margin_px) if len(uv) >= edge_config.min_matches else None
    if window is None:
        return None
    problem.grad = Gradient(problem.image, window, edge_config.color)
    support, _ = problem.support(R, t)
    return problem.grad if support >= config.min_verification else None


def frame_due(frames: tuple, time_s: float, config: HeldRefinementConfig) -> bool:
    """Whether an image at time_s is kept: none is, or the newest kept one is `interval_s` older."""
    return not frames or time_s >= frames[-1][0] + config.interval_s


def keep_frame(frames: tuple, time_s: float, gradient, config: HeldRefinementConfig) -> tuple:
    """`frames` ((time, Gradient), ... oldest first) with this image's gradient appended where one
    is due (`frame_due`), the newest `count` kept."""
    if gradient is None or not frame_due(frames, time_s, config):
        return frames
    return (tuple(frames) + ((float(time_s), gradient),))[-max(1, config.count):]


def refine_held_pose(R_CM, t_CM_mm, image, K, edges, config: EdgeRefinementConfig, earlier: list[Gradient]
                     ) -> EdgeRefinementResult:
    """The pose refined on the current image's edges and those of `earlier` images' gradients (the
    same camera, the object at the same pose in each); the input pose where it cannot be refined.
    The result must be supported by the images' edges at least as well as the start, on average over
    the images: the current image alone can support a wrong member of the family better than the
    truth (its clutter is what the others outvote). Support (before, after) is the current image's."""
    R0 = np.asarray(R_CM, dtype=np.float64)
    t0 = np.asarray(t_CM_mm, dtype=np.float64).reshape(3)
    K = np.asarray(K, dtype=np.float64)
    keep = lambda reason, **kw: EdgeRefinementResult(R0, t0, False, reason=reason, **kw)  # noqa: E731
    problem, reason = prepare_problem(R0, t0, image, K, edges, config)
    if reason:
        return keep(reason)
    ranges = config.search_ranges()
    support0, _ = problem.support(R0, t0)
    gradients = [problem.grad, *earlier]
    common0 = _common_support(problem, gradients, R0, t0)
    R, t, matches = R0.copy(), t0.copy(), 0
    for search_px in ranges:
        for _ in range(config.matches_per_level):
            P, uv, normals = problem.visible(R, t)
            if len(P) < config.min_matches:
                return keep(f"too few visible contour samples ({len(P)})", support_before=support0)
            bounds = problem.bounds(uv, normals, search_px)
            stacked = []
            for grad in gradients:
                offset, found = search_edges(grad, uv, normals, search_px, config, bounds)
                if found.sum() >= max(config.min_matches, config.min_match_fraction * len(P)):
                    n = normals[found]
                    stacked.append((P[found], n, np.einsum("ij,ij->i", uv[found] + offset[found, None] * n, n)))
            if not stacked:
                return keep("too few edge matches in every image", support_before=support0)
            matches = sum(len(s[0]) for s in stacked)
            P_s, n_s, target = (np.concatenate(x) for x in zip(*stacked))
            for _ in range(config.steps_per_match):
                R, t = _robust_step(R, t, P_s, n_s, target, K, edges.centre_M, edges.symmetry_axis_M, config)
            if not _within_limits(R, t, R0, t0, config):
                return keep("edge refinement diverged (jump beyond the limits)", matches=matches,
                            support_before=support0)
    common1 = _common_support(problem, gradients, R, t)
    if common1 < common0:
        return keep(f"edge support over the images fell ({common0:.2f} -> {common1:.2f})", matches=matches,
                    support_before=support0, kept_start=True)
    support1, _ = problem.support(R, t)
    return EdgeRefinementResult(R, t, True, matches, support0, support1)


def _common_support(problem, gradients, R, t) -> float:
    """The mean over the images and the pose's contour samples of 1 - (d / support_px)^2 for a
    sample whose edge lies d <= support_px away, else 0: the support fraction made smooth, so
    that it ranks poses whose samples are all near an edge by how near."""
    config = problem.config
    _, uv, normals = problem.visible(R, t)
    if len(uv) == 0:
        return 0.0
    bounds = problem.bounds(uv, normals, config.min_search_px)
    fractions = []
    for grad in gradients:
        offset, found = search_edges(grad, uv, normals, config.min_search_px, config, bounds)
        fractions.append(float(np.mean(np.where(found, np.maximum(0.0, 1.0 - (offset / config.support_px) ** 2), 0.0))))
    return float(np.mean(fractions))


def refine_estimate_on_earlier(estimate, gradients, rgb, K, edges, config):
    """A look's edge-refined PoseEstimate refined again on its image and the earlier ones' gradients
    together (source `+held`; score and edge support this image's), or the estimate as it was
    where that fails or this image's edges no longer confirm the pose. `config`: the EstimatorConfig."""
    from pydrake.math import RigidTransform, RotationMatrix

    from hdlr.perception.look_geometry import orthonormal

    if not estimate.ok or not estimate.edge_refined or not gradients:
        return estimate
    X = estimate.X_CO
    result = refine_held_pose(X.rotation().matrix(), 1000.0 * np.asarray(X.translation()), rgb, K, edges,
                              config.edges, list(gradients))
    if not result.applied or result.support < config.min_verification:
        return estimate
    X_CO = RigidTransform(RotationMatrix(orthonormal(result.R_CM)), np.asarray(result.t_CM_mm) / 1000.0)
    return dataclasses.replace(estimate, X_CO=X_CO, source=estimate.source + "+held", edge_support=result.support,
                               score=float(estimate.score * result.support / max(estimate.edge_support, 1e-9)))
