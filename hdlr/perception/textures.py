"""Procedural textures for domain randomization: backgrounds (noise, stripes, checker, bricks) and
brushed or cast metal, drawn from an explicit generator (plain numpy and OpenCV).

These are the training family's textures (`TRAIN_TEXTURE_KINDS`); the unseen appearance family
(hdlr.perception.appearance) draws its own, other kinds, from hdlr.perception.unseen_textures."""

from pathlib import Path

import cv2
import numpy as np

from hdlr.perception import bop


def _smooth_noise(generator, size, scale):
    """Tileable low-frequency noise in [0, 1]."""
    coarse = generator.random((max(size // scale, 2),) * 2).astype(np.float32)
    # Resized as a 3 x 3 tiling and cut from the middle, so the edges wrap around.
    tiled = cv2.resize(np.tile(coarse, (3, 3)), (size * 3, size * 3), interpolation=cv2.INTER_CUBIC)
    noise = tiled[size:2 * size, size:2 * size]
    noise -= noise.min()
    return noise / max(noise.max(), 1e-6)


# The kinds of texture the training family draws: make_background_texture's four and the metal.
BACKGROUND_KINDS = ("noise", "stripes", "checker", "bricks")
TRAIN_TEXTURE_KINDS = (*BACKGROUND_KINDS, "metal")


def make_background_texture(generator: np.random.Generator, size: int = 256) -> np.ndarray:
    """A procedural RGB texture: noise, stripes, checker or bricks in random colours."""
    return draw_background_texture(generator, size)[1]


def draw_background_texture(generator: np.random.Generator, size: int = 256) -> tuple[str, np.ndarray]:
    """(kind, texture) of `make_background_texture`: the same draws, the kind named."""
    kind = generator.integers(4)
    c0, c1 = generator.uniform(0.05, 0.95, 3), generator.uniform(0.05, 0.95, 3)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == 0:
        t = _smooth_noise(generator, size, int(generator.integers(4, 32)))
    elif kind == 1:
        frequency = int(generator.integers(2, 16))
        angle = generator.uniform(0, np.pi)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * frequency * (np.cos(angle) * xx + np.sin(angle) * yy))
    elif kind == 2:
        n = int(generator.integers(2, 12))
        t = ((np.floor(xx * n) + np.floor(yy * n)) % 2).astype(np.float32)
    else:
        rows = int(generator.integers(4, 16))
        row = np.floor(yy * rows)
        brick_x = (xx * rows / 2 + 0.5 * (row % 2)) % 1.0
        mortar = (np.abs((yy * rows) % 1.0 - 0.5) > 0.45) | (np.abs(brick_x - 0.5) > 0.47)
        t = np.where(mortar, 1.0, 0.25 * _smooth_noise(generator, size, 8)).astype(np.float32)
    t = t[..., None]
    image = (1 - t) * c0 + t * c1
    image += generator.normal(0, 0.02, image.shape)
    return BACKGROUND_KINDS[int(kind)], (np.clip(image, 0, 1) * 255).astype(np.uint8)


def make_metal_texture(generator: np.random.Generator, size: int = 256) -> np.ndarray:
    """Brushed or cast metal look: streaked noise around a grey / tinted base colour."""
    base = generator.uniform(0.35, 0.9) * (1 + generator.uniform(-0.08, 0.08, 3))
    streaks = cv2.blur(generator.random((size, size)).astype(np.float32), (int(generator.integers(15, 60)), 1))
    spots = _smooth_noise(generator, size, int(generator.integers(8, 48)))
    value = base[None, None, :] * (0.8 + 0.25 * streaks[..., None] + 0.15 * (spots[..., None] - 0.5))
    return (np.clip(value, 0, 1) * 255).astype(np.uint8)


def write_texture(path: Path, rgb: np.ndarray) -> str:
    """Writes an RGB texture as an uncompressed PNG (a temporary file the renderer reads once:
    zlib took ~6 ms per texture) and returns its path as a string."""
    bop.write_image(path, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), bop.PNG_UNCOMPRESSED)
    return str(path)
