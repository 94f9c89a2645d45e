"""A compact CenterNet-style detector (Zhou et al., "Objects as Points", 2019), trained from scratch.

A small fully convolutional network maps the image (resized so its focal length is
`DetectorConfig.focal_px`) to, at stride 4, one centre heatmap per class, a sub-pixel centre offset
and a per-class box size. Each object appears at most once in an image, so a class's detection is its
heatmap's highest peak (the paper forwards only the highest-confidence detection per object); the
score is the peak's probability.
"""

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


@dataclass
class DetectorConfig:
    """Architecture and input scale of the detector."""

    # Object ids, one heatmap channel each, in this order.
    obj_ids: list[int] = field(default_factory=lambda: [1, 2])
    # The image is resized so that its focal length becomes this (px); 160 = 1280x720 at 0.25.
    focal_px: float = 160.0
    # Channels of the stride-2, 4, 8, 16 stages.
    channels: list[int] = field(default_factory=lambda: [12, 24, 48, 96])
    # Box sizes are regressed as log(size in input pixels / size_scale).
    size_scale: float = 32.0

    def validate(self):
        if len(self.channels) != 4 or not self.obj_ids or self.focal_px <= 0:
            raise ValueError("detector: need 4 stage channels, at least one object id and focal_px > 0")


def _conv(cin, cout, stride=1):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class CenterNetDetector(nn.Module):
    """Encoder to stride 16, a light feature pyramid back to stride 4, three 1x1 heads."""

    stride = 4

    def __init__(self, config: DetectorConfig):
        super().__init__()
        self.config = config
        c = config.channels
        self.s2 = _conv(3, c[0], 2)
        self.s4 = nn.Sequential(_conv(c[0], c[1], 2), _conv(c[1], c[1]))
        self.s8 = nn.Sequential(_conv(c[1], c[2], 2), _conv(c[2], c[2]))
        self.s16 = nn.Sequential(_conv(c[2], c[3], 2), _conv(c[3], c[3]), _conv(c[3], c[3]))
        self.up8 = _conv(c[3] + c[2], c[2])
        self.up4 = _conv(c[2] + c[1], c[1])
        k = len(config.obj_ids)
        self.heatmap = nn.Conv2d(c[1], k, 1)
        self.box = nn.Conv2d(c[1], 2 + 2 * k, 1)
        nn.init.constant_(self.heatmap.bias, -2.19)  # CenterNet: initial probability 0.1

    def forward(self, image):
        """image (B, 3, H, W) in [0, 1], H and W multiples of 16 ->
        (heatmap logits (B, K, H/4, W/4), offset (B, 2, H/4, W/4), log size (B, 2K, H/4, W/4))."""
        x2 = self.s2(image - 0.5)
        x4 = self.s4(x2)
        x8 = self.s8(x4)
        x16 = self.s16(x8)
        y8 = self.up8(torch.cat([F.interpolate(x16, size=x8.shape[-2:], mode="nearest"), x8], 1))
        y4 = self.up4(torch.cat([F.interpolate(y8, size=x4.shape[-2:], mode="nearest"), x4], 1))
        box = self.box(y4)
        return self.heatmap(y4), box[:, :2], box[:, 2:]


def make_detector(config: DetectorConfig | None = None) -> CenterNetDetector:
    config = config or DetectorConfig()
    config.validate()
    return CenterNetDetector(config)


@dataclass(frozen=True)
class Detection:
    """One object's best detection: box [x, y, w, h] in the original image's pixels and its score."""

    obj_id: int
    box_xywh: tuple[float, float, float, float]
    score: float


def prepare_image(rgb: np.ndarray, K: np.ndarray, focal_px: float):
    """(tensor (1, 3, H', W') padded to multiples of 16, scale) for an RGB uint8 image and its K."""
    import cv2

    scale = focal_px / float(K[0, 0])
    h, w = rgb.shape[:2]
    size = (max(16, int(round(w * scale))), max(16, int(round(h * scale))))
    small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    pad_h, pad_w = (-small.shape[0]) % 16, (-small.shape[1]) % 16
    small = np.pad(small, ((0, pad_h), (0, pad_w), (0, 0)))
    tensor = torch.from_numpy(small).permute(2, 0, 1).float().div_(255.0)[None]
    return tensor, size[0] / w


def decode_detections(heatmap_logits, offset, log_size, config: DetectorConfig, scale: float,
                      image_size: tuple[int, int] | None = None, top_k: int = 1) -> list[Detection]:
    """The highest peak per class of one image's outputs (batch of 1) -> Detections in original pixels;
    with `top_k` > 1 up to that many local maxima (3x3) per class, best first, for the caller to verify.

    `scale` is input pixels per original pixel (from `prepare_image`). With `image_size` (width,
    height) the boxes are clipped to the image, as the visible boxes they are trained on are: an
    object cut by the border otherwise gets a box reaching past it.
    """
    prob = torch.sigmoid(heatmap_logits[0])
    k, h, w = prob.shape
    if top_k > 1:
        peaks = prob * (torch.nn.functional.max_pool2d(prob[None], 3, 1, 1)[0] == prob)
    detections = []
    for c, obj_id in enumerate(config.obj_ids):
        if top_k > 1:
            values, indices = torch.topk(peaks[c].flatten(), min(top_k, h * w))
            indices = [int(i) for v, i in zip(values, indices) if float(v) > 0] or [int(torch.argmax(prob[c]))]
        else:
            indices = [int(torch.argmax(prob[c]))]
        for index in indices:
            i, j = divmod(index, w)
            detections.append(_decode_cell(prob, offset, log_size, config, scale, image_size, c, obj_id, i, j))
    return detections


def _decode_cell(prob, offset, log_size, config, scale, image_size, c, obj_id, i, j) -> Detection:
    stride = CenterNetDetector.stride
    score = float(prob[c, i, j])
    # Input pixel centre x' = scale * (x + 0.5) - 0.5 (pixel edges scale, centres do not).
    # Heatmap cell (i, j) covers input pixels [stride*j, stride*(j+1)); centre at stride*j + (stride-1)/2.
    cx = stride * (j + float(offset[0, 0, i, j])) + (stride - 1) / 2
    cy = stride * (i + float(offset[0, 1, i, j])) + (stride - 1) / 2
    bw = float(torch.exp(log_size[0, 2 * c, i, j].clamp(-6, 6))) * config.size_scale
    bh = float(torch.exp(log_size[0, 2 * c + 1, i, j].clamp(-6, 6))) * config.size_scale
    w_orig, h_orig = bw / scale, bh / scale
    x0 = (cx + 0.5) / scale - 0.5 - (w_orig - 1) / 2
    y0 = (cy + 0.5) / scale - 0.5 - (h_orig - 1) / 2
    if image_size is not None:
        x1, y1 = min(x0 + w_orig, image_size[0]), min(y0 + h_orig, image_size[1])
        x0, y0 = max(x0, 0.0), max(y0, 0.0)
        w_orig, h_orig = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
    return Detection(obj_id, (x0, y0, w_orig, h_orig), score)


def detection_targets(boxes_xywh: dict[int, list[float]], config: DetectorConfig, scale: float, out_hw):
    """Training targets for one image: gaussian heatmaps, offsets, log sizes and their masks.

    boxes_xywh: obj_id -> visible box in original pixels (absent objects are left out).
    Returns numpy arrays heatmap (K, h, w), offset (2, h, w), size (2K, h, w), reg_mask (K, h, w).
    """
    stride = CenterNetDetector.stride
    h, w = out_hw
    k = len(config.obj_ids)
    heatmap = np.zeros((k, h, w), np.float32)
    offset = np.zeros((2, h, w), np.float32)
    size = np.zeros((2 * k, h, w), np.float32)
    reg_mask = np.zeros((k, h, w), np.float32)
    ys, xs = np.mgrid[0:h, 0:w]
    for c, obj_id in enumerate(config.obj_ids):
        if obj_id not in boxes_xywh:
            continue
        x, y, bw, bh = boxes_xywh[obj_id]
        # Box centre and size in input pixels.
        cx = scale * (x + (bw - 1) / 2 + 0.5) - 0.5
        cy = scale * (y + (bh - 1) / 2 + 0.5) - 0.5
        sw, sh = bw * scale, bh * scale
        gx, gy = (cx - (stride - 1) / 2) / stride, (cy - (stride - 1) / 2) / stride
        j, i = int(np.clip(round(gx), 0, w - 1)), int(np.clip(round(gy), 0, h - 1))
        # CenterNet's size-adaptive gaussian, simplified: sigma ~ box size / 6 in heatmap cells.
        sigma_x, sigma_y = max(sw / stride / 6, 0.8), max(sh / stride / 6, 0.8)
        heatmap[c] = np.exp(-((xs - gx) ** 2 / (2 * sigma_x**2) + (ys - gy) ** 2 / (2 * sigma_y**2)))
        heatmap[c, i, j] = 1.0
        offset[:, i, j] = (gx - j, gy - i)
        size[2 * c:2 * c + 2, i, j] = np.log(np.maximum([sw, sh], 1.0) / config.size_scale)
        reg_mask[c, i, j] = 1.0
    return heatmap, offset, size, reg_mask


def detector_loss(outputs, heatmap, offset, size, reg_mask):
    """CenterNet's focal loss on the heatmaps plus L1 on offsets and log sizes at the centres.

    outputs: the network's (heatmap logits, offset, log size); targets as `detection_targets`, batched.
    Returns (loss, dict of floats).
    """
    logits, pred_offset, pred_size = outputs
    prob = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    positive = heatmap.eq(1.0).float()
    pos_loss = -(torch.log(prob) * (1 - prob) ** 2 * positive).sum()
    neg_loss = -(torch.log(1 - prob) * prob**2 * (1 - heatmap) ** 4 * (1 - positive)).sum()
    count = positive.sum().clamp(min=1.0)
    focal = (pos_loss + neg_loss) / count
    any_mask = reg_mask.amax(dim=1, keepdim=True)
    offset_loss = (torch.abs(pred_offset - offset) * any_mask).sum() / count
    size_mask = reg_mask.repeat_interleave(2, dim=1)
    size_loss = (torch.abs(pred_size - size) * size_mask).sum() / count
    loss = focal + offset_loss + size_loss
    return loss, {"focal": float(focal.detach()), "offset": float(offset_loss.detach()),
                  "size": float(size_loss.detach())}
