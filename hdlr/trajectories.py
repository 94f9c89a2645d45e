"""Point-to-point task-space motion: quintic position, geodesic (slerp) orientation.

A segment starts from any state (pose, velocity, acceleration), so that a new goal can replace
the current one mid-motion without a jump in position or velocity, and ends at rest on the
goal. Orientation moves along R(t) = exp([theta(t)]) R0 with theta a quintic in R^3 from 0 to
log(R1 R0^T); started at rest this is exactly slerp with quintic time scaling.

`quintic_coefficients` is the one quintic: the segments here, the rest-to-rest time scaling of
the calibration path (`quintic_time_scaling`) and the compiled `_kernels.quintic_evaluate` (its
numpy twin is in the tests) all use it.
"""

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from hdlr import _kernels
from hdlr.kinematics import so3_exp, so3_log


def quintic_coefficients(x0, v0, a0, x1, duration) -> np.ndarray:
    """Coefficients c0..c5 (rows) of x(t) = sum c_k t^k with the given state at t = 0 and
    rest (zero velocity and acceleration) at x1 at t = duration."""
    x0, v0, a0, x1 = (np.asarray(v, dtype=float) for v in (x0, v0, a0, x1))
    T = float(duration)
    delta = x1 - x0
    c3 = (20 * delta - 12 * v0 * T - 3 * a0 * T**2) / (2 * T**3)
    c4 = (-30 * delta + 16 * v0 * T + 3 * a0 * T**2) / (2 * T**4)
    c5 = (12 * delta - 6 * v0 * T - a0 * T**2) / (2 * T**5)
    return np.array([x0, v0, 0.5 * a0, c3, c4, c5])


# s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: from 0 at rest to 1 at rest in unit time.
_REST_TO_REST = quintic_coefficients(0.0, 0.0, 0.0, 1.0, 1.0)


def quintic_time_scaling(tau) -> np.ndarray:
    """s(τ) of the rest-to-rest quintic on τ ∈ [0, 1] (zero velocity and acceleration at both
    ends), clamped outside."""
    return np.polynomial.polynomial.polyval(np.clip(tau, 0.0, 1.0), _REST_TO_REST)


def _polynomial(coefficients: np.ndarray, t: float):
    t2, t3 = t * t, t * t * t
    powers = np.array(
        [
            [1.0, t, t2, t3, t2 * t2, t3 * t2],
            [0.0, 1.0, 2 * t, 3 * t2, 4 * t3, 5 * t2 * t2],
            [0.0, 0.0, 2.0, 6 * t, 12 * t2, 20 * t3],
        ]
    )
    return powers @ coefficients


@dataclasses.dataclass(frozen=True)
class MotionLimits:
    max_linear_velocity: float
    max_linear_acceleration: float
    max_angular_velocity: float
    max_angular_acceleration: float
    min_duration_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class QuinticSegment:
    """One planned motion; y = [theta; p] is the quintic, R0 the start orientation."""

    t0: float
    duration: float
    R0: np.ndarray
    coefficients: np.ndarray  # (6 powers, 6 components [theta; p])

    @staticmethod
    def hold(t0: float, X_BT: RigidTransform) -> "QuinticSegment":
        coefficients = np.zeros((6, 6))
        coefficients[0, 3:] = X_BT.translation()
        return QuinticSegment(t0, 0.0, X_BT.rotation().matrix(), coefficients)

    @staticmethod
    def plan(
        t0: float,
        X_start: RigidTransform,
        V_start: np.ndarray,
        A_start: np.ndarray,
        X_goal: RigidTransform,
        limits: MotionLimits,
    ) -> "QuinticSegment":
        """From the state (X_start, V_start = [w; v], A_start) at t0 to rest at X_goal, with
        the shortest duration (to 10 %) that respects the limits."""
        R0 = X_start.rotation().matrix()
        y0 = np.concatenate([np.zeros(3), X_start.translation()])
        y1 = np.concatenate([so3_log(X_goal.rotation().matrix() @ R0.T), X_goal.translation()])
        v0 = np.asarray(V_start, dtype=float)
        a0 = np.asarray(A_start, dtype=float)
        linear = float(np.linalg.norm(y1[3:] - y0[3:]))
        angular = float(np.linalg.norm(y1[:3]))
        # Rest-to-rest quintic: peak speed 15/8 D/T, peak acceleration 10/sqrt(3) D/T^2.
        duration = max(
            limits.min_duration_s,
            1.875 * linear / limits.max_linear_velocity,
            1.875 * angular / limits.max_angular_velocity,
            math.sqrt(5.7735 * linear / limits.max_linear_acceleration),
            math.sqrt(5.7735 * angular / limits.max_angular_acceleration),
            1e-3,
        )
        # A moving start needs more time; grow until the sampled peaks are within the limits
        # (or no worse than the start state itself, which the limits cannot change).
        bounds = [
            max(limits.max_angular_velocity, 1.001 * np.linalg.norm(v0[:3])),
            max(limits.max_linear_velocity, 1.001 * np.linalg.norm(v0[3:])),
            max(limits.max_angular_acceleration, 1.001 * np.linalg.norm(a0[:3])),
            max(limits.max_linear_acceleration, 1.001 * np.linalg.norm(a0[3:])),
        ]
        for _ in range(60):
            coefficients = quintic_coefficients(y0, v0, a0, y1, duration)
            peaks = _sampled_peaks(coefficients, duration)
            if all(p <= b * 1.0001 for p, b in zip(peaks, bounds)):
                break
            duration *= 1.1
        return QuinticSegment(t0, duration, R0, coefficients)

    @property
    def end_time(self) -> float:
        return self.t0 + self.duration

    def evaluate(self, t: float):
        """(X_BT, V_BT = [w; v], A_BT = [alpha; a]) at time t, held at the ends (the compiled
        kernel; tests/test_quintic_trajectory.py holds its numpy reference)."""
        if t - self.t0 >= self.duration:
            return self._final
        T, V, A = _kernels.quintic_evaluate(max(t - self.t0, 0.0), self.coefficients, self.R0)
        return RigidTransform(T), V, A

    def __post_init__(self):
        # At rest on the goal after the end: computed once, returned for every later time.
        y = self.coefficients.sum(axis=0) if self.duration == 0.0 else _polynomial(
            self.coefficients, self.duration)[0]
        X_end = RigidTransform(RotationMatrix(so3_exp(y[:3]) @ self.R0), y[3:])
        object.__setattr__(self, "_final", (X_end, np.zeros(6), np.zeros(6)))

    def __deepcopy__(self, memo):
        # Immutable: Drake copies the State at every unrestricted update; sharing is safe.
        return self


def _sampled_peaks(coefficients: np.ndarray, duration: float, samples: int = 64):
    t = np.linspace(0.0, duration, samples)
    powers_d = np.stack([np.zeros_like(t), np.ones_like(t), 2 * t, 3 * t**2, 4 * t**3, 5 * t**4])
    powers_dd = np.stack(
        [np.zeros_like(t), np.zeros_like(t), 2 * np.ones_like(t), 6 * t, 12 * t**2, 20 * t**3]
    )
    velocity = powers_d.T @ coefficients
    acceleration = powers_dd.T @ coefficients
    return (
        np.linalg.norm(velocity[:, :3], axis=1).max(),
        np.linalg.norm(velocity[:, 3:], axis=1).max(),
        np.linalg.norm(acceleration[:, :3], axis=1).max(),
        np.linalg.norm(acceleration[:, 3:], axis=1).max(),
    )

