"""A prior pose for the networks' estimator that carries its own gate.

The estimator's fixed gates (EstimatorConfig.prior_gate_mm/deg, the target's) fit the priors they
were made for: the peg's nominal mount, as far off as its mounting and the camera's allow, and the
slab's last pose carried by the kinematics of a bending boom. A prior known much better (the held
peg's own filtered pose: the peg rides with the camera, so its pose in C does not change) says so
with a `GatedPrior`, and refined poses outside its tighter gate are dropped.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from hdlr.kinematics import axis_offset


@dataclasses.dataclass(frozen=True)
class GatedPrior:
    """X_CO (a RigidTransform, m) with its gate: mm, and deg between the z axes (the peg's symmetry
    axis). Reads like the RigidTransform it wraps where the estimator needs a pose."""

    X_CO: object
    gate_mm: float
    gate_deg: float

    def rotation(self):
        return self.X_CO.rotation()

    def translation(self):
        return self.X_CO.translation()


def within_gate(R_CM, t_CM_mm, prior, gate_mm: float, gate_deg: float) -> bool:
    """The pose (R, t mm) lies within the prior's gate: its own for a GatedPrior, else the one given."""
    if isinstance(prior, GatedPrior):
        gate_mm, gate_deg = prior.gate_mm, prior.gate_deg
    dt, angle = axis_offset(t_CM_mm, R_CM, 1000.0 * prior.translation(), prior.rotation().matrix())
    return dt <= gate_mm and angle <= gate_deg


def prior_search(edges, prior, search_px: float):
    """The edge refinement's settings for a start from `prior`: a prior with the estimator's own
    wide gate (not a GatedPrior: the peg's nominal mount) is as far off in the image as the camera's
    mounting allows, so its first search reaches `search_px` and halves down to the finest range as
    usual; a GatedPrior (known as well as the network's start) keeps `edges` as they are."""
    if isinstance(prior, GatedPrior) or not search_px > edges.search_px:
        return edges
    levels = 1 + math.ceil(math.log2(search_px / max(edges.min_search_px, 1e-3)))
    return dataclasses.replace(edges, search_px=float(search_px), levels=max(edges.levels, levels))


def prior_box(vertices_mm, prior, K, width: int, height: int, min_side_px: float = 8.0):
    """The box [x, y, w, h] (pixels) the model covers in the image at the prior pose, clipped to the
    image (the visible box, as the pose networks were trained on), or None where it lies behind the
    camera or (almost) outside the image. The pose networks' crop around it is a detection of its
    own: the held peg is where its mount says it is, within the crop's margin."""
    R, t = prior.rotation().matrix(), 1000.0 * prior.translation()
    X = np.asarray(vertices_mm, dtype=np.float64) @ R.T + t
    if not np.all(np.isfinite(X)) or np.any(X[:, 2] <= 1.0):
        return None
    K = np.asarray(K, dtype=np.float64)
    uv = np.stack([K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2], K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]], axis=1)
    # The silhouette's convex hull cut by the image, not the vertices' box clipped: a peg reaching
    # past the image's bottom corner is narrower inside the image than its whole box.
    hull = cv2.convexHull(uv.astype(np.float32))
    frame = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float32)
    area, inside = cv2.intersectConvexConvex(hull, frame)
    if inside is None or area <= 0:
        return None
    x0, y0 = inside.reshape(-1, 2).min(axis=0)
    x1, y1 = inside.reshape(-1, 2).max(axis=0)
    if x1 - x0 < min_side_px or y1 - y0 < min_side_px:
        return None
    return (float(x0), float(y0), float(x1 - x0), float(y1 - y0))


def range_starts(prior, offsets_mm) -> list:
    """(R, t mm) starts of the prior pose slid farther along its viewing ray by each offset (mm)
    (`EstimatorConfig.range_start`)."""
    R_p, t_p = prior.rotation().matrix(), 1000.0 * np.asarray(prior.translation())
    r_p = float(np.linalg.norm(t_p))
    return [(R_p, t_p * ((r_p + offset) / r_p)) for offset in offsets_mm] if r_p > 0 else []
