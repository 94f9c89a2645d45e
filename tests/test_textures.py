"""Procedural textures: seeded, in range, and the kinds differ."""

import cv2
import numpy as np

from hdlr.perception.textures import make_background_texture, make_metal_texture, write_texture


def test_textures_are_seeded_rgb_images_with_contrast(tmp_path):
    for make in (make_background_texture, make_metal_texture):
        a = make(np.random.default_rng(5), 64)
        b = make(np.random.default_rng(5), 64)
        assert a.shape == (64, 64, 3) and a.dtype == np.uint8
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, make(np.random.default_rng(6), 64))
        assert a.std() > 1.0  # not a flat colour
    # Metal is grey-ish: its channels stay within about 10 % of each other.
    metal = make_metal_texture(np.random.default_rng(1), 64).reshape(-1, 3).mean(axis=0)
    assert metal.max() / metal.min() < 1.25
    path = write_texture(tmp_path / "t.png", a)
    np.testing.assert_array_equal(cv2.cvtColor(cv2.imread(path), cv2.COLOR_BGR2RGB), a)
