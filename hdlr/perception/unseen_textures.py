"""Textures of the unseen appearance family (evaluation only; hdlr.perception.appearance): kinds the
training family (hdlr.perception.textures) never draws.

- "dead_leaves": overlapping discs of random colour with a power-law size distribution, the
  classic model of natural images' statistics (Lee, Mumford and Huang 2001): photographic-like
  clutter with edges at every scale and orientation.
- "fine_checker" and "fine_stripes": binary, near black and white, 3-8 times finer than the
  training family's checker and (sinusoidal, coloured) stripes, at any angle.
- "brushed_aluminium": a bright grey, faintly streaked base colour for the slab's PBR metal.
"""

import cv2
import numpy as np

UNSEEN_BACKGROUND_KINDS = ("dead_leaves", "fine_checker", "fine_stripes")
UNSEEN_TEXTURE_KINDS = (*UNSEEN_BACKGROUND_KINDS, "brushed_aluminium")


def _dead_leaves(generator: np.random.Generator, size: int) -> np.ndarray:
    """Discs with radius density ~ r^-3 between size / 170 (1.5 px at 256) and size / 5, drawn until
    the canvas is full (each disc occludes those drawn before it); ~10^4 discs at any size."""
    image = np.zeros((size, size, 3), np.float32)
    covered = np.zeros((size, size), np.uint8)
    r_min, r_max = max(size / 170, 1.0), size / 5
    while covered.mean() < 0.999:
        # Inverse-CDF of the r^-3 density on [r_min, r_max].
        u = generator.random(64)
        radii = 1.0 / np.sqrt(1.0 / r_min**2 - u * (1.0 / r_min**2 - 1.0 / r_max**2))
        centres = generator.uniform(0, size, (64, 2))
        colours = generator.uniform(0.0, 1.0, (64, 3))
        for (x, y), r, colour in zip(centres, radii, colours):
            centre, radius = (int(x), int(y)), max(int(round(r)), 1)
            cv2.circle(image, centre, radius, tuple(float(c) for c in colour), -1, cv2.LINE_AA)
            cv2.circle(covered, centre, radius, 1, -1)
    return image


def _binary_pattern(generator: np.random.Generator, size: int, kind: str) -> np.ndarray:
    angle = generator.uniform(0, np.pi)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    u = np.cos(angle) * xx + np.sin(angle) * yy
    v = -np.sin(angle) * xx + np.cos(angle) * yy
    if kind == "fine_checker":
        n = int(generator.integers(24, 64))
        t = (np.floor(u * n) + np.floor(v * n)) % 2
    else:
        n = int(generator.integers(32, 96))
        t = (np.floor(2 * u * n) % 2).astype(np.float32)
    dark, bright = generator.uniform(0.0, 0.08, 3), generator.uniform(0.9, 1.0, 3)
    return ((1 - t[..., None]) * dark + t[..., None] * bright).astype(np.float32)


def draw_unseen_background_texture(generator: np.random.Generator, size: int = 256,
                                   kinds=UNSEEN_BACKGROUND_KINDS) -> tuple[str, np.ndarray]:
    """(kind, RGB uint8 texture) of one of `kinds` (a subset of UNSEEN_BACKGROUND_KINDS)."""
    unknown = set(kinds) - set(UNSEEN_BACKGROUND_KINDS)
    if unknown or not kinds:
        raise ValueError(f"unseen background kinds must be among {UNSEEN_BACKGROUND_KINDS}, got {list(kinds)}")
    kind = kinds[int(generator.integers(len(kinds)))]
    image = _dead_leaves(generator, size) if kind == "dead_leaves" else _binary_pattern(generator, size, kind)
    image += generator.normal(0, 0.01, image.shape)
    return kind, (np.clip(image, 0, 1) * 255).astype(np.uint8)


def make_brushed_aluminium_texture(generator: np.random.Generator, size: int = 256) -> np.ndarray:
    """The slab's base colour: bright grey (0.85-0.95) with fine streaks of +-4 %, along the width."""
    base = generator.uniform(0.85, 0.95) * (1 + generator.uniform(-0.015, 0.015, 3))
    streaks = cv2.blur(generator.random((size, size)).astype(np.float32), (int(generator.integers(40, 120)), 1))
    streaks = (streaks - streaks.mean()) / max(float(streaks.std()), 1e-6)
    value = base[None, None, :] * (1.0 + 0.04 * np.clip(streaks, -2.5, 2.5)[..., None] / 2.5)
    return (np.clip(value, 0, 1) * 255).astype(np.uint8)

