"""The dataset generator's noise on Drake's noise-free renders: colour noise and stereo-like depth
noise (plain numpy). Deliberately simple domain randomization for training data; `camera` is a
CameraConfig (hdlr.scenario.vision), whose depth_* fields set the depth noise.
"""

import math

import numpy as np

from hdlr.perception.dataset_config import DatasetConfig


def apply_depth_noise(depth_m: np.ndarray, camera, generator: np.random.Generator) -> np.ndarray:
    """Stereo-like noise on a depth image in metres; invalid pixels (0, inf, nan) stay invalid as 0.

    Each valid pixel gets zero-mean Gaussian noise with std
    depth_noise_std_at_1m * z^2, a fraction depth_dropout_fraction of valid
    pixels is dropped to 0, and values outside [depth_min, depth_max] become 0.
    Returns a new float32 array; the input is not modified.
    """
    depth = np.array(depth_m, dtype=np.float32, copy=True)
    valid = np.isfinite(depth) & (depth > 0)
    depth[~valid] = 0.0
    z = depth[valid]
    z = z + generator.standard_normal(z.shape, dtype=np.float32) * camera.depth_noise_std_at_1m * z**2
    if camera.depth_dropout_fraction > 0:
        z[generator.random(z.shape) < camera.depth_dropout_fraction] = 0.0
    z[(z < camera.depth_min) | (z > camera.depth_max)] = 0.0
    depth[valid] = z
    return depth


def add_dataset_noise(config: DatasetConfig, camera, generator: np.random.Generator, rgb: np.ndarray,
                     depth: np.ndarray):
    """(rgb, depth) with one image's colour noise and, with depth_noise_probability, stereo depth noise."""
    rgb_std = generator.uniform(0.0, config.rgb_noise_std_max)
    if rgb_std > 0:
        # Uniform integer noise of the drawn std (cheaper than Gaussian, same second moment).
        half_width = max(int(round(rgb_std * math.sqrt(3.0))), 1)
        noise = generator.integers(-half_width, half_width + 1, rgb.shape, dtype=np.int16)
        noise += rgb  # in place: no temporary images
        rgb = np.clip(noise, 0, 255, out=noise).astype(np.uint8)
    if generator.random() < config.depth_noise_probability:
        depth = apply_depth_noise(depth, camera, generator)
    return rgb, depth
