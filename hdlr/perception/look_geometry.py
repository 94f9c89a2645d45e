"""Geometry helpers of one look (hdlr.perception.estimator): the surfaces depth refinement fits,
the full-resolution mask of a crop, orthonormalisation, and the check that an image can be used."""

import cv2
import numpy as np

from hdlr.perception.pose_solver import SquareCrop
from hdlr.perception.primitive_fits import Primitive


def depth_primitives() -> dict:
    """The surfaces depth refinement fits: the peg's shaft (O1 z axis) and the slab's front face (O2 z = 0)."""
    from hdlr.models.objects import PegGeometry, SlabGeometry

    peg, slab = PegGeometry(), SlabGeometry()
    return {1: Primitive("cylinder", (0.0, 0.0, 1.0), peg.diameter / 2 * 1000.0, end_beyond_mm=peg.chamfer * 1000.0),
            2: Primitive("plane", (0.0, 0.0, 1.0), 0.0, outline_mm=(slab.width * 1000.0, slab.height * 1000.0))}


def full_resolution_mask(mask_prob, crop_w: SquareCrop, s: float, shape, threshold: float):
    """Image pixels (u, v) whose upsampled mask probability passes the threshold, (M, 2)."""
    n = mask_prob.shape[-1]
    # The crop in original pixels (x_working = s * (x + 0.5) - 0.5).
    crop = SquareCrop((crop_w.x0 + 0.5) / s - 0.5, (crop_w.y0 + 0.5) / s - 0.5, crop_w.side / s)
    h, w = shape
    x0, y0 = max(0, int(np.floor(crop.x0))), max(0, int(np.floor(crop.y0)))
    x1, y1 = min(w, int(np.ceil(crop.x0 + crop.side))), min(h, int(np.ceil(crop.y0 + crop.side)))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 2))
    M = crop.affine(n)
    M[:, 2] += M[:, :2] @ [x0, y0]  # window pixel (0, 0) is image pixel (x0, y0)
    prob = cv2.warpAffine(mask_prob.astype(np.float32), M, (x1 - x0, y1 - y0),
                          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    v, u = np.nonzero(prob > threshold)
    return np.stack([u + x0, v + y0], axis=1).astype(np.float64)


def working_box(box_xywh, s: float) -> tuple:
    """A box in original pixels -> the working image's (pixel centres: x_w = s (x + 0.5) - 0.5)."""
    x, y, bw, bh = box_xywh
    return (s * (x + 0.5) - 0.5, s * (y + 0.5) - 0.5, bw * s, bh * s)


def mask_box(mask_prob, crop_w: SquareCrop, s: float, shape, threshold: float, min_cells: int = 20):
    """The box [x, y, w, h] (original pixels, clipped to the image) of a pose network's mask on the
    crop `crop_w` (working-image pixels, scale s), or None with fewer than `min_cells` mask cells."""
    n = mask_prob.shape[-1]
    i, j = np.nonzero(mask_prob > threshold)
    if len(i) < min_cells:
        return None
    uv = (crop_w.to_image(np.stack([j, i], axis=1), n) + 0.5) / s - 0.5
    half = 0.5 * crop_w.side / n / s  # half a mask cell
    h, w = shape[:2]
    x0, y0 = np.maximum(uv.min(axis=0) - half, 0.0)
    x1, y1 = np.minimum(uv.max(axis=0) + half, [w, h])
    return (float(x0), float(y0), float(x1 - x0), float(y1 - y0)) if x1 > x0 and y1 > y0 else None


def orthonormal(R):
    u, _, vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    R = u @ vt
    if np.linalg.det(R) < 0:
        u[:, -1] *= -1
        R = u @ vt
    return R


def image_problem(color, K) -> str:
    """Why an image cannot be used ('' if it can)."""
    if color is None:
        return "no image"
    color = np.asarray(color)
    if color.ndim != 3 or color.shape[2] not in (3, 4) or color.shape[0] < 16 or color.shape[1] < 16:
        return f"not an RGB image (shape {color.shape})"
    if K is None or np.asarray(K).shape != (3, 3) or not np.all(np.isfinite(K)) or np.asarray(K)[0, 0] <= 0:
        return "no valid camera matrix K"
    if color.dtype != np.uint8:
        if not np.all(np.isfinite(color)):
            return "image contains NaN or infinite values"
        return f"image must be uint8 (got {color.dtype})"
    rgb = color[::4, ::4, :3]  # a subsample is enough to tell an empty image, and 16x cheaper
    if int(rgb.max()) - int(rgb.min()) < 8 or float(rgb.std()) < 2.0:
        return "image is empty (black or uniform)"
    return ""
