"""The held peg's pose refined on the image's edges and its shaft's depth points together.

Seen some 10 deg off its axis, the peg's silhouette (two shaft generators and the tip's arc) is
nearly the same for a one-parameter family of poses: nearer and tilted, or farther and tilted the
other way (a realistic test case, seed 707 case 19: from the true pose the edge refinement slid
57 mm nearer and 6.7 deg tilted with more edge support, 0.87 against 0.83, the silhouettes equal to
a pixel; docs/perception.md). RGB cannot choose within the family; the shaft's depth points can,
because the family's members put the shaft at different ranges. Ray scaling (the depth guard) moves
the pose along its viewing ray, which is not the family's direction.

`refine_with_edges_and_depth` runs the edge refinement (hdlr.perception.edge_refinement) with the
shaft's depth points as further residuals: each measured point's distance from the shaft's axis
minus the radius (point to cylinder), robustly weighted (Tukey), scaled to pixels by
`px_per_mm`. Along the directions the edges fix, the edges dominate; along the family, where they
hardly constrain the pose, the depth does. Only pixels the model's shaft covers at the start pose
are used (the peg is nearest the camera: nothing stands in front of it); the tip's face and chamfer
are left to the edges.
"""

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from hdlr.perception.edge_refinement import EdgeRefinementConfig, edge_support, refine_pose_with_edges
from hdlr.perception.primitive_fits import backproject, model_pixels


@dataclass
class EdgeDepthConfig:
    """Settings of the joint edge and depth refinement of a cylinder-shaft object."""

    # The held peg's edge-refined pose is refined so when a depth image is given (RGB-D mode).
    enabled: bool = True
    # A depth residual of 1 mm counts as this many pixels of edge residual.
    px_per_mm: float = 0.25
    # Depth points used (evenly spaced subset of the shaft's pixels) and the fewest that make a term.
    max_points: int = 300
    min_points: int = 20
    # The depth is taken as absolute: a free per-look range offset (immune to the sensor's per-case
    # bias, blind to range-only errors) left more poses wrong on 41 development looks (> 15 mm: 4
    # against 2; docs/perception.md "Session 13").
    # Robust scale of the depth residuals: at least this (mm); Tukey constant.
    min_scale_mm: float = 1.5
    tukey_c: float = 4.685
    # Points whose measured depth differs from the start pose's rendered depth by more are not the
    # shaft's (mm): the family's members lie up to ~60 mm apart in range.
    max_difference_mm: float = 100.0
    # Where the shaft's depth and the start pose disagree in range by more than this (mm), the joint
    # refinement also starts from the pose moved along its ray onto the depth: on a development
    # look the edges had slid 56 mm nearer and 6.4 deg tilted, too far for the joint refinement to
    # come back from (its edge support fell 0.91 -> 0.76); from the ray-scaled start, 0.5 mm off.
    ray_start_mm: float = 4.0
    # The edge search of the joint refinement (px): the start is already on the image's edges.
    edges: EdgeRefinementConfig = field(default_factory=lambda: EdgeRefinementConfig(
        search_px=6.0, levels=4, steps_per_match=4))
    # The shaft's end in depth: the `end_quantile` of its valid points' positions along the axis
    # (within `end_band_mm` of the surface). Where it lies more than `slide_min_mm` short of the
    # pose's shaft end, and the pose slid along its axis by that much has more edge support, the slid
    # pose is taken (0: off). At the true poses of 41 development looks the quantile lay 0.6 mm
    # beyond to 5.8 mm short of the model's end (one look 27 mm beyond: a flying pixel); three
    # looks 13-19 mm off along the axis slid to 0.4-4.0 mm.
    end_quantile: float = 0.99
    end_band_mm: float = 3.0
    slide_min_mm: float = 8.0
    # The joint pose may lose this much edge support against the start (a member of the family
    # can have more support than the truth: 0.87 against 0.83 in the case above).
    support_slack: float = 0.06


@dataclass
class ShaftDepth:
    """Depth residuals of a shaft (a cylinder about the model's z axis, radius `radius` mm, between
    z_lo and z_hi mm) for the points X_C (N, 3, mm, camera frame)."""

    X_C: np.ndarray
    radius: float
    z_lo: float
    z_hi: float
    config: EdgeDepthConfig
    # The median of measured minus model depth at the start pose and the model's median depth (mm).
    range_shift_mm: float = 0.0
    range_mm: float = 1.0

    def distances(self, R, t):
        """(signed distance of each point from the surface (mm), on-shaft mask, foot points on the axis)."""
        a = R[:, 2]
        q = self.X_C - t
        along = q @ a
        radial = q - np.outer(along, a)
        r = np.linalg.norm(radial, axis=1)
        on = (along > self.z_lo) & (along < self.z_hi) & (r > 1e-6)
        return r - self.radius, on, radial, t + np.outer(along, a)

    def _rows(self, R, t):
        """(distances (mm), Tukey weights, radial unit vectors, foot points) of the on-shaft points, or None."""
        d, on, radial, foot = self.distances(R, t)
        if np.count_nonzero(on) < self.config.min_points:
            return None
        d, u, foot = d[on], radial[on] / (d[on] + self.radius)[:, None], foot[on]
        scale = max(1.4826 * float(np.median(np.abs(d))), self.config.min_scale_mm)
        z = d / (self.config.tukey_c * scale)
        return d, np.where(np.abs(z) < 1, (1 - z * z) ** 2, 0.0), u, foot

    def residual_mm(self, R, t) -> float:
        """Median absolute distance of the on-shaft points from the surface (mm); inf without enough points."""
        rows = self._rows(R, t)
        return float("inf") if rows is None else float(np.median(np.abs(rows[0])))

    def __call__(self, R, t, c, B):
        """Rows (J, e, w) for the edge refinement's step (rotation about c in basis B, then translation)."""
        rows = self._rows(R, t)
        if rows is None:
            return np.zeros((0, B.shape[1] + 3)), np.zeros(0), np.zeros(0)
        r, w, u, foot = rows
        # d(distance) = -u . (omega x (foot - c) + v) = -((foot - c) x u) . omega - u . v.
        J = -np.hstack([np.cross(foot - c, u) @ B, u])
        k = self.config.px_per_mm
        return k * J, k * r, w


def shaft_depth(R, t, depth_mm, K, raycaster, vertices, radius, length, chamfer, config: EdgeDepthConfig):
    """The shaft's depth points seen at pose (R, t mm): pixels whose ray hits the model's shaft,
    measured depth valid and within `max_difference_mm` of the model's; None if too few."""
    uv = model_pixels(raycaster, vertices, R, t, K, depth_mm.shape, max_pixels=40000)
    if len(uv) < config.min_points:
        return None
    hit, p_M = raycaster.cast(uv, K, R, t)
    on_shaft = hit & (np.abs(np.hypot(p_M[:, 0], p_M[:, 1]) - radius) < 0.5) & (p_M[:, 2] < -chamfer)
    uv, p_M = uv[on_shaft], p_M[on_shaft]
    u, v = uv[:, 0].astype(int), uv[:, 1].astype(int)
    z = np.asarray(depth_mm)[v, u].astype(np.float64)
    z_model = (p_M @ R.T + t)[:, 2]
    ok = np.isfinite(z) & (z > 0) & (np.abs(z - z_model) < config.max_difference_mm)
    if np.count_nonzero(ok) < config.min_points:
        return None
    keep = np.flatnonzero(ok)
    keep = keep[np.linspace(0, len(keep) - 1, min(len(keep), config.max_points)).astype(int)]
    X = backproject(uv[keep, 0], uv[keep, 1], z[keep], K)
    return ShaftDepth(X, radius, -length + 1.0, -chamfer - 0.5, config, float(np.median(z[ok] - z_model[ok])),
                      float(np.median(z_model[ok])))


def refine_with_edges_and_depth(R, t, rgb, K, edges, depth_mm, raycaster, vertices, config: EdgeDepthConfig,
                                min_support: float):
    """(R, t, applied, note) of the peg's pose refined jointly on edges and shaft depth from its
    edge-refined pose (R, t mm; `raycaster` and `vertices` its model's), and also from that pose
    moved along its ray onto the depth (ray scaling) where the two disagree in range. Kept as it is
    unless a joint pose is confirmed by the edges (support at least `min_support` and within
    `support_slack` of the start's) and nearer the depth points; of several, the nearest wins."""
    from hdlr.models.objects import PegGeometry

    peg = PegGeometry()
    shaft = lambda R_, t_, cfg=config: shaft_depth(R_, t_, depth_mm, K, raycaster, vertices,  # noqa: E731
                                                   500.0 * peg.diameter, 1000.0 * peg.length,
                                                   1000.0 * peg.chamfer, cfg)
    term = shaft(R, t)
    if term is None:
        return R, t, False, "too few shaft depth points"
    before = term.residual_mm(R, t)
    support0 = edge_support(R, t, rgb, K, edges, config.edges)[0]
    starts = [(R, t)]
    if abs(term.range_shift_mm) > config.ray_start_mm:
        t_ray, moved = t, term
        for _ in range(3):  # ray scaling, re-cast at each shifted pose
            t_ray = t_ray * (1.0 + moved.range_shift_mm / moved.range_mm)
            moved = shaft(R, t_ray)
            if moved is None or abs(moved.range_shift_mm) < 0.5:
                break
        starts.append((R, t_ray))
    best, notes = None, []
    for R0, t0 in starts:
        result = refine_pose_with_edges(R0, t0, rgb, K, edges, config.edges, None, [], extra=term,
                                        support_slack=config.support_slack)
        if not result.applied:
            notes.append(result.reason)
            continue
        support1 = edge_support(result.R_CM, result.t_CM_mm, rgb, K, edges, config.edges)[0]
        after = term.residual_mm(result.R_CM, result.t_CM_mm)
        if support1 < max(min_support, support0 - config.support_slack) or not after < before:
            notes.append(f"joint pose not confirmed (support {support0:.2f} -> {support1:.2f}, "
                         f"depth {before:.1f} -> {after:.1f} mm)")
        elif best is None or after < best[2]:
            best = (result.R_CM, result.t_CM_mm, after, support1)
    R1, t1, note = (R, t, "; ".join(notes)) if best is None else (best[0], best[1],
                                                                   f"depth {before:.1f} -> {best[2]:.1f} mm")
    R1, t1, slid = _slide_to_shaft_end(R1, t1, support0 if best is None else best[3], rgb, K, edges, config,
                                       shaft(R1, t1, dataclasses.replace(config, max_points=1 << 30)),
                                       1000.0 * peg.chamfer)
    if slid:
        return R1, t1, True, f"{note}; slid {slid:+.1f} mm along the axis onto the shaft's end in depth"
    return R1, t1, best is not None, note


def _slide_to_shaft_end(R, t, support, rgb, K, edges, config: EdgeDepthConfig, term, chamfer):
    """(R, t, slide mm or 0) of the pose moved along the peg's axis to where the shaft's depth points
    end, where they end more than `slide_min_mm` short of the pose's shaft and the slid pose has
    more edge support. A pose off along its own axis moves no shaft point (the joint refinement
    cannot see it); only the tip's arc and the shaft's end can."""
    if term is None or config.slide_min_mm <= 0:
        return R, t, 0.0
    a = R[:, 2]
    q = term.X_C - t
    along = q @ a
    on = np.abs(np.linalg.norm(q - np.outer(along, a), axis=1) - term.radius) < config.end_band_mm
    if np.count_nonzero(on) < config.min_points:
        return R, t, 0.0
    slide = float(np.quantile(along[on], config.end_quantile)) + chamfer  # the shaft ends at -chamfer
    if slide > -config.slide_min_mm:
        return R, t, 0.0
    t_slid = t + slide * a
    if edge_support(R, t_slid, rgb, K, edges, config.edges)[0] <= support:
        return R, t, 0.0
    return R, t_slid, slide
