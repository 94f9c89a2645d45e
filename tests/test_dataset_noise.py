"""The dataset's noise: depth noise grows with distance, colour noise has the drawn size, both seeded."""

import numpy as np
import pytest

from hdlr.perception.dataset_config import DatasetConfig
from hdlr.perception.dataset_noise import add_dataset_noise, apply_depth_noise
from hdlr.scenario.vision import CameraConfig


def test_depth_noise_grows_with_distance_and_is_seeded():
    config = CameraConfig(depth_noise_std_at_1m=0.002, depth_dropout_fraction=0.01)
    depth = np.full((200, 200), 1.0, dtype=np.float32)
    depth[:, 100:] = 3.0
    depth[0, 0] = np.inf
    depth[0, 1] = 0.0
    before = depth.copy()
    noisy = apply_depth_noise(depth, config, np.random.default_rng(4))
    np.testing.assert_array_equal(depth, before)
    assert noisy[0, 0] == 0.0 and noisy[0, 1] == 0.0
    near, far = noisy[1:, :100], noisy[1:, 100:]
    assert np.mean(near == 0) == pytest.approx(0.01, abs=0.004)
    assert np.std(near[near > 0]) == pytest.approx(0.002, rel=0.05)
    assert np.std(far[far > 0]) == pytest.approx(0.002 * 9, rel=0.05)
    assert abs(np.mean(far[far > 0]) - 3.0) < 0.002
    np.testing.assert_array_equal(noisy, apply_depth_noise(depth, config, np.random.default_rng(4)))
    # Values beyond the range become invalid.
    assert np.all(apply_depth_noise(np.full((4, 4), 7.0), config, np.random.default_rng(0)) == 0)


def test_colour_noise_stays_within_its_drawn_width_and_depth_noise_is_drawn_by_probability():
    camera = CameraConfig(depth_noise_std_at_1m=0.002, depth_dropout_fraction=0.0)
    rgb = np.full((60, 80, 3), 128, np.uint8)
    rgb[0, 0] = 255  # clipped, not wrapped
    depth = np.full((60, 80), 2.0, np.float32)
    never = DatasetConfig(rgb_noise_std_max=6.0, depth_noise_probability=0.0)
    noisy_rgb, same_depth = add_dataset_noise(never, camera, np.random.default_rng(1), rgb, depth)
    assert noisy_rgb.dtype == np.uint8 and noisy_rgb[0, 0].max() == 255
    spread = np.abs(noisy_rgb[1:].astype(int) - 128)
    assert 0 < spread.max() <= round(6.0 * np.sqrt(3.0)) and same_depth is depth
    always = DatasetConfig(rgb_noise_std_max=0.0, depth_noise_probability=1.0)
    clean_rgb, noisy_depth = add_dataset_noise(always, camera, np.random.default_rng(1), rgb, depth)
    assert clean_rgb is rgb and np.std(noisy_depth) == pytest.approx(0.002 * 4, rel=0.1)
    again = add_dataset_noise(always, camera, np.random.default_rng(1), rgb, depth)[1]
    np.testing.assert_array_equal(noisy_depth, again)
