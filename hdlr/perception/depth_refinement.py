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

from dataclasses import dataclass, field

import numpy as np

from hdlr.perception.primitive_fits import Primitive, backproject, fit_cylinder, fit_outline, fit_plane

METHODS = ("ray", "fit", "icp", "tilt", "guard", "none")


@dataclass
class DepthRefinementConfig:
    """Settings of the depth refinement."""

    # "ray" (ray scaling only), "fit" (ray scaling, then the object's plane / cylinder fit),
    # "icp" (ray scaling, then point-to-plane ICP), "tilt" (a plane's normal only: the RGB pose
    # turned about its face centre onto the measured plane, its translation kept), "guard" (the RGB
    # pose while depth agrees with its range within `guard_max_shift_mm`, else ray scaling), "none"
    # (the RGB pose as it is) or "auto": per object from `auto_methods`.
    method: str = "auto"
    # The method "auto" uses per object id, keyed by the object id as text (YAML map keys): "1" the
    # peg, "2" the slab. Measured under realistic sensing on a development split of approach views
    # (100 images at 1280x720, seed 2100, docs/perception.md "Depth under realistic sensing"): the
    # held peg at 0.17-0.45 m lies mostly under the sensor's 0.4 m minimum range, and its ICP made
    # its axis worse (median 0.18 -> 0.48 deg) and its z biased (+3.9 mm): the peg keeps its RGB
    # pose. The slab keeps "fit": its plane normal (which a depth bias does not tilt) is 5x better
    # than RGB's (0.20 -> 0.04 deg); its position inherits the sensor's range bias (|t_z| 0.65 ->
    # 2.2 mm), which "tilt" avoids, but on development campaign cases "fit"'s depth position and
    # outline also corrected gross RGB errors (a pose 128 mm too far, one 104-116 mm sideways) that
    # "tilt" let through even with its fallbacks (docs/perception.md). Since session 11 the peg is
    # guarded ("guard"): seen nearly along its axis, RGB cannot tell its range from the tip's arc in
    # some views (13-21 mm off, silent depth failures in test campaigns), which its tip's few valid
    # depth pixels can.
    auto_methods: dict[str, str] = field(default_factory=lambda: {"1": "guard", "2": "fit"})
    # "guard": ray scaling from the RGB pose moving it further than this (mm) along its ray replaces
    # it. On captured development looks (docs/perception.md, "The held peg's range") ray scaling from
    # the true pose moved it by up to 11 mm (the tip's pixels: few, grazing, mixed with the
    # background), and from RGB poses 12-16 mm off brought them to 3-5 mm.
    guard_max_shift_mm: float = 8.0
    # "tilt" keeps the RGB translation only while depth agrees with it: a ray-scaling shift beyond
    # this (mm) means the RGB pose is wrong in range (a development campaign case under realistic
    # sensing: a slab pose 128 mm too far, whose edges matched at the wrong scale, drove a position
    # command onto the rim; before "tilt", "fit" had moved such poses onto the depth), and a face
    # outline (measured whole) this far from RGB's face centre in its plane means it is wrong
    # sideways (another: 104 mm, a hole-grid alias); the object is then refined as by "fit". Above
    # the sensor's bias (0.5 % scale and 2 mm offset std in `realistic`: ~6 mm at 1.1 m) and RGB's
    # own error (median ~1 mm).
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
    # ... and its measured size may exceed the face's by 3 % and this many pixels (at its range): the
    # sensor's lateral jitter and flying pixels widen its hull (px).
    outline_excess_px: float = 4.0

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
        if used < config.min_points:  # the RGB pose, not one a previous iteration shifted
            return DepthRefinementResult(R_rgb, t_rgb, used, 0.0, False, f"too few pixels see the model ({used})")
        dz = float(np.median(diff[good]))
        # Move along the ray through the object origin: scaling t keeps its projection.
        t = t * (t[2] + dz) / t[2]
        total_shift += dz
    if method == "guard":
        if abs(total_shift) <= config.guard_max_shift_mm:
            return DepthRefinementResult(R_rgb, t_rgb, used, total_shift, False, "depth agrees with the RGB range")
        return DepthRefinementResult(R, t, used, total_shift, True)
    if method == "icp":
        axis = primitive.axis_M if primitive is not None and primitive.kind == "cylinder" else None
        R, t = _icp_point_to_plane(R, t, px, z_obs, K, model_points, model_normals, config, model_tree, axis)
    if method == "tilt" and abs(total_shift) > config.tilt_max_shift_mm:
        method = "fit"  # depth says the RGB range is wrong: take depth's position too
    if method in ("tilt", "fit") and primitive is not None:
        subset = np.random.default_rng(1).choice(len(z_all), min(len(z_all), config.max_points), replace=False)
        if primitive.kind != "plane":
            p_all = backproject(u, v, z_all, K)
            R, t = fit_cylinder(R, t, p_all[subset], primitive, config, p_all)
            return DepthRefinementResult(R, t, used, total_shift, True)
        points = backproject(u[subset], v[subset], z_all[subset], K)
        R_plane, t_plane, plane = fit_plane(R, t, points, primitive, config)
        R_out, t_out = R_plane, t_plane
        if plane is not None and primitive.outline_mm is not None:
            bounds = (np.array([u.min(), v.min()], dtype=np.float64), np.array([u.max(), v.max()], dtype=np.float64))
            R_out, t_out = fit_outline(R_plane, t_plane, depth_mm, K, bounds, plane, primitive, config)
        if method == "fit":
            return DepthRefinementResult(R_out, t_out, used, total_shift, True)
        if plane is None:
            return DepthRefinementResult(R_rgb, t_rgb, used, 0.0, False, "no plane in the depth")
        # "tilt": turn the RGB pose about its face centre (the model's plane point nearest its
        # origin): the face centre, where RGB put it, stays; only the normal comes from depth.
        face_M = np.asarray(primitive.axis_M, dtype=np.float64) * primitive.size_mm
        t_tilt = t_rgb + (R_rgb - R_plane) @ face_M
        # Where the whole face is measured, its outline places it in its plane: far from RGB's place
        # (a development case: a slab pose 104 mm sideways, which "fit" had corrected), the RGB
        # position is wrong, and depth's is taken as by "fit".
        d = t_out - t_tilt
        if t_out is not t_plane and np.linalg.norm(d - np.dot(d, plane[0]) * plane[0]) > config.tilt_max_shift_mm:
            return DepthRefinementResult(R_out, t_out, used, total_shift, True)
        return DepthRefinementResult(R_plane, t_tilt, used, 0.0, True)
    return DepthRefinementResult(R, t, used, total_shift, True)


def icp_target(vertices, faces, seed: int = 0):
    """(surface samples (N, 3) mm, their normals, their k-d tree) of a model mesh: what ICP matches
    against. Sampled with a fixed seed: the same samples in every process (reproducible ICP)."""
    from hdlr.perception.open3d_threads import open3d

    o3d = open3d()
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices), o3d.utility.Vector3iVector(faces))
    mesh.compute_triangle_normals()
    o3d.utility.random.seed(seed)
    cloud = mesh.sample_points_uniformly(20000, use_triangle_normal=True)
    points = np.asarray(cloud.points)
    # The samples' k-d tree is built once here, not in every ICP call.
    return points, np.asarray(cloud.normals), model_tree(points)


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
