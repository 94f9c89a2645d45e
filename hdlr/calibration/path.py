"""The calibration path of eq:psm1–psm3: a short asymmetric point-to-point path with the TCP
orientation held, along the TCP's own n and s axes, and its one executor.

`CalibrationPathExecutor` is the pure step function that runs the path against the trajectory
generator; `hdlr calibrate` (CalibrationPathSequencer) and the loop's TaskSequencer both drive
it, so the calibration that is graded is the one the loop runs.
"""


import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform

from hdlr.trajectories import quintic_time_scaling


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
    """When the path starts and how long it rests around its motions (`CalibrationPathExecutor`)."""

    # Simulation time [s] at which `hdlr calibrate` starts the path from the current TCP pose.
    # Not used inside the loop: there the TaskSequencer starts the path as soon as the
    # orientation phase is done; every other setting below applies there too.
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


def segment_position(p_start: np.ndarray, p_end: np.ndarray, tau) -> np.ndarray:
    """The position at normalised time tau (clamped to [0, 1]) of the rest-to-rest quintic
    point-to-point motion from p_start to p_end: p_start + s(tau) (p_end - p_start)."""
    return p_start + quintic_time_scaling(tau) * (p_end - p_start)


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
        active = times >= t_start
        p_BT[active] = segment_position(p[i], p[i + 1], (times[active, None] - t_start) / duration)
        t_start += duration
    return p_BT, waypoints[0].rotation().matrix()


class CalibrationPathExecutor:
    """Runs the calibration path against the trajectory generator, one step at a time.

    A pure function of (status, time, goal status) -> new status, with the status a
    `CalibrationPathStatus` (hdlr.systems.messages; read by attribute and changed with
    `dataclasses.replace`, since this layer cannot import it). `start` takes the waypoints of
    eq:psm1–psm3 from the start pose and holds it with the recording on; `lead_time_s` later the
    first segment begins. A segment streams references to X_BT_ref every `reference_period_s`
    along its quintic profile over its `segment_durations`, then sends its end waypoint; the
    next segment begins once the goal status reports that waypoint accepted and arrived and
    `settle_time_s` has passed (and never before its duration is over). After the last one
    settles the path is "done" and the recording stops. A goal rejected by the trajectory stops
    it as "failed" with the reason. `status.X_BT_ref` is the reference to command.
    """

    def __init__(self, path: CalibrationPathConfig, execution: CalibrationSequencerConfig):
        _check_config(path)
        self.path = path
        self.execution = execution

    def start(self, status, t: float, X_BT_start: RigidTransform):
        """The status of a path that starts now from X_BT_start (recording, at rest)."""
        waypoints = tuple(calibration_path_waypoints(X_BT_start, self.path))
        return dataclasses.replace(
            status, phase="recording", waypoint_index=0, num_waypoints=len(waypoints),
            start_time=t, segment_start_time=t, accepted_before=0, rejected_before=0,
            waypoint_sent=False, last_reference_time=math.nan, end_time=math.nan,
            failure_reason="", waypoints=waypoints, X_BT_ref=waypoints[0])

    def step(self, status, t: float, goal_status):
        """One update at time t: the new status (`status` itself when nothing changes)."""
        if status.phase not in ("recording", "moving"):
            return status
        if status.phase == "recording":
            if t >= status.segment_start_time + self.execution.lead_time_s - 1e-9:
                return self._start_segment(status, 1, t, goal_status)
            return status
        i = status.waypoint_index
        if goal_status.rejected > status.rejected_before:
            return dataclasses.replace(
                status, phase="failed", end_time=t,
                failure_reason=f"waypoint {i} rejected: {goal_status.last_rejection}")
        duration = self.path.segment_durations[i - 1]
        if not status.waypoint_sent:
            tau = (t - status.segment_start_time) / duration
            if tau >= 1.0 - 1e-9:
                return dataclasses.replace(
                    status, waypoint_sent=True, accepted_before=goal_status.accepted,
                    last_reference_time=t, X_BT_ref=status.waypoints[i])
            if t >= status.last_reference_time + self.execution.reference_period_s - 1e-9:
                return dataclasses.replace(status, last_reference_time=t,
                                           X_BT_ref=self._along(status, i, tau))
            return status
        if goal_status.accepted <= status.accepted_before:
            return status  # the trajectory has not taken the waypoint yet
        ready = max(goal_status.arrival_time + self.execution.settle_time_s,
                    status.segment_start_time + duration)
        if t < ready - 1e-9:
            return status
        if i + 1 < status.num_waypoints:
            return self._start_segment(status, i + 1, t, goal_status)
        return dataclasses.replace(status, phase="done", end_time=t)

    def _start_segment(self, status, index: int, t: float, goal_status):
        """Segment `index` begins: its first streamed reference, or its end waypoint at once."""
        streamed = self.execution.reference_period_s > 0.0
        status = dataclasses.replace(
            status, phase="moving", waypoint_index=index, segment_start_time=t,
            accepted_before=goal_status.accepted, rejected_before=goal_status.rejected,
            waypoint_sent=not streamed, last_reference_time=t)
        X_BT_ref = self._along(status, index, 0.0) if streamed else status.waypoints[index]
        return dataclasses.replace(status, X_BT_ref=X_BT_ref)

    @staticmethod
    def _along(status, index: int, tau: float) -> RigidTransform:
        """The pose at normalised time tau of segment `index` (the path holds the orientation)."""
        X_start, X_end = status.waypoints[index - 1], status.waypoints[index]
        return RigidTransform(X_start.rotation(), segment_position(
            X_start.translation(), X_end.translation(), tau))
