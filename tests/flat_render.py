"""Ideal renders for tracking tests and the tracker benchmark: the peg and the slab ray-cast (their
BOP meshes), flat-shaded per face (grey levels, the peg brighter than the slab), z-buffered, on a
dark background, blurred like anti-aliasing. No lens, noise or texture: an ideal sensor."""

import cv2
import numpy as np

from hdlr.models.objects import BOP_MODELS_DIR
from hdlr.perception.bop import load_ply
from hdlr.perception.surface_codes import ModelRaycaster

K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])  # the 1280x720 pose stream
H, W = 720, 1280
_MODELS = {}


def _model(obj_id):
    if obj_id not in _MODELS:
        v, f = load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
        _MODELS[obj_id] = (ModelRaycaster(v, f), v)
    return _MODELS[obj_id]


def _shade(obj_id, p):
    z = p[:, 2]
    if obj_id == 1:  # tip face, chamfer, shaft, back face: brighter than the slab behind it
        return np.where(z > -0.01, 250, np.where(z > -4.01, 225, np.where(z < -279.99, 170, 205)))
    return np.where(z < 0.01, 160, np.where(z > 19.99, 90, 110))  # front, back, sides and hole walls


def render(poses: dict, K=K, size=(W, H), background=50.0):
    """(RGB uint8 (H, W, 3), label (H, W) int, depth (H, W) mm, inf = none) of the objects at poses
    {obj_id: (R_CO, t_CO mm)}."""
    w, h = size
    image = np.full((h, w), background, np.float32)
    depth = np.full((h, w), np.inf)
    label = np.zeros((h, w), int)
    for obj_id, (R, t) in poses.items():
        caster, v = _model(obj_id)
        X = v @ np.asarray(R).T + t
        if np.any(X[:, 2] <= 1.0):
            continue
        uv = X[:, :2] / X[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 2, 0)
        x1, y1 = np.minimum(np.ceil(uv.max(axis=0)).astype(int) + 2, [w - 1, h - 1])
        if x1 <= x0 or y1 <= y0:
            continue
        u, r = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
        pixels = np.stack([u.ravel(), r.ravel()], axis=1).astype(float)
        hit, p = caster.cast(pixels, K, R, t)
        z = (p @ np.asarray(R).T + t)[:, 2]
        cols, rows = pixels[hit, 0].astype(int), pixels[hit, 1].astype(int)
        nearer = z[hit] < depth[rows, cols]
        cols, rows = cols[nearer], rows[nearer]
        depth[rows, cols] = z[hit][nearer]
        image[rows, cols] = _shade(obj_id, p[hit][nearer])
        label[rows, cols] = obj_id
    image = cv2.GaussianBlur(image, (0, 0), 0.8)
    return np.repeat(np.clip(image, 0, 255).astype(np.uint8)[..., None], 3, axis=2), label, depth


def rotation(rotvec) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64).reshape(3, 1))[0]


def sweep(frames: int, start_mm, velocity_mm_per_frame, R_slab, t_slab, R_peg, t_peg, yaw_deg_per_frame=0.0):
    """Poses {1: peg, 2: slab} (camera frame) per frame of a camera moving laterally (and yawing) in
    front of a static slab, carrying the peg rigidly (the eye-in-hand camera holds the tool)."""
    out = []
    for k in range(frames):
        p_WC = np.asarray(start_mm, float) + k * np.asarray(velocity_mm_per_frame, float)
        R_WC = rotation([0.0, np.radians(yaw_deg_per_frame * k), 0.0])
        # The slab is fixed in W = the first camera frame: X_CO2 = X_WC^-1 X_WO2.
        R_CO2 = R_WC.T @ R_slab
        t_CO2 = R_WC.T @ (t_slab - p_WC)
        out.append({1: (R_peg, np.asarray(t_peg, float)), 2: (R_CO2, t_CO2)})
    return out
