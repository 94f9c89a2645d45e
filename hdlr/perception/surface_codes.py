"""Hierarchical binary surface codes (ZebraPose, Su et al. CVPR 2022) and their per-pixel labels.

The model surface is sampled densely and split into two equal halves by a balanced 2-means, each
half again, `bits` times: a surface point's code is the path of left/right choices from the root
(most significant bit first), so the first bits name large regions and the last ones small patches.
A leaf (a full code) stands for the centroid of its points: decoding a pixel's predicted bits gives
a 2D-3D correspondence.

Labels come from ray-casting the mesh at the ground-truth pose (Open3D's RaycastingScene): every
crop pixel whose ray hits the model gets the code of the nearest sample to the hit point. For the
peg (continuous symmetry about O1 z) the ground-truth rotation is first replaced by its symmetric
equivalent closest to the identity, so equal-looking images get equal labels.
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class SurfaceCodeConfig:
    """How the surface codes are built."""

    # Code length: leaves = 2**bits (ZebraPose: 16; at least 10 here).
    bits: int = 12
    # Surface samples per leaf (the surface is sampled with 2**bits * this many points).
    points_per_leaf: int = 8
    # Lloyd iterations of each 2-means split.
    kmeans_iterations: int = 8
    # Seed of the surface sampling and the 2-means initialisation.
    seed: int = 0

    def validate(self):
        if not 10 <= self.bits <= 16:
            raise ValueError(f"surface codes: bits must be in [10, 16], got {self.bits}")
        if self.points_per_leaf < 1 or self.kmeans_iterations < 1:
            raise ValueError("surface codes: points_per_leaf and kmeans_iterations must be >= 1")


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, generator: np.random.Generator) -> np.ndarray:
    """`count` points drawn uniformly by area on a triangle mesh, (count, 3)."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not np.all(np.isfinite(area)) or area.sum() <= 0:
        raise ValueError("surface codes: mesh has no area")
    face = generator.choice(len(tri), size=count, p=area / area.sum())
    r1, r2 = generator.random(count), generator.random(count)
    s = np.sqrt(r1)
    a, b, c = 1 - s, s * (1 - r2), s * r2
    return a[:, None] * tri[face, 0] + b[:, None] * tri[face, 1] + c[:, None] * tri[face, 2]


def _balanced_split(points: np.ndarray, iterations: int, generator: np.random.Generator) -> np.ndarray:
    """Boolean 'goes right' for a balanced 2-means split: Lloyd steps, then a median cut of the margin."""
    n = len(points)
    centres = points[generator.choice(n, size=2, replace=False)]
    right = np.zeros(n, dtype=bool)
    for _ in range(iterations):
        margin = np.sum((points - centres[0]) ** 2, axis=1) - np.sum((points - centres[1]) ** 2, axis=1)
        # Balanced: the half of the points closest (relatively) to centre 1 goes right.
        right = np.zeros(n, dtype=bool)
        right[np.argsort(margin, kind="stable")[n // 2:]] = True
        centres = np.stack([points[~right].mean(axis=0), points[right].mean(axis=0)])
    return right


@dataclass
class SurfaceCodes:
    """The codes of one object: samples, their leaf ids and the leaf centroids (model frame, mm)."""

    bits: int
    points: np.ndarray  # (N, 3) surface samples
    leaf_of_point: np.ndarray  # (N,) int, leaf id = code read as an integer, MSB first
    leaf_centroids: np.ndarray  # (2**bits, 3)

    def code_bits(self, leaf_ids: np.ndarray) -> np.ndarray:
        """(..., bits) uint8 0/1 of leaf ids, most significant (coarsest) bit first."""
        shifts = np.arange(self.bits - 1, -1, -1)
        return ((np.asarray(leaf_ids)[..., None] >> shifts) & 1).astype(np.uint8)

    def leaf_ids(self, code_bits: np.ndarray) -> np.ndarray:
        """Inverse of `code_bits`: (..., bits) 0/1 -> (...) int."""
        weights = 1 << np.arange(self.bits - 1, -1, -1)
        return (np.asarray(code_bits).astype(np.int64) * weights).sum(axis=-1)

    def nearest_leaf(self, points_model: np.ndarray) -> np.ndarray:
        """Leaf id of the sample nearest to each point, (M,)."""
        from scipy.spatial import cKDTree

        if not hasattr(self, "_tree"):
            self._tree = cKDTree(self.points)
        _, index = self._tree.query(np.asarray(points_model, dtype=np.float64))
        return self.leaf_of_point[index]


def build_surface_codes(vertices: np.ndarray, faces: np.ndarray,
                        config: SurfaceCodeConfig | None = None) -> SurfaceCodes:
    """Balanced recursive 2-means codes over a dense surface sampling (deterministic for a config)."""
    config = config or SurfaceCodeConfig()
    config.validate()
    generator = np.random.default_rng(config.seed)
    leaves = 1 << config.bits
    points = sample_surface(vertices, faces, leaves * config.points_per_leaf, generator)
    leaf = np.zeros(len(points), dtype=np.int64)
    groups = [np.arange(len(points))]
    for _ in range(config.bits):
        next_groups = []
        for index in groups:
            right = _balanced_split(points[index], config.kmeans_iterations, generator)
            leaf[index] = leaf[index] * 2 + right
            next_groups += [index[~right], index[right]]
        groups = next_groups
    centroids = np.zeros((leaves, 3))
    counts = np.bincount(leaf, minlength=leaves)
    for axis in range(3):
        centroids[:, axis] = np.bincount(leaf, weights=points[:, axis], minlength=leaves) / np.maximum(counts, 1)
    return SurfaceCodes(bits=config.bits, points=points, leaf_of_point=leaf, leaf_centroids=centroids)


def canonical_symmetric_rotation(R_CM: np.ndarray, symmetric_axis: np.ndarray | None) -> np.ndarray:
    """R_CM times the rotation about the model's continuous symmetry axis that brings it closest to I.

    With the axis z (the peg), trace(R Rz(theta)) = (R00 + R11) cos + (R01 - R10) sin + R22 is largest
    at theta = atan2(R01 - R10, R00 + R11). `None` (no symmetry) returns R_CM unchanged.
    """
    R = np.asarray(R_CM, dtype=np.float64)
    if symmetric_axis is None:
        return R
    if not np.allclose(np.abs(symmetric_axis), [0, 0, 1]):
        raise NotImplementedError("surface codes: only a continuous symmetry about model z is supported")
    theta = np.arctan2(R[0, 1] - R[1, 0], R[0, 0] + R[1, 1])
    c, s = np.cos(theta), np.sin(theta)
    return R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class ModelRaycaster:
    """Ray-casts one mesh (model frame, mm) to find which model point each pixel sees."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from hdlr.perception.open3d_threads import open3d

        o3d = open3d()

        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor(np.asarray(vertices, dtype=np.float32)),
            o3d.core.Tensor(np.asarray(faces, dtype=np.uint32)),
        )

    def cast(self, uv: np.ndarray, K: np.ndarray, R_CM: np.ndarray, t_CM: np.ndarray):
        """(hit (M,) bool, p_M (M, 3) model points) for image points uv (M, 2) at pose (R_CM, t_CM mm)."""
        from hdlr.perception.open3d_threads import open3d

        o3d = open3d()

        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        rays_C = np.linalg.solve(K, np.vstack([uv.T, np.ones(len(uv))])).T
        R = np.asarray(R_CM, dtype=np.float64)
        origin_M = -R.T @ np.asarray(t_CM, dtype=np.float64).reshape(3)
        dirs_M = rays_C @ R  # R^T d for each row
        rays = np.hstack([np.broadcast_to(origin_M, dirs_M.shape), dirs_M]).astype(np.float32)
        answer = self._scene.cast_rays(o3d.core.Tensor(rays))
        t_hit = answer["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t_hit)
        p_M = origin_M + dirs_M * np.where(hit, t_hit, 0.0)[:, None]
        return hit, p_M
