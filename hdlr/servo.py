"""Pose-based visual servoing on the paper's camera-frame errors, as plain functions.

Each tracked frame k (image time t_k) gives a *goal* for the TCP in the base frame, from the
encoders' rigid kinematics at the image time (latency compensation: whatever the crane did since
t_k is in the encoders, not in the goal):

- orientation (eq:rotdiff, eq:rotdiff2): R_goal = R_BT(t_k) · R_Δ(R_CO1, R_CO2), the peg's twist
  left out; the TCP position is held;
- position (eq:psm4–psm6): p_goal = p_BT(t_k) + R_BC · p_Δ,C with R_BC from the calibration, the
  orientation held.

The per-frame goals are low-passed (first order, time constant τ, slerp for the rotation) and the
streamed reference moves towards the filtered goal by at most `max_step_m` / `max_step_deg` per
update, re-sent only when it has moved by more than the deadband: the quintic / resolved-rate /
joint-control chain gets small, continuous goals, and none once the task has converged.

Why a goal and not a velocity: for a rigid crane the goal of every frame is the same pose (the
error and the motion since the image cancel), so the only feedback path left is the kinematic
model's error — the boom's bending, whose dynamic part rings at the first bending mode (2.7–3.1 Hz).
The filter's gain there is 1/√(1 + (2π f τ)²): 0.09 at 2.7 Hz for τ = 0.6 s (docs/tracking.md,
"Servo: gains and margin").
"""

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from hdlr import alignment
from hdlr.kinematics import rotation_angle, so3_exp, so3_log


# A scenario section, read by yaml_load_typed: field types must stay real types here (no
# `from __future__ import annotations` in this module).
@dataclasses.dataclass
class ServoConfig:
    """The `servo` mode of the task sequencer (`sequencer.mode: servo`)."""

    # Update period (s): the tracker's frame period; the tracker's frame of time t is used at
    # t + period (one frame of latency, the tracker's processing).
    period_s: float = 1.0 / 30.0
    # Time constant of the first-order filter of the per-frame goals (s); see the module doc.
    filter_time_constant_s: float = 0.6
    # Largest change of the streamed reference per update (m, deg): 0.12 m/s and 7.5 deg/s at
    # 30 Hz, just above the trajectory's own limits (0.1 m/s, 0.1 rad/s).
    max_step_m: float = 0.004
    max_step_deg: float = 0.25
    # The reference is re-sent only once the filtered goal is this far from it (m, deg).
    deadband_m: float = 0.0003
    deadband_deg: float = 0.02
    # A tracked object is used only while tracking (not coasting) with this contour support.
    min_confidence: float = 0.5
    # Converged when the remaining error (filtered goal against the measured TCP) has stayed under
    # the sequencer's tolerances this long (s). (Not "the trajectory at rest": every streamed
    # reference plans a quintic of at least trajectory.min_duration_s, so a servo never rests.)
    converge_hold_s: float = 0.5
    # A phase not converged after this long (s) ends as in look-then-move: orientation goes on
    # under `orientation_accept_deg`, position ends "not converged".
    orientation_max_s: float = 20.0
    position_max_s: float = 30.0
    # The two-stage approach of look-then-move (sequencer.approach_standoff) with a shorter
    # standoff (m): a servo re-measures the depth every frame on the way in, so the depth error of
    # the first (far) view does not persist as it does in a look-then-move command; the standoff
    # still keeps the tip that much further back until the lateral error is under
    # sequencer.approach_lateral_tolerance.
    approach_standoff: float = 0.015
    # The standoff goes only once the networks' filtered estimates also put the tip within
    # sequencer.approach_lateral_tolerance of the hole's axis (not the tracker alone).
    standoff_needs_network: bool = True
    # The encoders' poses kept for latency compensation (s).
    history_s: float = 1.0
    # The position phase converges only once the network's filtered estimates of an image taken
    # after the hold began put the peg tip within this lateral distance (m, in the hole's plane)
    # of where the tracker puts it; a larger disagreement restarts the hold. A gross-error check of
    # the tracker: above the networks' own lateral error (3.5 mm at most on the realistic test
    # campaign, 4 mm in the default servo case's final hold), below the hole's 8 mm clearance.
    # Measured: a tracked peg ended 16 mm off near the hole and the servo converged on it. 0: off.
    confirm_lateral_m: float = 0.005
    # Likewise the orientation phase: the swing of the peg axis onto the hole normal that the
    # network's filtered estimates ask for must lie within this (deg) of the tracker's. Measured
    # (test seed 500, case 3): the orientation servo converged on a track 2.5 deg off the true axis
    # while the networks read 2.3 deg. Above the networks' own swing error under realistic sensing
    # (median 0.2 deg on a development split of approach views, docs/perception.md). 0: off.
    confirm_orientation_deg: float = 1.0


@dataclasses.dataclass(frozen=True)
class ServoState:
    """The servo's memory between updates."""

    goal: RigidTransform | None = None  # the filtered goal, None before the first frame
    history: tuple = ()  # ((t, X_BT_measured), …), oldest first
    last_stamp: float = -math.inf  # image time of the latest frame used
    last_seen: float = math.nan  # when a frame was last usable (nan: none this phase)
    converged_since: float = math.nan
    frames: int = 0  # frames used this phase
    sent: RigidTransform | None = None  # the latest reference sent

    def __deepcopy__(self, memo):
        return self  # immutable


@dataclasses.dataclass(frozen=True)
class ServoInputs:
    """What VisualServo hands its task every update: the tracker's newest frame and the network's
    filtered estimates (None where they are not wired)."""

    tracked: object  # EstimateSet of TrackedEstimate
    network: object | None = None  # EstimateSet of the GMA-filtered network estimates


def network_disagreement(X_CO1_tracked: RigidTransform, X_CO2_tracked: RigidTransform, X_CO1_network: RigidTransform,
                         X_CO2_network: RigidTransform, X_O2Hk: RigidTransform) -> float:
    """The lateral distance (m, in hole k's plane) between where the tracker and where the network put
    the peg tip relative to the hole. The two may come from different images: the peg's position
    relative to the slab does not depend on where the camera is, only on how the crane moved the peg."""
    d_C = (alignment.position_error_C(X_CO1_network, X_CO2_network, X_O2Hk, 0.0)
           - alignment.position_error_C(X_CO1_tracked, X_CO2_tracked, X_O2Hk, 0.0))
    d_H = alignment.error_in_hole_frame(X_CO2_tracked, X_O2Hk, d_C)
    return float(np.hypot(d_H[0], d_H[1]))


def network_swing_disagreement_deg(X_CO1_tracked: RigidTransform, X_CO2_tracked: RigidTransform,
                                   X_CO1_network: RigidTransform, X_CO2_network: RigidTransform) -> float:
    """The angle (deg) between the swings (eq:rotdiff, symmetric peg: the peg axis onto the hole
    normal, in C) that the tracker's and the network's poses ask for. The two may come from
    different images; the swing changes only as much as the crane turned in between, which the
    caller bounds (the convergence hold: the crane within the orientation tolerance of its goal)."""
    R_tracked = alignment.symmetric_rotation_difference(X_CO1_tracked.rotation(), X_CO2_tracked.rotation())
    R_network = alignment.symmetric_rotation_difference(X_CO1_network.rotation(), X_CO2_network.rotation())
    return math.degrees(rotation_angle(R_tracked, R_network))


def pose_at(history: tuple, t: float) -> RigidTransform | None:
    """X_BT at time t, interpolated in the history (None when t is outside it by > 1 ms)."""
    if not history:
        return None
    times = [h[0] for h in history]
    if t < times[0] - 1e-3 or t > times[-1] + 1e-3:
        return None
    i = int(np.searchsorted(times, t))
    if i == 0 or abs(times[min(i, len(times) - 1)] - t) <= 1e-9:
        return history[min(i, len(times) - 1)][1]
    if i >= len(times):
        return history[-1][1]
    (t0, X0), (t1, X1) = history[i - 1], history[i]
    u = (t - t0) / (t1 - t0)
    return interpolate(X0, X1, u)


def interpolate(X0: RigidTransform, X1: RigidTransform, u: float) -> RigidTransform:
    """The pose u of the way from X0 to X1 (translation linear, rotation along the geodesic)."""
    R0 = X0.rotation().matrix()
    w = so3_log(X1.rotation().matrix() @ R0.T)
    R = so3_exp(u * w) @ R0
    p = (1.0 - u) * X0.translation() + u * X1.translation()
    return RigidTransform(RotationMatrix(_orthonormal(R)), p)


def step_towards(X_from: RigidTransform, X_to: RigidTransform, max_m: float, max_deg: float
                 ) -> RigidTransform:
    """From X_from towards X_to by at most max_m and max_deg."""
    d = X_to.translation() - X_from.translation()
    n = float(np.linalg.norm(d))
    p = X_from.translation() + (d * min(1.0, max_m / n) if n > 0 else 0.0)
    angle = rotation_angle(X_from.rotation(), X_to.rotation())
    u = 1.0 if angle <= math.radians(max_deg) else math.radians(max_deg) / angle
    R = interpolate(X_from, X_to, u).rotation()
    return RigidTransform(R, p)


def filter_goal(goal: RigidTransform | None, measured: RigidTransform, dt: float, tau: float
                ) -> RigidTransform:
    """First-order filter: goal + (1 − e^(−dt/τ)) (measured − goal); the first frame passes."""
    if goal is None or tau <= 0:
        return measured
    return interpolate(goal, measured, 1.0 - math.exp(-max(dt, 0.0) / tau))


def orientation_goal(X_BT_image: RigidTransform, X_CO1: RigidTransform, X_CO2: RigidTransform,
                     p_hold: np.ndarray) -> RigidTransform:
    """eq:rotdiff2 from the image time's kinematics, the TCP held at p_hold."""
    R_delta = alignment.symmetric_rotation_difference(X_CO1.rotation(), X_CO2.rotation())
    return RigidTransform(alignment.orientation_reference(X_BT_image, R_delta).rotation(), p_hold)


def position_goal(X_BT_image: RigidTransform, X_CO1: RigidTransform, X_CO2: RigidTransform,
                  X_O2Hk: RigidTransform, depth_offset: float, R_BC: RotationMatrix,
                  R_hold: RotationMatrix) -> RigidTransform:
    """eq:psm4–psm6 from the image time's kinematics, the orientation held at R_hold."""
    p_C = alignment.position_error_C(X_CO1, X_CO2, X_O2Hk, depth_offset)
    p_B = alignment.calibrated_error(R_BC, p_C)
    return alignment.position_reference(R_hold, X_BT_image.translation(), p_B)


def remaining_in_hole(goal: RigidTransform, X_BT: RigidTransform, R_BC: RotationMatrix,
                      X_CO2: RigidTransform, X_O2Hk: RigidTransform) -> np.ndarray:
    """The motion still to go (goal − measured TCP), in the hole frame: (lateral x, y, normal)."""
    R_BHk = R_BC.matrix() @ (X_CO2 @ X_O2Hk).rotation().matrix()
    return R_BHk.T @ (goal.translation() - X_BT.translation())


def moved_beyond(X_a: RigidTransform | None, X_b: RigidTransform, m: float, deg: float) -> bool:
    """Whether X_b is more than m or deg from X_a (always, when there is no X_a)."""
    if X_a is None:
        return True
    return (float(np.linalg.norm(X_b.translation() - X_a.translation())) > m
            or math.degrees(rotation_angle(X_a.rotation(), X_b.rotation())) > deg)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(R)
    return u @ vt
