"""The edge refinement's image side: the colour gradient of a window, and the search along each
contour sample's normal for the strongest edge across it (hdlr.perception.edge_refinement)."""

import cv2
import numpy as np

from hdlr import _edge_kernels


class Gradient:
    """Sobel derivatives of the image in a window, sampled bilinearly."""

    def __init__(self, image, window, color: bool):
        x0, y0, x1, y1 = window
        roi = image[y0:y1, x0:x1]
        if not color and roi.ndim == 3:
            roi = cv2.cvtColor(roi, cv2.COLOR_RGB2GRAY)
        roi = np.ascontiguousarray(roi, dtype=np.float32)
        self.gx = cv2.Sobel(roi, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
        self.gy = cv2.Sobel(roi, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
        self.origin = np.array([x0, y0], dtype=np.float64)
        self.peak = float(max(np.abs(self.gx).max(initial=0.0), np.abs(self.gy).max(initial=0.0)))

    @property
    def gx3(self):
        """gx as (h, w, channels), for the compiled search."""
        return self.gx if self.gx.ndim == 3 else self.gx[..., None]

    @property
    def gy3(self):
        return self.gy if self.gy.ndim == 3 else self.gy[..., None]

    def sample(self, q):
        """(gx, gy) at points q (..., 2) in image pixels, each (..., channels)."""
        shape = q.shape[:-1]
        mx = (q[..., 0] - self.origin[0]).astype(np.float32).reshape(1, -1)
        my = (q[..., 1] - self.origin[1]).astype(np.float32).reshape(1, -1)
        gx = cv2.remap(self.gx, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        gy = cv2.remap(self.gy, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return gx.reshape(*shape, -1), gy.reshape(*shape, -1)


def search_edges(grad: Gradient, uv, normals, search_px, config, bounds=None):
    """(offset along the normal (M,), found (M,) bool) of the best edge within +-search_px (and
    within `bounds` = (lo, hi) per sample, from `hdlr._kernels.partner_bounds`)."""
    if config.compiled:
        m = len(uv)
        lo, hi = bounds if bounds is not None else (np.full(m, -np.inf), np.full(m, np.inf))
        return _edge_kernels.search_edges(
            grad.gx3, grad.gy3, float(grad.origin[0]), float(grad.origin[1]),
            np.ascontiguousarray(uv, dtype=np.float64), np.ascontiguousarray(normals, dtype=np.float64),
            float(search_px), np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64),
            float(config.min_gradient), float(config.min_direction_cos), float(config.distance_sigma))
    N = int(np.ceil(search_px))
    k = np.arange(-N, N + 1, dtype=np.float64)
    q = uv[:, None, :] + k[None, :, None] * normals[:, None, :]
    gx, gy = grad.sample(q)
    dn = gx * normals[:, None, 0:1] + gy * normals[:, None, 1:2]
    s = np.sum(dn * dn, axis=-1)
    g2 = np.sum(gx * gx + gy * gy, axis=-1)
    good = (s >= config.min_gradient ** 2) & (s >= config.min_direction_cos ** 2 * g2)
    good[:, 1:-1] &= (s[:, 1:-1] >= s[:, :-2]) & (s[:, 1:-1] >= s[:, 2:])
    good[:, 0] = good[:, -1] = False
    good &= np.abs(k)[None, :] <= search_px
    if bounds is not None:
        good &= (k[None, :] >= bounds[0][:, None]) & (k[None, :] <= bounds[1][:, None])
    score = np.where(good, s * np.exp(-0.5 * (k / (config.distance_sigma * max(search_px, 1e-6))) ** 2)[None, :], -1.0)
    best = np.argmax(score, axis=1)
    rows = np.arange(len(uv))
    found = score[rows, best] > 0
    a = np.sqrt(s[rows, np.maximum(best - 1, 0)])
    b = np.sqrt(s[rows, best])
    c = np.sqrt(s[rows, np.minimum(best + 1, len(k) - 1)])
    denom = a - 2 * b + c
    delta = np.where(np.abs(denom) > 1e-9, 0.5 * (a - c) / np.where(np.abs(denom) > 1e-9, denom, 1.0), 0.0)
    return k[best] + np.clip(delta, -0.5, 0.5), found
