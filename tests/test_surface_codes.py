"""Surface codes: balanced, hierarchical, invertible; symmetry-aware canonical rotations; ray-cast labels."""

import numpy as np
import pytest

from hdlr.models.objects import BOP_MODELS_DIR
from hdlr.perception.bop import load_ply
from hdlr.perception.surface_codes import (
    ModelRaycaster,
    SurfaceCodeConfig,
    build_surface_codes,
    canonical_symmetric_rotation,
)


@pytest.fixture(scope="module")
def slab_codes():
    v, f = load_ply(BOP_MODELS_DIR / "obj_000002.ply")
    return build_surface_codes(v, f, SurfaceCodeConfig(bits=10, points_per_leaf=4)), v, f


def test_codes_are_balanced_and_invertible(slab_codes):
    codes, _, _ = slab_codes
    counts = np.bincount(codes.leaf_of_point, minlength=1 << 10)
    assert counts.min() == counts.max() == 4  # every leaf holds points_per_leaf samples
    leaves = np.arange(1 << 10)
    bits = codes.code_bits(leaves)
    assert bits.shape == (1 << 10, 10) and np.array_equal(codes.leaf_ids(bits), leaves)
    assert bits[1, -1] == 1 and bits[512, 0] == 1  # MSB first


def test_codes_are_hierarchical(slab_codes):
    codes, _, _ = slab_codes
    p, leaf = codes.points, codes.leaf_of_point
    # Points sharing a longer code prefix are closer: the spread of a group shrinks with depth.
    spreads = []
    for depth in (1, 4, 8):
        group = leaf >> (10 - depth)
        spreads.append(np.mean([p[group == g].std(axis=0).sum() for g in np.unique(group)]))
    assert spreads[0] > 1.5 * spreads[1] > 2.0 * spreads[2]
    # A leaf's points lie close to its centroid (a few mm on a 400 x 300 mm plate).
    assert np.median(np.linalg.norm(p - codes.leaf_centroids[leaf], axis=1)) < 10.0


def test_same_config_same_codes():
    v, f = load_ply(BOP_MODELS_DIR / "obj_000001.ply")
    a = build_surface_codes(v, f, SurfaceCodeConfig(bits=10, points_per_leaf=2, seed=3))
    b = build_surface_codes(v, f, SurfaceCodeConfig(bits=10, points_per_leaf=2, seed=3))
    assert np.array_equal(a.leaf_of_point, b.leaf_of_point)
    with pytest.raises(ValueError, match="bits"):
        SurfaceCodeConfig(bits=8).validate()


def _rz(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_canonical_rotation_is_the_closest_symmetric_equivalent():
    rng = np.random.default_rng(0)
    import cv2

    for _ in range(20):
        R, _ = cv2.Rodrigues(rng.normal(size=3) * 0.5)
        canonical = canonical_symmetric_rotation(R, np.array([0, 0, 1.0]))
        # Same symmetry axis, and no rotation about it does better.
        assert np.allclose(canonical[:, 2], R[:, 2])
        best = max(np.trace(R @ _rz(t)) for t in np.linspace(0, 2 * np.pi, 721))
        assert np.trace(canonical) >= best - 1e-4
        # Every symmetric equivalent maps to the same canonical rotation.
        spun = R @ _rz(rng.uniform(0, 6.28))
        assert np.allclose(canonical_symmetric_rotation(spun, np.array([0, 0, 1.0])), canonical)
    assert np.array_equal(canonical_symmetric_rotation(R, None), R)


def test_raycaster_hits_the_front_face():
    v, f = load_ply(BOP_MODELS_DIR / "obj_000002.ply")
    caster = ModelRaycaster(v, f)
    K = np.array([[640.0, 0, 639.5], [0, 640.0, 359.5], [0, 0, 1]])
    # Slab 1 m ahead, facing the camera: the centre pixel sees a front-face point near x=y=z=0.
    hit, p = caster.cast(np.array([[639.5, 359.5], [0.0, 0.0]]), K, np.eye(3), np.array([0, 0, 1000.0]))
    assert hit[0] and not hit[1]
    assert np.allclose(p[0], [0, 0, 0], atol=1e-3)
