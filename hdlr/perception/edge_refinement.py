"""RGB-only, model-based edge refinement of a pose (a RAPID / moving-edges contour tracker).

From the current pose the model's visible contour edges are projected and sampled every few pixels:
- peg (O1): the two silhouette generators of the shaft and the silhouette parts of the three rims
  (back face, shaft/chamfer, chamfer/tip face);
- slab (O2): the outer rectangle of the front face, the back rectangle's edges where a side face is
  seen (silhouette), and the front rims of the holes.
An edge of the convex parts is visible when one of its two faces faces the camera. Samples outside
the image, whose face side the pose network's mask does not call the object's, or that another
object's mask covers, are dropped. Each sample searches along its image normal (+-N px, 1 px steps,
full resolution) for the strongest colour-gradient edge whose direction matches the normal (with a
mild prior towards the prediction), located to subpixel by a parabola; with `partner_bounds` (fine
levels only) a sample's search stops halfway to the next parallel model edge. A robust (Tukey IRLS)
Levenberg-Marquardt step of the 6D pose then minimises the point-to-edge-line distances along the
normals; matches are redone at the new pose, coarse to fine (N, N/2, N/4). The peg's spin about its
axis is not a parameter (5 DOF), so its symmetry is harmless.

Guards: too few matches, a jump beyond the limits, or fewer samples on an edge (within
`support_px`) at the result than at the input keep the input pose (`applied=False`, with the reason).
"""

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hdlr import _edge_kernels, _kernels
from hdlr.kinematics import rotation_angle
from hdlr.perception.edge_models import ObjectEdges, image_directions, project_points
from hdlr.perception.edge_search import Gradient, search_edges


@dataclass
class EdgeRefinementConfig:
    """Settings of the edge refinement (pixels of the full-resolution image)."""

    # Search range along each sample's normal at the first level; the levels halve it (not below min):
    # 16, 8, 4, 3 px (chosen on data/val720 against 12/6/3 with two matchings per level: as good, faster).
    search_px: float = 16.0
    levels: int = 4
    min_search_px: float = 3.0
    # Re-projections (new matches) per level, and robust Gauss-Newton steps per matching.
    matches_per_level: int = 1
    steps_per_match: int = 3
    # Distance between contour samples along the projected edges, widened so that there are at most
    # about `max_samples` (speed).
    sample_step_px: float = 4.0
    max_samples: int = 250
    # Weakest edge taken (directional colour derivative, intensity levels per pixel; a step of 2x this).
    min_gradient: float = 6.0
    # The edge's gradient must be within acos(this) of the predicted normal (26 deg; 0.9 against 0.8
    # on data/val720: slightly better).
    min_direction_cos: float = 0.9
    # Prior on the edge's offset from the prediction: a Gaussian of this times the search range.
    distance_sigma: float = 1.0
    # Colour gradient (all three channels) or grayscale.
    color: bool = True
    # Tukey constant (times the robust residual scale) and the least residual scale (px).
    tukey_c: float = 4.685
    min_scale_px: float = 0.5
    # Levenberg-Marquardt damping (relative to the normal matrix' diagonal).
    damping: float = 1e-3
    # Fewest matched samples, absolute and as a fraction of the visible ones.
    min_matches: int = 20
    min_match_fraction: float = 0.2
    # A refinement moving the pose further than this is rejected.
    max_translation_mm: float = 100.0
    max_rotation_deg: float = 20.0
    # A sample "is on an edge" when an edge lies within this (px): the result must have at least as many.
    support_px: float = 1.5
    # Mask tests: the face side is probed this far (px, at least one mask cell) from the edge.
    mask_offset_px: float = 3.0
    mask_threshold: float = 0.5
    # Each sample's search stops halfway to the next visible model edge along its normal (a parallel
    # edge within `partner_angle_cos`), so that two model edges a few pixels apart (a slab side face
    # seen nearly edge-on: its front crease and its back silhouette) do not both take the stronger
    # image edge (docs/perception.md, "Partner bounds"). On in the pose tracker; off in the
    # estimator until the loop's campaigns are rerun with it (`hdlr evaluate --partner-bounds`).
    partner_bounds: bool = False
    partner_angle_cos: float = 0.8
    # ... at the levels searching at most this far (px): the coarser levels keep their full range, so
    # a pose off by more than half a side face's width can still come back (bounded from the first
    # level on, a tracked slab slid into a wrong basin 1.2 deg off near the end of the sweep).
    partner_bounds_search_px: float = 4.0
    # The samples' projection, the edge search and the Gauss-Newton steps by their compiled twins
    # (hdlr._edge_kernels): a tracked frame ~2x faster. They agree with the numpy code to rounding
    # (the search's bilinear sampling is exact where cv2.remap rounds to 1/32 px), not bit for bit:
    # on in the pose tracker; off in the estimator, whose look-then-move campaigns ran on numpy.
    compiled: bool = False

    def search_ranges(self) -> list:
        return [max(self.min_search_px, self.search_px / 2 ** k) for k in range(max(1, self.levels))]


@dataclass
class EdgeRefinementResult:
    R_CM: np.ndarray
    t_CM_mm: np.ndarray
    applied: bool
    matches: int = 0
    support_before: float = 0.0
    support_after: float = 0.0
    reason: str = ""
    # The refinement did not improve the start's support, so the start pose is kept (R_CM, t_CM_mm);
    # the start itself is as confirmed by the image as support_before says.
    kept_start: bool = False

    @property
    def usable(self) -> bool:
        """A pose the image's edges were measured on: refined, or a start the refinement kept."""
        return self.applied or self.kept_start

    @property
    def support(self) -> float:
        """The edge support of the returned pose."""
        return self.support_after if self.applied else (self.support_before if self.kept_start else 0.0)


class MaskSampler:
    """Bilinear look-up of a network's mask probability map (n x n) at full-resolution image points."""

    def __init__(self, prob: np.ndarray, affine: np.ndarray):
        self.prob = np.asarray(prob, dtype=np.float32)
        self.affine = np.asarray(affine, dtype=np.float64)  # 2x3: image pixel -> mask pixel
        self.cell_px = 1.0 / max(abs(self.affine[0, 0]), 1e-9)

    @classmethod
    def from_crop(cls, prob, crop_w, s: float) -> "MaskSampler":
        """The map of a crop `crop_w` (a SquareCrop of the working image, scaled s from the full image)."""
        n = np.asarray(prob).shape[-1]
        to_working = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0.0, 0.0, 1.0]])
        return cls(prob, crop_w.affine(n) @ to_working)

    def __call__(self, uv: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        q = uv @ self.affine[:, :2].T + self.affine[:, 2]
        out = cv2.remap(self.prob, q[:, 0].astype(np.float32)[None], q[:, 1].astype(np.float32)[None],
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        return out.reshape(-1)


class _Problem:
    def __init__(self, image, K, edges: ObjectEdges, config, mask, occluders):
        self.K, self.edges, self.config = K, edges, config
        self.mask, self.occluders = mask, list(occluders or ())
        self.h, self.w = image.shape[:2]
        self.image = image
        self.grad = None
        self.prepared = None
        self.spacing_px = config.sample_step_px

    def visible(self, R, t):
        """(P_M, uv, normals) of the samples that can be matched at pose (R, t)."""
        if self.prepared is None:
            step = self.config.sample_step_px
            self.prepared = self.edges.prepare(R, t, self.K, step)
            count = len(self.edges.samples(self.prepared, R, t)[0])
            if count > self.config.max_samples:
                self.spacing_px = step * count / self.config.max_samples
                self.prepared = self.edges.prepare(R, t, self.K, self.spacing_px)
        P, T, D = self.edges.samples(self.prepared, R, t)
        if len(P) == 0:
            return P, np.zeros((0, 2)), np.zeros((0, 2))
        margin = 2.0
        cfg = self.config
        if cfg.compiled:
            K = self.K
            uv, normals, side, keep = _edge_kernels.project_samples(
                *(np.ascontiguousarray(a, dtype=np.float64) for a in (P, T, D, R, t)), float(K[0, 0]),
                float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), float(self.w), float(self.h), margin)
            P, uv, normals, side = P[keep], uv[keep], normals[keep], side[keep]
            keep = np.ones(len(P), dtype=bool)
        else:
            X, uv = project_points(P, R, t, self.K)
            tangent, tlen = image_directions(X, T @ R.T, self.K)
            inward, _ = image_directions(X, D @ R.T, self.K)
            normals = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
            side = np.sign(np.einsum("ij,ij->i", normals, inward))
            keep = (X[:, 2] > 1.0) & (tlen > 1e-9) & (side != 0)
            keep &= (uv[:, 0] >= margin) & (uv[:, 0] <= self.w - 1 - margin)
            keep &= (uv[:, 1] >= margin) & (uv[:, 1] <= self.h - 1 - margin)
        if self.mask is not None:
            d = max(cfg.mask_offset_px, self.mask.cell_px)
            keep &= self.mask(uv + d * side[:, None] * normals) > cfg.mask_threshold
        for other in self.occluders:
            d = max(cfg.mask_offset_px, other.cell_px)
            covered = np.maximum(other(uv), np.maximum(other(uv + d * normals), other(uv - d * normals)))
            keep &= covered <= cfg.mask_threshold
        return P[keep], uv[keep], normals[keep]

    def bounds(self, uv, normals, search_px):
        """The samples' search bounds (partner_bounds) for a search of search_px, or None: the config
        turns them off, or the level searches wider than `partner_bounds_search_px`."""
        if not self.config.partner_bounds or search_px > self.config.partner_bounds_search_px:
            return None
        return _kernels.partner_bounds(np.ascontiguousarray(uv, dtype=np.float64),
                                       np.ascontiguousarray(normals, dtype=np.float64),
                                       float(self.spacing_px), float(self.config.partner_angle_cos))

    def window(self, uv, pad):
        lo = np.floor(uv.min(axis=0) - pad).astype(int)
        hi = np.ceil(uv.max(axis=0) + pad).astype(int) + 1
        x0, y0 = max(0, lo[0]), max(0, lo[1])
        x1, y1 = min(self.w, hi[0]), min(self.h, hi[1])
        return (x0, y0, x1, y1) if x1 - x0 > 4 and y1 - y0 > 4 else None

    def support(self, R, t):
        """(fraction of visible samples with an edge within support_px, visible samples)."""
        P, uv, normals = self.visible(R, t)
        if len(P) == 0:
            return 0.0, 0
        offset, found = search_edges(self.grad, uv, normals, self.config.min_search_px, self.config,
                                self.bounds(uv, normals, self.config.min_search_px))
        return float(np.mean(found & (np.abs(offset) <= self.config.support_px))), len(P)


def prepare_problem(R0, t0, image, K, edges: ObjectEdges, config: EdgeRefinementConfig, mask=None, occluders=()):
    """(the refinement's problem with its image gradient around the contour at the start pose (R0,
    t0 mm), '') or (None, why the pose cannot be refined)."""
    if image is None or np.asarray(image).ndim not in (2, 3) or min(np.asarray(image).shape[:2]) < 8:
        return None, "no usable image"
    image = np.asarray(image)
    if image.dtype != np.uint8 and not np.all(np.isfinite(image)):
        return None, "image contains NaN or infinite values"
    if not (np.all(np.isfinite(R0)) and np.all(np.isfinite(t0)) and t0[2] > 0):
        return None, "input pose not finite or behind the camera"
    problem = _Problem(image, K, edges, config, mask, occluders)
    P, uv, _ = problem.visible(R0, t0)
    if len(P) < config.min_matches:
        return None, f"too few visible contour samples ({len(P)})"
    window = problem.window(uv, config.search_ranges()[0] + 24.0)
    if window is None:
        return None, "contour outside the image"
    problem.grad = Gradient(image, window, config.color)
    if problem.grad.peak < config.min_gradient:
        return None, "featureless image (no gradient)"
    return problem, ""


def refine_pose_with_edges(R_CM, t_CM_mm, image, K, edges: ObjectEdges, config: EdgeRefinementConfig | None = None,
                           mask: MaskSampler | None = None, occluders=(), extra=None,
                           support_slack: float = 0.0) -> EdgeRefinementResult:
    """The pose (R_CM, t_CM mm) refined on the image's edges; the input pose when it cannot be.

    image: (H, W, 3) RGB or (H, W) grayscale, full resolution, K its camera matrix; `mask` the
    object's network mask (its face side must be the object's), `occluders` other objects' masks.
    `extra(R, t, c, B)`: further residuals minimised jointly with the edges' (hdlr.perception.
    edge_depth: the peg's depth points), (J (n, dof), e (n,), weights (n,)) in pixel units for the
    step's parameters (rotation about c in the basis B, then translation); the result may then lose
    up to `support_slack` of the start's edge support.
    """
    config = config or EdgeRefinementConfig()
    R0 = np.asarray(R_CM, dtype=np.float64)
    t0 = np.asarray(t_CM_mm, dtype=np.float64).reshape(3)
    K = np.asarray(K, dtype=np.float64)
    keep = lambda reason, **kw: EdgeRefinementResult(R0, t0, False, reason=reason, **kw)  # noqa: E731
    problem, reason = prepare_problem(R0, t0, image, K, edges, config, mask, occluders)
    if reason:
        return keep(reason)
    ranges = config.search_ranges()
    support0, _ = problem.support(R0, t0)
    axis = edges.symmetry_axis_M
    R, t = R0.copy(), t0.copy()
    matches = 0
    for search_px in ranges:
        for _ in range(config.matches_per_level):
            P, uv, normals = problem.visible(R, t)
            if len(P) < config.min_matches:
                return keep(f"too few visible contour samples ({len(P)})", support_before=support0)
            offset, found = search_edges(problem.grad, uv, normals, search_px, config,
                                    problem.bounds(uv, normals, search_px))
            matches = int(found.sum())
            if matches < max(config.min_matches, config.min_match_fraction * len(P)):
                return keep(f"too few edge matches ({matches} of {len(P)})", matches=matches, support_before=support0)
            P, n = P[found], normals[found]
            target = np.einsum("ij,ij->i", uv[found] + offset[found, None] * n, n)  # n . m
            for _ in range(config.steps_per_match):
                R, t = _robust_step(R, t, P, n, target, K, edges.centre_M, axis, config, extra)
            if not _within_limits(R, t, R0, t0, config):
                return keep("edge refinement diverged (jump beyond the limits)", matches=matches,
                            support_before=support0)
    support1, _ = problem.support(R, t)
    if support1 < support0 - support_slack:
        return keep(f"edge support fell ({support0:.2f} -> {support1:.2f})", matches=matches,
                    support_before=support0, support_after=support1, kept_start=True)
    return EdgeRefinementResult(R, t, True, matches, support0, support1)


def edge_support(R_CM, t_CM_mm, image, K, edges: ObjectEdges, config: EdgeRefinementConfig | None = None,
                 occluders=()) -> tuple[float, int]:
    """(support, visible samples) of a pose on the image's edges with no mask of its own: the one
    score that compares poses refined from different starts (a start refined inside the network's
    mask sees fewer samples than one refined without it). (0, 0) where nothing can be measured."""
    config = config or EdgeRefinementConfig()
    R, t = np.asarray(R_CM, dtype=np.float64), np.asarray(t_CM_mm, dtype=np.float64).reshape(3)
    image = np.asarray(image)
    if image.ndim not in (2, 3) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and t[2] > 0):
        return 0.0, 0
    problem = _Problem(image, np.asarray(K, dtype=np.float64), edges, config, None, occluders)
    _, uv, _ = problem.visible(R, t)
    window = problem.window(uv, config.min_search_px + 4.0) if len(uv) else None
    if window is None:
        return 0.0, 0
    problem.grad = Gradient(image, window, config.color)
    return problem.support(R, t)


def _robust_step(R, t, P_M, n, target, K, centre_M, axis_M, config, extra=None):
    if config.compiled and extra is None:
        return _edge_kernels.edge_step(
            np.ascontiguousarray(R, dtype=np.float64), np.ascontiguousarray(t, dtype=np.float64),
            np.ascontiguousarray(P_M, dtype=np.float64), np.ascontiguousarray(n, dtype=np.float64),
            np.ascontiguousarray(target, dtype=np.float64), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
            float(K[1, 2]), np.asarray(centre_M, dtype=np.float64),
            np.zeros(3) if axis_M is None else np.asarray(axis_M, dtype=np.float64), axis_M is not None,
            float(config.tukey_c), float(config.min_scale_px), float(config.damping))
    X = P_M @ R.T + t
    Z = X[:, 2]
    uv = X[:, :2] / Z[:, None] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    e = np.einsum("ij,ij->i", uv, n) - target
    # n^T d(uv)/dX.
    nJ = np.stack([n[:, 0] * K[0, 0] / Z, n[:, 1] * K[1, 1] / Z,
                   -(n[:, 0] * K[0, 0] * X[:, 0] + n[:, 1] * K[1, 1] * X[:, 1]) / Z ** 2], axis=1)
    c = R @ centre_M + t
    Y = X - c  # d e / d omega = (X - c) x nJ for dX = omega x (X - c) + v
    J_w = np.stack([Y[:, 1] * nJ[:, 2] - Y[:, 2] * nJ[:, 1], Y[:, 2] * nJ[:, 0] - Y[:, 0] * nJ[:, 2],
                    Y[:, 0] * nJ[:, 1] - Y[:, 1] * nJ[:, 0]], axis=1)
    if axis_M is not None:  # no spin about the symmetry axis
        a = R @ axis_M
        e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        B = np.stack([e1, np.cross(a, e1)], axis=1)
    else:
        B = np.eye(3)
    J = np.hstack([J_w @ B, nJ])
    scale = max(1.4826 * float(np.median(np.abs(e))), config.min_scale_px)
    u = e / (config.tukey_c * scale)
    w = np.where(np.abs(u) < 1, (1 - u * u) ** 2, 0.0)
    if np.count_nonzero(w) < J.shape[1]:
        return R, t
    H = (J * w[:, None]).T @ J
    g = (J * w[:, None]).T @ e
    return _update(R, t, H, g, c, B, config, extra)


def _update(R, t, H, g, c, B, config, extra):
    """The damped step of the normal equations (H, g), with `extra`'s residuals added, applied."""
    if extra is not None:
        J_x, e_x, w_x = extra(R, t, c, B)
        H += (J_x * w_x[:, None]).T @ J_x
        g += (J_x * w_x[:, None]).T @ e_x
    H += config.damping * np.diag(np.diag(H)) + 1e-9 * np.eye(len(H))
    try:
        x = -np.linalg.solve(H, g)
    except np.linalg.LinAlgError:
        return R, t
    if not np.all(np.isfinite(x)):
        return R, t
    omega, v = B @ x[:B.shape[1]], x[B.shape[1]:]
    dR = cv2.Rodrigues(omega.reshape(3, 1))[0]
    return dR @ R, dR @ (t - c) + c + v


def _within_limits(R, t, R0, t0, config):
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and t[2] > 0):
        return False
    angle = math.degrees(rotation_angle(R0, R))
    return np.linalg.norm(t - t0) <= config.max_translation_mm and angle <= config.max_rotation_deg
