"""The geometric moving average (GMA) on SE(3) that smooths the pose estimates, and its delay.

`filter_estimates` is the GmaFilter's step: one published estimate set in, the new per-object
filtered estimates out. Estimates are the `ObjectEstimate`/`EstimateSet` messages of
hdlr.systems.messages, read by attribute and changed with `dataclasses.replace` (this layer
cannot import them).
"""

import dataclasses
import math

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform


# A scenario section, read by yaml_load_typed: its field types must stay real types here (no
# `from __future__ import annotations` in this module).
@dataclasses.dataclass
class GmaConfig:
    # Weight of the newest estimate in the geometric moving average (1 = no filtering).
    weight: float = 0.25
    # A filter that saw no accepted estimate for this long restarts from the next one (s).
    reset_after_s: float = 3.0


def check_weight(weight: float) -> None:
    if not 0.0 < weight <= 1.0:
        raise ValueError(f"GMA weight must lie in (0, 1], got {weight}")


def sign_consistent(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """q or -q (wxyz), whichever lies in the hemisphere of `reference` (q and -q are one rotation)."""
    return -q if float(np.dot(q, reference)) < 0.0 else q


def slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (wxyz) from q0 (u = 0) to q1 (u = 1)."""
    c = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    if c > 0.9995:  # nearly equal: the chord is the arc, and sin(theta) would divide by ~0
        q = (1.0 - u) * q0 + u * q1
        return q / np.linalg.norm(q)
    theta = math.acos(c)
    return (math.sin((1.0 - u) * theta) * q0 + math.sin(u * theta) * q1) / math.sin(theta)


def gma_update(X_filtered: RigidTransform | None, X_new: RigidTransform, weight: float
               ) -> RigidTransform:
    """One step of the geometric moving average on SE(3): z_k = w x_k + (1 - w) z_{k-1}.

    Positions average linearly; orientations are slerped from the filtered towards the new
    quaternion by `weight` (sign-consistent, normalized). The first sample passes through.
    """
    check_weight(weight)
    if X_filtered is None:
        return RigidTransform(X_new)
    p = (1.0 - weight) * X_filtered.translation() + weight * X_new.translation()
    q0 = X_filtered.rotation().ToQuaternion().wxyz()
    q1 = sign_consistent(X_new.rotation().ToQuaternion().wxyz(), q0)
    q = slerp(q0, q1, weight)
    return RigidTransform(Quaternion(q / np.linalg.norm(q)), p)


def gma_filter_sequence(poses: list[RigidTransform], weight: float) -> list[RigidTransform]:
    """The GMA of a whole sequence (what the GmaFilter applies sample by sample)."""
    out, X = [], None
    for pose in poses:
        X = gma_update(X, pose, weight)
        out.append(X)
    return out


def filter_estimates(filtered: dict, estimates, obj_ids, config: GmaConfig) -> dict:
    """The filter's new per-object estimates {obj_id: ObjectEstimate} after one published set.

    An accepted raw estimate enters the average (the first one, or the first after
    `reset_after_s` without one, starts it again); a missing or rejected one leaves the filtered
    pose as it was, its stamp (of its last accepted image) showing its age, with the raw reason
    as its note; an object never seen has no pose and the raw reason.
    """
    out = dict(filtered)
    for obj_id in obj_ids:
        raw = estimates.get(obj_id)
        old = filtered.get(obj_id)
        if old is not None and old.X_CO is not None \
                and estimates.stamp - old.stamp > config.reset_after_s:
            old = None  # too long without an accepted estimate: start again
        if raw.valid:
            X = gma_update(None if old is None else old.X_CO, raw.X_CO, config.weight)
            samples = 1 if old is None else old.samples + 1
            out[obj_id] = dataclasses.replace(raw, X_CO=X, reason="", samples=samples, note="")
        elif old is not None and old.X_CO is not None:
            out[obj_id] = dataclasses.replace(old, note=raw.reason)  # held, stamp shows age
        else:
            out[obj_id] = dataclasses.replace(
                raw, X_CO=None, score=0.0, reason=raw.reason or "no estimate",
                stamp=float("nan"), samples=0, note="")
    return out


# --------------------------------------------------------------------------- delay

def gma_delay(weight: float, period_s: float) -> dict:
    """Delay of the GMA: mean lag (1 - w)/w samples (the centroid of its impulse response) and
    the measured time for a unit step to reach 50 % and 63 %, at the perception period."""
    check_weight(weight)
    step = [RigidTransform([0.0, 0.0, 0.0])] + [RigidTransform([0.0, 0.0, 1.0])] * 200
    z = np.array([X.translation()[2] for X in gma_filter_sequence(step, weight)])[1:]

    def samples_to(level):
        return int(np.argmax(z >= level - 1e-12))  # samples after the step, 0 = at once

    return {
        "weight": weight,
        "period_s": period_s,
        "mean_lag_s": (1.0 - weight) / weight * period_s,
        "step_50_percent_s": samples_to(0.5) * period_s,
        "step_63_percent_s": samples_to(1.0 - math.exp(-1.0)) * period_s,
    }


def measured_lag_s(times: np.ndarray, raw: np.ndarray, filtered: np.ndarray) -> float:
    """The lag (s) by which the filtered signal best follows the raw one: the shift of whole
    samples that minimises the mean squared difference filtered(t) - raw(t - lag); nan when there
    are too few samples. Assumes uniform sampling (one value per image)."""
    times, raw, filtered = (np.asarray(a, dtype=float) for a in (times, raw, filtered))
    n = len(times)
    if n < 8:
        return float("nan")
    dt = float(np.median(np.diff(times)))
    lags = np.arange(0, min(20, n // 2))
    cost = [float(np.mean((filtered[k:] - raw[: n - k]) ** 2)) for k in lags]
    return float(lags[int(np.argmin(cost))] * dt)
