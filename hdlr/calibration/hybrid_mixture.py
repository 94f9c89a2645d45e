"""Hybrid mixture model registration of 6-DOF point sets (Min, Wang, Meng, IROS 2018).

Every point carries a position and a unit orientation vector. The moved source points are the
centroids of a mixture whose position part is an isotropic Gaussian (σ²) and whose orientation
part is a von Mises–Fisher distribution (κ), plus a uniform outlier component (weight w). EM:
the E-step gives the posterior of each (target, source) pair; the M-step has a closed form, a
weighted Kabsch (SVD) over positions and orientation vectors together, then σ², κ and w. σ² is
annealed from a large start so that the first iterations see the whole shape.
"""


import dataclasses
import math

import numpy as np

from hdlr.kinematics import rotation_angle


@dataclasses.dataclass
class HybridMixtureConfig:
    """Tuning of the hybrid mixture EM."""

    # Initial position standard deviation [m]; covers the coarse-alignment error.
    initial_sigma: float = 0.01
    # σ² may shrink by at most this factor per iteration (deterministic annealing).
    anneal_rate: float = 0.6
    # Floor on σ [m] so that noise-free data stay well conditioned.
    min_sigma: float = 0.0001
    # Initial von Mises–Fisher concentration κ of the orientation vectors.
    initial_kappa: float = 10.0
    # Ceiling on κ (1/√κ ≈ 5.7° spread). The orientation vectors here are directions of motion
    # taken from the same positions (central differences over keyframes 4 mm apart), so a VO error
    # of a few tenths of a millimetre that persists along a stretch of the path tilts them together:
    # a bias, not a spread, which the ML estimate of κ cannot see. Uncapped (5000, 0.8°) it let
    # those directions outweigh the positions and cost up to 0.5° on the loop's calibration paths
    # (docs/calibration.md, "Directions of motion"); 100 leaves them a weak cue.
    max_kappa: float = 100.0
    # Initial weight w of the uniform outlier component; re-estimated within the bounds below.
    initial_outlier_weight: float = 0.05
    min_outlier_weight: float = 0.01
    max_outlier_weight: float = 0.5
    # EM stops when the update moves the transform less than these, or after max_iterations
    # (then the matching fails). Near its optimum EM converges linearly and can crawl: a
    # realistic test-campaign path (seed 600, case 20) needed 145 iterations (0.04 s) and failed
    # under the old cap of 100, 0.01 deg from its converged R_BC.
    tolerance_rotation: float = 1e-6  # [rad]
    tolerance_translation: float = 1e-6  # [m]
    max_iterations: int = 500


@dataclasses.dataclass(frozen=True)
class HybridMixtureSolution:
    """R, t map source into target: y ≈ R x + t, m ≈ R n."""

    R: np.ndarray
    t: np.ndarray
    sigma2: float
    kappa: float
    outlier_weight: float
    iterations: int
    converged: bool


def _kabsch_rotation(A: np.ndarray) -> np.ndarray:
    """The rotation maximising tr(Rᵀ A)."""
    U, _, Vt = np.linalg.svd(A)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    return U @ D @ Vt


def register_hybrid_mixture(x: np.ndarray, n: np.ndarray, y: np.ndarray, m: np.ndarray,
                            config: HybridMixtureConfig = HybridMixtureConfig(),
                            x_weights: np.ndarray | None = None,
                            y_weights: np.ndarray | None = None,
                            R0: np.ndarray | None = None,
                            t0: np.ndarray | None = None) -> HybridMixtureSolution:
    """Registers source (x, n) (M×3 positions, M×3 unit vectors) to target (y, m) (N×3, N×3).

    Optional weights are multiplicities: a source point of weight c has mixing coefficient
    ∝ c, a target point of weight c counts c times in the M-step, as if c identical points had
    been merged into it.
    """
    M, N = len(x), len(y)
    a = np.ones(M) if x_weights is None else np.asarray(x_weights, dtype=float)
    c = np.ones(N) if y_weights is None else np.asarray(y_weights, dtype=float)
    log_mixing = np.log(a / a.sum())
    total_weight = c.sum()
    R = np.eye(3) if R0 is None else np.array(R0, dtype=float)
    t = np.zeros(3) if t0 is None else np.array(t0, dtype=float)
    sigma2 = config.initial_sigma**2
    kappa = config.initial_kappa
    w = config.initial_outlier_weight
    # Uniform outlier density over the target's bounding box (with σ margin) and the sphere.
    extent = np.ptp(y, axis=0) + 2.0 * config.initial_sigma
    log_outlier_density = -math.log(float(np.prod(extent))) - math.log(4.0 * math.pi)
    converged = False
    iterations = 0
    for _ in range(config.max_iterations):
        iterations += 1
        # E-step: log posterior of target i coming from centroid j, against the outlier term.
        x_moved = x @ R.T + t
        n_moved = n @ R.T
        d2 = np.sum(y * y, axis=1)[:, None] + np.sum(x_moved * x_moved, axis=1)[None, :] \
            - 2.0 * y @ x_moved.T
        log_vmf_normaliser = math.log(kappa / (2.0 * math.pi * (1.0 - math.exp(-2.0 * kappa))))
        log_p = (-d2 / (2.0 * sigma2) + kappa * (m @ n_moved.T - 1.0)
                 - 1.5 * math.log(2.0 * math.pi * sigma2) + log_vmf_normaliser
                 + math.log(1.0 - w) + log_mixing[None, :])
        log_outlier = math.log(w) + log_outlier_density
        row_max = np.maximum(log_p.max(axis=1), log_outlier)
        P = np.exp(log_p - row_max[:, None])
        P *= (c / (P.sum(axis=1) + np.exp(log_outlier - row_max)))[:, None]
        # M-step: weighted Kabsch over positions and orientation vectors together.
        Np = P.sum()
        if Np < 3.0:
            break
        Px, Py = P.sum(axis=0), P.sum(axis=1)
        mu_x, mu_y = Px @ x / Np, Py @ y / Np
        xc, yc = x - mu_x, y - mu_y
        A_position = yc.T @ P @ xc
        A_orientation = m.T @ P @ n
        R_new = _kabsch_rotation(A_position / sigma2 + kappa * A_orientation)
        t_new = mu_y - R_new @ mu_x
        sigma2_ml = (Py @ np.sum(yc * yc, axis=1) + Px @ np.sum(xc * xc, axis=1)
                     - 2.0 * np.sum(R_new * A_position)) / (3.0 * Np)
        sigma2 = max(sigma2_ml, config.anneal_rate * sigma2, config.min_sigma**2)
        r_bar = np.clip(np.sum(R_new * A_orientation) / Np, 1e-6, 1.0 - 1e-9)
        kappa = float(np.clip(r_bar * (3.0 - r_bar**2) / (1.0 - r_bar**2), 1e-3,
                              config.max_kappa))  # Banerjee et al. approximation, d = 3
        w = float(np.clip(1.0 - Np / total_weight, config.min_outlier_weight, config.max_outlier_weight))
        d_angle = rotation_angle(R, R_new)
        d_translation = np.linalg.norm(t_new - t)
        R, t = R_new, t_new
        annealing = sigma2 > max(sigma2_ml, config.min_sigma**2) * 1.0001
        if (not annealing and d_angle < config.tolerance_rotation
                and d_translation < config.tolerance_translation):
            converged = True
            break
    return HybridMixtureSolution(R=R, t=t, sigma2=sigma2, kappa=kappa, outlier_weight=w,
                                 iterations=iterations, converged=converged)
