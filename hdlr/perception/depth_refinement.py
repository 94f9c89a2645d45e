"""Refine an RGB pose with the depth image on the predicted mask (the paper left depth unused).

Two steps, both on the pixels the pose network calls the object's:
1. Ray scaling: ray-cast the model at the RGB pose, compare with the measured depth at the same
   pixels, and move the object along its viewing ray by the median depth difference. PnP's largest
   error is along the ray (t_z); this fixes it without touching the rotation and is well posed for a
   flat plate, whose in-plane position point-to-plane ICP cannot see.
2. `method="fit"` (default): a primitive fitted to the masked depth points fixes the degrees of
   freedom depth sees best. The slab's front face (a plane: its tilt and distance, exactly those PnP
   gets worst) or the peg's shaft (a cylinder of known radius: its axis direction and offset); the
   rest (in-plane position and spin of the slab, the peg's position along its axis) stays from RGB.
   `method="icp"`: point-to-plane ICP of the masked depth points against the model's surface
   samples instead (Open3D's algorithm on a k-d tree cached per object, without the spin about the
   peg's symmetry axis, which never converged and cost all iterations).
"""

import math
from dataclasses import dataclass, field

import numpy as np

from hdlr.kinematics import direction_angle

METHODS = ("ray", "fit", "icp", "tilt", "none")


@dataclass
class DepthRefinementConfig:
    """Settings of the depth refinement."""

    # "ray" (ray scaling only), "fit" (ray scaling, then the object's plane / cylinder fit),
    # "icp" (ray scaling, then point-to-plane ICP), "tilt" (a plane's normal only: the RGB pose
    # turned about its face centre onto the measured plane, its translation kept), "none" (the RGB
    # pose as it is) or "auto": per object from `auto_methods`.
    method: str = "auto"
    # The method "auto" uses per object id, keyed by the object id as text (YAML map keys): "1" the
    # peg, "2" the slab. Measured under realistic sensing on a development split of approach views
    # (100 images at 1280x720, seed 2100, docs/perception.md "Depth under realistic sensing"): the
    # sensor's per-case depth bias (scale and offset, 1-2 % of range) moves whatever depth
    # translates, and the held peg at 0.17-0.45 m lies mostly under the sensor's 0.4 m minimum
    # range. The peg's ICP made its axis worse (median 0.18 -> 0.48 deg) and its z biased (+3.9 mm):
    # the peg keeps its RGB pose. The slab's plane normal, which a scale or offset bias along the
    # rays does not tilt, is 5x better than RGB's (0.20 -> 0.04 deg), while its fitted position
    # inherits the bias (|t_z| 0.65 -> 2.2 mm): the slab takes the normal only ("tilt"). In the
    # ideal world (session 3, data/test720) "icp" / "fit" were best: they stay available.
    auto_methods: dict[str, str] = field(default_factory=lambda: {"1": "none", "2": "tilt"})
    # "tilt" keeps the RGB translation only while depth agrees with it along the ray: a ray-scaling
    # shift beyond this (mm) means the RGB pose is wrong in range (a development campaign case
    # under realistic sensing: a slab pose 128 mm too far, whose edges matched at the wrong scale,
    # drove a position command onto the rim; before "tilt", "fit" had moved such poses onto the
    # depth), and the object is then refined as by "fit". Above the sensor's bias (0.5 % scale and
    # 2 mm offset std in `realistic`: ~6 mm at 1.1 m) and RGB's own range error (median ~1 mm).
    tilt_max_shift_mm: float = 30.0
    # Primitive fits: inlier band (mm) of the robust fit and its iterations.
    fit_inlier_mm: float = 4.0
    fit_iterations: int = 4
    # Fewest masked pixels with valid depth that both see the model; fewer: the RGB pose is kept.
    min_points: int = 30
    # Depth differences beyond this (mm) are outliers (occluders, background, dropouts).
    max_depth_difference_mm: float = 40.0
    # Ray-scaling iterations (each re-casts at the shifted pose).
    iterations: int = 2
    # ICP correspondence distance (mm) and iterations.
    icp_max_distance_mm: float = 8.0
    icp_iterations: int = 15
    # ICP stops early once a step rotates less than this (rad) and moves less than this (mm) (on
    # data/test720 the same poses as running all iterations; smaller or fewer points cost accuracy).
    icp_tolerance_rad: float = 1e-4
    icp_tolerance_mm: float = 1e-2
    # At most this many masked pixels go into the iterative steps (seeded subset), for speed.
    max_points: int = 1500
    # Outline fit: the face's rectangle comes from the patch's pixels within this (px) of its
    # boundary (those that can be on its convex hull; a wider band gives the same rectangle).
    outline_band_px: int = 4

    def validate(self):
        if self.method not in METHODS + ("auto",):
            raise ValueError(f"depth refinement: method must be one of {', '.join(METHODS)} or 'auto', "
                             f"got {self.method!r}")
        for key, method in self.auto_methods.items():
            if method not in METHODS:
                raise ValueError(f"depth refinement: auto_methods[{key!r}] must be one of "
                                 f"{', '.join(METHODS)}, got {method!r}")

    def method_for(self, obj_id: int) -> str:
        return self.auto_methods.get(str(obj_id), "fit") if self.method == "auto" else self.method


@dataclass
class DepthRefinementResult:
    R_CM: np.ndarray
    t_CM_mm: np.ndarray
    points: int
    shift_mm: float
    applied: bool
    reason: str = ""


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


def refine_pose_with_depth(R_CM, t_CM_mm, depth_mm, uv, K, raycaster, config: DepthRefinementConfig,
                           model_points=None, model_normals=None, primitive: Primitive | None = None,
                           model_tree=None) -> DepthRefinementResult:
    """Refined (R, t) from measured depth (H, W, mm, 0 invalid) at image points uv (M, 2) of the mask.

    `raycaster` is the object's `ModelRaycaster`; ICP also needs the model's surface samples and
    normals (mm, model frame; `model_tree`: their cached `model_tree(model_points)`, else built per
    call), the fit the object's `Primitive`. Unusable depth keeps the RGB pose
    (applied=False, with the reason).
    """
    config.validate()
    method = "fit" if config.method == "auto" else config.method  # auto is resolved per object by the caller
    R = np.asarray(R_CM, dtype=np.float64)
    t = np.asarray(t_CM_mm, dtype=np.float64).copy()
    if method == "none":
        return DepthRefinementResult(R, t, 0, 0.0, False, "depth refinement off for this object")
    if method == "tilt" and (primitive is None or primitive.kind != "plane"):
        return DepthRefinementResult(R, t, 0, 0.0, False, "tilt needs a plane primitive")
    R_rgb, t_rgb = R.copy(), t.copy()
    depth_mm = np.asarray(depth_mm)
    h, w = depth_mm.shape
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    # Pixel columns and rows as separate 1-D arrays: masking and gathering (N, 2) arrays is far slower.
    u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
    key = v * (w + 1) + u
    if len(key) > 1 and np.any(np.diff(key) <= 0):  # not already unique, sorted pixels: make them so
        first = np.unique(key, return_index=True)[1]
        u, v = u[first], v[first]
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    if not inside.all():
        u, v = u[inside], v[inside]
    z_all = depth_mm[v, u].astype(np.float64)
    ok = np.isfinite(z_all) & (z_all > 0)
    if not ok.all():
        u, v, z_all = u[ok], v[ok], z_all[ok]
    px, z_obs = np.stack([u, v], axis=1), z_all
    if len(px) > config.max_points:  # a seeded subset for the iterative steps
        keep = np.random.default_rng(0).choice(len(px), config.max_points, replace=False)
        px, z_obs = px[keep], z_obs[keep]
    if len(px) < config.min_points:
        return DepthRefinementResult(R, t, len(px), 0.0, False, f"too few masked pixels with depth ({len(px)})")
    total_shift = 0.0
    used = 0
    for _ in range(config.iterations):
        hit, p_M = raycaster.cast(px.astype(np.float64), K, R, t)
        z_model = (p_M @ R.T + t)[:, 2]
        diff = z_obs - z_model
        good = hit & (np.abs(diff - np.median(diff[hit])) < config.max_depth_difference_mm) if hit.any() else hit
        used = int(good.sum())
        if used < config.min_points:
            return DepthRefinementResult(R, t, used, total_shift, False, f"too few pixels see the model ({used})")
        dz = float(np.median(diff[good]))
        # Move along the ray through the object origin: scaling t keeps its projection.
        t = t * (t[2] + dz) / t[2]
        total_shift += dz
    if method == "icp":
        axis = primitive.axis_M if primitive is not None and primitive.kind == "cylinder" else None
        R, t = _icp_point_to_plane(R, t, px, z_obs, K, model_points, model_normals, config, model_tree, axis)
    if method == "tilt" and abs(total_shift) > config.tilt_max_shift_mm:
        method = "fit"  # depth says the RGB range is wrong: take depth's position too
    if method == "tilt":
        subset = np.random.default_rng(1).choice(len(z_all), min(len(z_all), config.max_points), replace=False)
        R_new, _, plane = _fit_plane(R, t, _backproject(u[subset], v[subset], z_all[subset], K), primitive, config)
        if plane is None:
            return DepthRefinementResult(R_rgb, t_rgb, used, 0.0, False, "no plane in the depth")
        # Turn the RGB pose about its face centre (the model's plane point nearest its origin):
        # the face centre, where RGB put it, stays; only the normal comes from depth.
        face_M = np.asarray(primitive.axis_M, dtype=np.float64) * primitive.size_mm
        return DepthRefinementResult(R_new, t_rgb + (R_rgb - R_new) @ face_M, used, 0.0, True)
    elif method == "fit" and primitive is not None:
        subset = np.random.default_rng(1).choice(len(z_all), min(len(z_all), config.max_points), replace=False)
        if primitive.kind == "plane":
            R, t, plane = _fit_plane(R, t, _backproject(u[subset], v[subset], z_all[subset], K), primitive, config)
            if plane is not None and primitive.outline_mm is not None:
                bounds = (np.array([u.min(), v.min()], dtype=np.float64),
                          np.array([u.max(), v.max()], dtype=np.float64))
                R, t = _fit_outline(R, t, depth_mm, K, bounds, plane, primitive, config)
        else:
            p_all = _backproject(u, v, z_all, K)
            R, t = _fit_cylinder(R, t, p_all[subset], primitive, config, p_all)
    return DepthRefinementResult(R, t, used, total_shift, True)


def _backproject(u, v, z, K):
    """Camera points (N, 3) of pixels (u, v) at depths z (K^-1 [u v 1]^T z)."""
    K_inv = np.linalg.inv(K)
    return (np.outer(u, K_inv[:, 0]) + np.outer(v, K_inv[:, 1]) + K_inv[:, 2]) * z[:, None]


def _align(a, b):
    """The smallest rotation taking unit vector a to unit vector b."""
    import cv2

    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-12:
        return np.eye(3)
    return cv2.Rodrigues(axis / s * np.arctan2(s, c))[0]


def _fit_plane(R, t, p_C, primitive, config):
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
    R_new = _align(n_pred, normal) @ R
    # The model point on its plane closest to the origin is origin + size * n; slide the object along
    # the ray through that point until it lies on the fitted plane.
    anchor = R @ (n_M * primitive.size_mm) + t
    ray = anchor / np.linalg.norm(anchor)
    anchor_new = ray * (np.dot(normal, centre) / np.dot(normal, ray))
    t_new = t + (anchor_new - anchor) - (R_new - R) @ (n_M * primitive.size_mm)
    return R_new, t_new, (normal, float(np.dot(normal, centre)))


def _fit_outline(R, t, depth_mm, K, bounds, plane, primitive, config):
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
    margin = 0.1 * (hi - lo) + 4
    x0, y0 = np.maximum(np.floor(lo - margin).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(hi + margin).astype(int), [w - 1, h - 1])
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
        return R, t
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    # A patch touching the window's image-border side is cut off: its outline is not the face's.
    sx, sy, sw, sh = stats[largest, :4]
    if (x0 + sx <= 0) or (y0 + sy <= 0) or (x0 + sx + sw >= w) or (y0 + sy + sh >= h):
        return R, t
    # The rectangle only depends on the patch's convex hull (in plane coordinates): its pixels within
    # `outline_band_px` of the patch's boundary (the depth noise moves points by well under that).
    patch = (labels == largest).astype(np.uint8)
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
    # The pixel footprint makes the patch about one pixel smaller than the face.
    if abs(long_side - size_x) > 0.03 * size_x or abs(short_side - size_y) > 0.03 * size_y:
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


def _fit_cylinder(R, t, p_C, primitive, config, p_all):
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
    R_new = _align(axis0, axis) @ R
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


def model_tree(model_points):
    """The k-d tree of a model's surface samples (mm, model frame) ICP matches against: build it once
    per object and pass it as `model_tree` (building it is most of an ICP call's time)."""
    from scipy.spatial import cKDTree

    return cKDTree(np.asarray(model_points, dtype=np.float64))


def _icp_point_to_plane(R, t, px, z_obs, K, model_points, model_normals, config, tree=None, symmetry_axis_M=None):
    """Point-to-plane ICP of the measured points (camera frame) against the model's surface samples.

    Open3D's `registration_icp` (TransformationEstimationPointToPlane) re-done with a k-d tree that
    is built once per object instead of once per call: nearest sample within
    `icp_max_distance_mm`, one linearised least-squares step per iteration, stop when fitness and
    inlier RMSE change by less than 1e-6, when a step moves less than `icp_tolerance`, or after
    `icp_iterations`; a fitness (matched fraction) under 0.3 keeps the input pose. With a continuous
    symmetry axis (model frame, through the origin: the peg's) the spin about it is no parameter: it
    is unobservable, and left free it drifts ~0.1 deg per step, so the iterations never converged.
    """
    import cv2

    if model_points is None or model_normals is None:
        raise ValueError("depth refinement: ICP needs the model's surface points and normals")
    model_points = np.asarray(model_points, dtype=np.float64)
    model_normals = np.asarray(model_normals, dtype=np.float64)
    tree = tree if tree is not None else model_tree(model_points)
    rays = np.linalg.solve(K, np.vstack([px.T.astype(np.float64), np.ones(len(px))])).T
    p_C = rays * z_obs[:, None]
    # The source (camera points) -> target (model) transform: the inverse of X_CM.
    R_MC, t_MC = R.T.copy(), -R.T @ t
    max_distance = config.icp_max_distance_mm

    def match(R_MC, t_MC):
        src = p_C @ R_MC.T + t_MC
        d, idx = tree.query(src, k=1, distance_upper_bound=max_distance)
        ok = np.isfinite(d)
        fitness = ok.sum() / max(len(src), 1)
        rmse = float(np.sqrt(np.mean(d[ok] ** 2))) if ok.any() else 0.0
        return src[ok], idx[ok], fitness, rmse

    if symmetry_axis_M is None:
        B = np.eye(3)
    else:  # rotations orthogonal to the axis only
        a = np.asarray(symmetry_axis_M, dtype=np.float64) / np.linalg.norm(symmetry_axis_M)
        e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        B = np.stack([e1, np.cross(a, e1)], axis=1)
    src, idx, fitness, rmse = match(R_MC, t_MC)
    for _ in range(config.icp_iterations):
        if len(src) < 6:
            break
        q, n = model_points[idx], model_normals[idx]
        r = np.einsum("ij,ij->i", src - q, n)
        J = np.hstack([np.cross(src, n) @ B, n])  # d r / d (omega = B y, v) for src -> src + omega x src + v
        # Least squares, not solve: with only shaft points matched the position along the axis is
        # exactly unobservable (their normals have no axis component), and that step is then zero
        # (as in Open3D, whose LDLT solve zeroes null pivots).
        x = np.linalg.lstsq(J.T @ J, -J.T @ r, rcond=1e-10)[0]
        if not np.all(np.isfinite(x)):
            break
        omega = B @ x[:B.shape[1]]
        dR = cv2.Rodrigues(omega.reshape(3, 1))[0]
        R_MC, t_MC = dR @ R_MC, dR @ t_MC + x[B.shape[1]:]
        previous = fitness, rmse
        src, idx, fitness, rmse = match(R_MC, t_MC)
        small = (np.linalg.norm(omega) < config.icp_tolerance_rad
                 and np.linalg.norm(x[B.shape[1]:]) < config.icp_tolerance_mm)
        if small or (abs(previous[0] - fitness) < 1e-6 and abs(previous[1] - rmse) < 1e-6):
            break
    if fitness < 0.3:
        return R, t
    return R_MC.T, -R_MC.T @ t_MC
