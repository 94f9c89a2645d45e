"""What each injected fault does to a signal (issue 14, item 4): plain functions of images,
estimates, joint vectors and poses, used by the thin fault systems in hdlr/systems and by the
tests. `fault_active` is when a fault strikes, counted from the start of a task phase."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix


def fault_start_time(phase_start: dict, phase: str, start_s: float) -> float:
    """When a fault `start_s` after the start of `phase` strikes (s), inf while that phase has
    not begun; `phase` "" counts from the simulation's start."""
    if not phase:
        return float(start_s)
    begun = phase_start.get(phase)
    return math.inf if begun is None else float(begun) + float(start_s)


def fault_active(t: float, phase_start: dict, phase: str, start_s: float,
                 duration_s: float) -> bool:
    """The fault is on at time `t`: from its start for `duration_s` (a half-open window)."""
    start = fault_start_time(phase_start, phase, start_s)
    return start <= t + 1e-9 and t + 1e-9 < start + duration_s


# ------------------------------------------------------------------------------- images

def black_image(rgba: np.ndarray) -> np.ndarray:
    """A blacked-out colour frame (opaque)."""
    out = np.zeros_like(rgba)
    if out.shape[-1] == 4:
        out[..., 3] = 255
    return out


def scaled_image(rgba: np.ndarray, gain: float) -> np.ndarray:
    """The colour channels times `gain` (a sudden lighting change), clipped to 0..255."""
    out = rgba.copy()
    out[..., :3] = np.clip(np.rint(rgba[..., :3].astype(np.float32) * gain), 0, 255).astype(rgba.dtype)
    return out


def garbage_image(rgba: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Uniform noise in every colour channel (a corrupted stream)."""
    out = rng.integers(0, 256, size=rgba.shape, dtype=np.uint8).astype(rgba.dtype)
    if out.shape[-1] == 4:
        out[..., 3] = 255
    return out


def garbage_depth(depth: np.ndarray, rng: np.random.Generator, low_m: float = 0.3,
                  high_m: float = 5.0) -> np.ndarray:
    """Uniform noise depths in [low_m, high_m] (a corrupted stream)."""
    return rng.uniform(low_m, high_m, size=depth.shape).astype(depth.dtype)


def region_pixels(shape, region) -> tuple[slice, slice]:
    """(rows, cols) of the rectangle [u_low, v_low, u_high, v_high] given in image fractions."""
    height, width = shape[:2]
    u0, v0, u1, v1 = (float(x) for x in region)
    if not (0.0 <= u0 < u1 <= 1.0 and 0.0 <= v0 < v1 <= 1.0):
        raise ValueError(f"fault region must be 0 <= low < high <= 1, got {list(region)}")
    return (slice(int(round(v0 * height)), int(round(v1 * height))),
            slice(int(round(u0 * width)), int(round(u1 * width))))


def depth_dropout(depth: np.ndarray, region) -> np.ndarray:
    """The depth image with no returns (0 m, what the sensor reports as too close / invalid)
    inside the region."""
    out = depth.copy()
    rows, cols = region_pixels(depth.shape, region)
    out[rows, cols] = 0.0
    return out


# ------------------------------------------------------------------------------ estimates

NAN_POSE = RigidTransform(RotationMatrix(np.full((3, 3), np.nan)), np.full(3, np.nan))


def nan_estimates(estimates):
    """The EstimateSet with every pose NaN (score and stamp kept): what a numerical failure in
    the estimator would publish; downstream must reject it."""
    return dataclasses.replace(estimates, estimates=tuple(
        dataclasses.replace(e, X_CO=NAN_POSE, reason="") if e.X_CO is not None else e
        for e in estimates.estimates))


def delayed_estimates(history, t: float, extra_latency_s: float, fallback):
    """The newest EstimateSet of `history` ((arrival time, set), oldest first) that arrived at
    least `extra_latency_s` before `t`, else `fallback`: publications held back."""
    chosen = fallback
    for arrival, estimates in history:
        if arrival <= t - extra_latency_s + 1e-9:
            chosen = estimates
    return chosen


# --------------------------------------------------------------------------- joint signals

def encoder_spike(q: np.ndarray, joint: int, magnitude_rad: float) -> np.ndarray:
    """The encoder angles with one joint off by `magnitude_rad`."""
    out = np.array(q, dtype=float)
    out[joint] += magnitude_rad
    return out


def stuck_valve(u: np.ndarray, joint: int, held: float) -> np.ndarray:
    """The valve commands with one spool at `held` whatever it is commanded (stuck or
    saturated), clipped to the valve's range [-1, 1]."""
    out = np.array(u, dtype=float)
    out[joint] = float(np.clip(held, -1.0, 1.0))
    return out


# -------------------------------------------------------------------------------- geometry

def occluder_pose_C(progress: float, distance_m: float, sweep_half_width_m: float
                    ) -> RigidTransform:
    """The board's pose in the camera frame at `progress` 0..1 of its crossing: `distance_m`
    ahead on the optical axis (C z), moving along C x from -half width to +half width."""
    x = (2.0 * float(np.clip(progress, 0.0, 1.0)) - 1.0) * sweep_half_width_m
    return RigidTransform([x, 0.0, distance_m])


def sweep_half_width(distance_m: float, fx: float, width_px: int, board_width_m: float) -> float:
    """How far to each side the board starts and ends so it is out of the image at both ends of
    its crossing (half the image's width at that distance plus half the board)."""
    return 0.5 * width_px * distance_m / fx + 0.5 * board_width_m
