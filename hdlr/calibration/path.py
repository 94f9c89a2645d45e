"""The calibration path of eq:psm1–psm3: a short asymmetric point-to-point path with the TCP
orientation held, along the TCP's own n and s axes."""


import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform


@dataclasses.dataclass
class CalibrationPathConfig:
    """Parameters of eq:psm1–psm3 and of the quintic point-to-point motions that execute them."""

    # Segment lengths D_i [m], one per segment (paper: D1 = 0.05, D2 = 0.2).
    segment_lengths: list[float] = dataclasses.field(default_factory=lambda: [0.05, 0.2])
    # Segment directions γ_i [rad] in the TCP's n–s plane, measured from n towards s
    # (paper: γ1 = 0, γ2 = π/2).
    segment_angles: list[float] = dataclasses.field(
        default_factory=lambda: [0.0, math.pi / 2])
    # Duration of each quintic point-to-point segment [s]. The paper gives none; 2 s + 4 s keeps
    # the peak speed under 0.1 m/s and measured as accurate as 10 s + 20 s with a third of the
    # rendered frames (docs/calibration.md).
    segment_durations: list[float] = dataclasses.field(default_factory=lambda: [2.0, 4.0])


@dataclasses.dataclass
class CalibrationSequencerConfig:
    """When the path starts and how long it rests around its motions."""

    # Simulation time [s] at which the path starts from the current TCP pose.
    start_time_s: float = 0.2
    # Recording (and VO) runs this long [s] at rest before the first waypoint is sent, so that
    # C0 is a frame at rest.
    lead_time_s: float = 0.2
    # Rest [s] after each arrival before the next waypoint (and after the last, before the
    # recording stops), letting the boom's oscillation decay.
    settle_time_s: float = 0.3
    # Each segment is executed in its `segment_durations` by streaming goals along its quintic
    # profile at this period [s]: the trajectory generator's own speed limits would drive it
    # several times faster, and the dynamic boom deflection of a fast path costs the matching
    # accuracy. 0 sends only the waypoints (each segment then moves at the trajectory's limits
    # and the duration is only the least time spent on it).
    reference_period_s: float = 0.1


def _check_config(config: CalibrationPathConfig) -> None:
    n = len(config.segment_lengths)
    if n == 0 or len(config.segment_angles) != n or len(config.segment_durations) != n:
        raise ValueError(
            "CalibrationPathConfig needs one length, one angle and one duration per segment, got "
            f"{len(config.segment_lengths)}, {len(config.segment_angles)}, "
            f"{len(config.segment_durations)}")
    if any(not math.isfinite(d) or d <= 0 for d in config.segment_lengths):
        raise ValueError(f"segment lengths must be positive: {config.segment_lengths}")
    if any(not math.isfinite(g) for g in config.segment_angles):
        raise ValueError(f"segment angles must be finite: {config.segment_angles}")
    if any(not math.isfinite(t) or t <= 0 for t in config.segment_durations):
        raise ValueError(f"segment durations must be positive: {config.segment_durations}")


def calibration_path_waypoints(
        X_BT: RigidTransform,
        config: CalibrationPathConfig = CalibrationPathConfig()) -> list[RigidTransform]:
    """Returns the waypoints X_BT_1 … X_BT_{n+1} of eq:psm1–psm3; the first is X_BT itself.

    p_{i+1} = p_i + D_i cos(γ_i) n + D_i sin(γ_i) s, with n and s the first two columns of R_BT
    (eq:clc0) of the start pose; every waypoint keeps the start orientation R_BT.
    """
    _check_config(config)
    R_BT = X_BT.rotation()
    R = R_BT.matrix()
    n_B, s_B = R[:, 0], R[:, 1]  # eq:clc0
    p_BT = np.array(X_BT.translation(), dtype=float)
    waypoints = [RigidTransform(R_BT, p_BT)]
    for D, gamma in zip(config.segment_lengths, config.segment_angles):
        p_BT = p_BT + D * math.cos(gamma) * n_B + D * math.sin(gamma) * s_B  # eq:psm1–psm3
        waypoints.append(RigidTransform(R_BT, p_BT))
    return waypoints


def quintic_time_scaling(tau: np.ndarray) -> np.ndarray:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on τ ∈ [0, 1] (zero velocity and acceleration at both ends)."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def sample_calibration_path(
        waypoints: list[RigidTransform], segment_durations: list[float],
        times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions p_BT(t) (N×3) and the held rotation R_BT (3×3) of the quintic point-to-point
    execution of the path at `times` [s] from its start; clamped before 0 and after the end."""
    if len(segment_durations) != len(waypoints) - 1:
        raise ValueError("need one duration per segment")
    times = np.asarray(times, dtype=float)
    p = np.array([w.translation() for w in waypoints])
    p_BT = np.repeat(p[:1], len(times), axis=0)
    t_start = 0.0
    for i, duration in enumerate(segment_durations):
        s = quintic_time_scaling((times - t_start) / duration)[:, None]
        active = times >= t_start
        p_BT[active] = (p[i] + s * (p[i + 1] - p[i]))[active]
        t_start += duration
    return p_BT, waypoints[0].rotation().matrix()
