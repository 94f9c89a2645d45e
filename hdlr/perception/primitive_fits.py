"""The surfaces depth can fit for the depth refinement (hdlr.perception.depth_refinement): a
model's `Primitive` (the slab's front face, a plane of known outline; the peg's shaft, a cylinder of
known radius), the robust fits of each to the depth points, and the pixels a model covers at a pose
(`model_pixels`), for poses whose network mask is not the object."""

import math
from dataclasses import dataclass

import numpy as np

from hdlr.kinematics import direction_angle


@dataclass(frozen=True)
class Primitive:
    """A surface of the model that depth can fit: ("plane", normal_M, offset_mm) means the points
    p_M with normal_M . p_M = offset_mm (normal pointing away from the camera when seen);
    ("cylinder", axis_M, radius_mm) a cylinder about the model axis through the origin."""

    kind: str
    axis_M: tuple
    size_mm: float
    # Cylinder only: the model origin lies this far (mm) along the axis beyond the last shaft point
    # (the peg's chamfer), so the shaft's visible end fixes the position along the axis; None: keep RGB's.
    end_beyond_mm: float | None = None
    # Quantile of the shaft points' positions along the axis taken as its end (robust to a few outliers).
    end_quantile: float = 0.999
    # Plane only: the face is a rectangle of this size (mm, along model x and y, centred on the
    # origin). When the measured face has that size, its outline fixes the in-plane position and spin.
    outline_mm: tuple | None = None


def backproject(u, v, z, K):
    """Camera points (N, 3) of pixels (u, v) at depths z (K^-1 [u v 1]^T z)."""
    K_inv = np.linalg.inv(K)
    return (np.outer(u, K_inv[:, 0]) + np.outer(v, K_inv[:, 1]) + K_inv[:, 2]) * z[:, None]


def align(a, b):
    """The smallest rotation taking unit vector a to unit vector b."""
    import cv2

    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        return np.eye(3)
    return cv2.Rodrigues(axis / s * np.arctan2(s, c))[0]


def fit_plane(R, t, p_C, primitive, config):
    """Tilt the model so its plane matches the robust plane of the points, then slide along the ray."""
    n_M = np.asarray(primitive.axis_M, dtype=np.float64)
    n_pred = R @ n_M
    keep = np.abs((p_C - (R @ (n_M * primitive.size_mm) + t)) @ n_pred) < 5 * config.fit_inlier_mm + 20.0
    normal, centre = n_pred, None
    for _ in range(config.fit_iterations):
        if keep.sum() < 10:
            return R, t, None
        centre = p_C[keep].mean(axis=0)
        normal = np.linalg.svd(p_C[keep] - centre, full_matrices=False)[2][-1]
        normal = normal if np.dot(normal, n_pred) > 0 else -normal
        keep = np.abs((p_C - centre) @ normal) < config.fit_inlier_mm
    if math.degrees(direction_angle(normal, n_pred)) > 20:
        return R, t, None  # the fit disagrees wildly with RGB: keep RGB
    R_new = align(n_pred, normal) @ R
    # The model point on its plane closest to the origin is origin + size * n; slide the object along
    # the ray through that point until it lies on the fitted plane.
    anchor = R @ (n_M * primitive.size_mm) + t
    ray = anchor / np.linalg.norm(anchor)
    anchor_new = ray * (np.dot(normal, centre) / np.dot(normal, ray))
    t_new = t + (anchor_new - anchor) - (R_new - R) @ (n_M * primitive.size_mm)
    return R_new, t_new, (normal, float(np.dot(normal, centre)))


def fit_outline(R, t, depth_mm, K, bounds, plane, primitive, config):
    """In-plane position and spin from the measured face's outline (a rectangle of known size).

    All pixels near the mask whose depth lies on the fitted plane, the largest connected patch of
    them, its minimum-area rectangle in plane coordinates: when its size matches the face (so it is
    neither cut by the image border nor occluded at its edge), its centre and long side give the
    origin and the model x axis (the one of the two directions closer to the RGB estimate's).
    """
    import cv2

    normal, offset = plane
    h, w = depth_mm.shape
    lo, hi = bounds  # the mask's pixel bounds (u, v)
    # The search window: the mask's bounds and a 10 % margin; a patch cut by the window (not by the
    # image) is searched again in a window one mask size wider on each side: a pose one hole pitch
    # off (a test-campaign case: the slab 180 mm sideways, its mask with it) has the face half
    # outside the first window, and its outline is what corrects it.
    for margin in (0.1 * (hi - lo) + 4, (hi - lo) + 4):
        found = _plane_patch(depth_mm, K, normal, offset, lo - margin, hi + margin, config)
        if found is None:
            return R, t
        z, x0, y0, patch, cut_by_window = found
        if not cut_by_window:
            break
    else:
        return R, t
    # The rectangle only depends on the patch's convex hull (in plane coordinates): its pixels within
    # `outline_band_px` of the patch's boundary (the depth noise moves points by well under that).
    band_px = max(1, int(config.outline_band_px))
    inner = cv2.erode(patch, np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8),
                      borderType=cv2.BORDER_CONSTANT, borderValue=0)
    v, u = np.nonzero(patch > inner)
    zb = z[v, u]
    P = np.stack([(u + (x0 - K[0, 2])) / K[0, 0] * zb, (v + (y0 - K[1, 2])) / K[1, 1] * zb, zb], axis=1)
    e1 = R[:, 0] - np.dot(R[:, 0], normal) * normal
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    origin = normal * offset
    uv = np.stack([(P - origin) @ e1, (P - origin) @ e2], axis=1).astype(np.float32)
    (cu, cv), (a, b), angle = cv2.minAreaRect(uv)
    phi = np.radians(angle) if a >= b else np.radians(angle + 90.0)
    long_side, short_side = max(a, b), min(a, b)
    size_x, size_y = max(primitive.outline_mm), min(primitive.outline_mm)
    # The pixel footprint makes the patch about one pixel smaller than the face; the sensor's lateral
    # jitter and flying pixels at the face's edges make its hull larger by up to outline_excess_px
    # (realistic sensing, a test-campaign case: 309 x 405 mm for the 300 x 400 mm face at 1.17 m).
    # Smaller by more than 3 %, it is occluded or cut; larger by more, it is not the face alone.
    excess_mm = config.outline_excess_px * float(np.median(zb)) / K[0, 0]
    for side, size in ((long_side, size_x), (short_side, size_y)):
        if not -0.03 * size <= side - size <= 0.03 * size + excess_mm:
            return R, t
    if np.cos(phi) < 0:  # the rectangle's two long directions: take the one closer to RGB's x axis
        phi += np.pi
    x_axis = np.cos(phi) * e1 + np.sin(phi) * e2
    if primitive.outline_mm[0] < primitive.outline_mm[1]:
        raise NotImplementedError("depth refinement: outline_mm must list the longer side (model x) first")
    if math.degrees(direction_angle(x_axis, R[:, 0])) > 15:
        return R, t
    R_new = np.stack([x_axis, np.cross(normal, x_axis), normal], axis=1)
    return R_new, origin + cu * e1 + cv * e2


def fit_cylinder(R, t, p_C, primitive, config, p_all):
    """Fit the shaft's axis (direction and offset, radius known) to the points; keep the along-axis position."""
    from scipy.optimize import least_squares

    a_M = np.asarray(primitive.axis_M, dtype=np.float64)
    radius = primitive.size_mm
    axis0, point0 = R @ a_M, t.copy()
    # Two in-plane directions orthogonal to the initial axis parameterise small changes.
    e1 = np.cross(axis0, [1.0, 0, 0] if abs(axis0[0]) < 0.9 else [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis0, e1)

    def axis_of(x):
        axis = axis0 + x[0] * e1 + x[1] * e2
        return axis / np.linalg.norm(axis), point0 + x[2] * e1 + x[3] * e2

    def residual(x, points):
        axis, point = axis_of(x)
        d = points - point
        return np.linalg.norm(d - np.outer(d @ axis, axis), axis=1) - radius

    keep = np.abs(residual(np.zeros(4), p_C)) < 5 * config.fit_inlier_mm + 10.0
    x = np.zeros(4)
    for _ in range(config.fit_iterations):
        if keep.sum() < 10:
            return R, t
        x = least_squares(residual, x, args=(p_C[keep],), loss="soft_l1", f_scale=config.fit_inlier_mm).x
        keep = np.abs(residual(x, p_C)) < config.fit_inlier_mm
    axis, point = axis_of(x)
    if math.degrees(direction_angle(axis, axis0)) > 15 or np.linalg.norm(point - point0) > 30:
        return R, t
    R_new = align(axis0, axis) @ R
    # The old origin projected onto the new axis; then, when the shaft's end is seen, the origin at
    # end_beyond_mm past it (only if that agrees with RGB within 30 mm, else the end was not seen).
    along = np.dot(t - point, axis)
    if primitive.end_beyond_mm is not None:
        # All masked points (not the subset): the foreshortened end of the shaft has few pixels.
        on_shaft = np.abs(residual(x, p_all)) < config.fit_inlier_mm
        end = np.quantile((p_all[on_shaft] - point) @ axis, primitive.end_quantile) + primitive.end_beyond_mm
        if abs(end - along) < 30.0:
            along = end
    return R_new, point + along * axis


def model_pixels(raycaster, vertices, R_CM, t_CM_mm, K, shape, max_pixels: int = 4000) -> np.ndarray:
    """Image points (M, 2) on a regular grid where the model (`vertices` mm, its `raycaster`) at
    (R_CM, t_CM_mm) is seen: the object's silhouette at that pose, at most about `max_pixels`."""
    p_C = np.asarray(vertices, float) @ np.asarray(R_CM, float).T + np.asarray(t_CM_mm, float)
    if np.any(p_C[:, 2] <= 0):
        return np.zeros((0, 2))
    K = np.asarray(K, float)
    uv = p_C[:, :2] / p_C[:, 2:] @ K[:2, :2].T + K[:2, 2]
    h, w = shape[:2]
    x0, y0 = np.maximum(np.floor(uv.min(axis=0)), 0)
    x1, y1 = np.minimum(np.ceil(uv.max(axis=0)), [w - 1, h - 1])
    if x1 < x0 or y1 < y0:
        return np.zeros((0, 2))
    step = max(1, int(np.ceil(np.sqrt((x1 - x0 + 1) * (y1 - y0 + 1) / max_pixels))))
    u, v = np.meshgrid(np.arange(x0, x1 + 1, step), np.arange(y0, y1 + 1, step))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    hit, _ = raycaster.cast(pixels, K, R_CM, t_CM_mm)
    return pixels[hit]


def _plane_patch(depth_mm, K, normal, offset, lo, hi, config):
    """The largest connected patch of pixels in the window [lo, hi] (u, v) whose depth lies on the
    plane (normal . p = offset): (window depth, x0, y0, patch mask, whether the patch touches a side
    of the window inside the image); None without one or when the image border cuts it (its outline
    is then not the face's)."""
    import cv2

    h, w = depth_mm.shape
    x0, y0 = np.maximum(np.floor(lo).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(hi).astype(int), [w - 1, h - 1])
    z = depth_mm[y0:y1 + 1, x0:x1 + 1].astype(np.float64)
    z[~np.isfinite(z)] = 0.0
    # normal . (ray * z) with ray = ((u - cx) / fx, (v - cy) / fy, 1): separable in u and v, so no
    # (H, W, 3) point image is needed for the plane test.
    a = normal[0] * (np.arange(x0, x1 + 1) - K[0, 2]) / K[0, 0]
    b = normal[1] * (np.arange(y0, y1 + 1) - K[1, 2]) / K[1, 1] + normal[2]
    # Stereo-like noise grows with z^2 (about 1.3 mm at 1 m): the band widens with it.
    band = np.maximum(config.fit_inlier_mm, (3 * 1.3e-6) * (z * z))
    on_plane = ((np.abs(z * (b[:, None] + a[None, :]) - offset) < band) & (z > 0)).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(on_plane, connectivity=4)
    if count < 2:
        return None
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    sx, sy, sw, sh = stats[largest, :4]
    u0, v0, u1, v1 = x0 + sx, y0 + sy, x0 + sx + sw - 1, y0 + sy + sh - 1
    if u0 <= 0 or v0 <= 0 or u1 >= w - 1 or v1 >= h - 1:
        return None
    cut_by_window = u0 <= x0 or v0 <= y0 or u1 >= x1 or v1 >= y1
    return z, x0, y0, (labels == largest).astype(np.uint8), cut_by_window
