"""The values that travel on the systems' abstract ports: small frozen dataclasses.

Every type here crosses a port, so a system imports its neighbours' messages from this module,
never from the neighbour itself. They are immutable: `__deepcopy__` returns the object, since
Drake copies abstract state and values often and sharing an immutable value is safe.

The pure step functions of the algorithm layer (`hdlr.sequencing`, `hdlr.consistency`,
`hdlr.gma`, `hdlr.calibration.path`) read these by attribute and change them with
`dataclasses.replace`; they cannot import this module (it sits a layer above them).
"""

from __future__ import annotations

import dataclasses
import math

from pydrake.math import RigidTransform

from hdlr.calibration.result import CalibrationResult
from hdlr.calibration.trajectory import PoseTrajectory


class _Immutable:
    def __deepcopy__(self, memo):
        return self


# --------------------------------------------------------------------------- perception

@dataclasses.dataclass(frozen=True)
class ObjectEstimate(_Immutable):
    """One object's pose in the camera frame, or why there is none."""

    obj_id: int
    X_CO: RigidTransform | None  # None: no estimate
    score: float = 0.0
    reason: str = ""  # '' for a usable estimate; else "not detected: …", "rejected: …"
    stamp: float = float("nan")  # time of the image it came from (s)
    samples: int = 0  # filtered estimates: accepted samples in the filter since its last reset
    note: str = ""  # filtered estimates: why the latest raw estimate was not used, if it was not

    @property
    def valid(self) -> bool:
        return self.X_CO is not None and not self.reason


@dataclasses.dataclass(frozen=True)
class EstimateSet(_Immutable):
    """The estimates of every object from one image, published at `published` (s)."""

    stamp: float = float("nan")  # image time (s); nan before the first estimate
    published: float = float("nan")
    source: str = "none"  # "oracle", "network", "oracle+checked+gma", …
    estimates: tuple[ObjectEstimate, ...] = ()

    def get(self, obj_id: int) -> ObjectEstimate:
        for estimate in self.estimates:
            if estimate.obj_id == obj_id:
                return estimate
        return ObjectEstimate(obj_id, None, reason="no estimate yet")


# --------------------------------------------------------------------------- motion

@dataclasses.dataclass(frozen=True)
class GoalStatus(_Immutable):
    """What became of the goals sent to the trajectory so far."""

    accepted: int = 0
    rejected: int = 0
    last_rejection: str = ""  # reason of the latest rejected goal, empty if none
    goal_time: float = float("nan")  # when the current motion started
    arrival_time: float = float("nan")  # when it ends at rest


@dataclasses.dataclass(frozen=True)
class CalibrationPathStatus(_Immutable):
    """Where the calibration path (eq:psm1–psm3) is; the state of its executor
    (`hdlr.calibration.path.step_calibration_path`).

    `phase` is "waiting" (not started), "recording" (at rest before the first move), "moving",
    "done" or "failed" (a goal was rejected; `failure_reason` says why)."""

    phase: str = "waiting"
    waypoint_index: int = 0  # index of the waypoint being approached (1 … n)
    num_waypoints: int = 0  # n + 1 including the start
    start_time: float = math.nan  # when the path started (recording rose)
    segment_start_time: float = math.nan
    accepted_before: int = 0  # goal_status.accepted when the current waypoint was sent
    rejected_before: int = 0  # goal_status.rejected when the current segment started
    waypoint_sent: bool = False  # whether the segment's end waypoint itself has been sent
    last_reference_time: float = math.nan  # when the latest streamed goal was sent
    end_time: float = math.nan  # when the path finished (done or failed)
    failure_reason: str = ""
    waypoints: tuple = ()  # X_BT of eq:psm1–psm3, the start first; empty before the start
    X_BT_ref: RigidTransform = dataclasses.field(default_factory=RigidTransform)  # commanded now

    @property
    def finished(self) -> bool:
        return self.phase in ("done", "failed")

    @property
    def recording(self) -> bool:
        """Whether the calibration records now: from the start until the last waypoint settled."""
        return self.phase in ("recording", "moving")


@dataclasses.dataclass(frozen=True)
class SequencerStatus(_Immutable):
    """What the task sequencer is doing and why (its `status` output)."""

    phase: str = "orientation"  # orientation, calibration, position, done, aborted
    step: str = "settling"  # awaiting_goal, moving, settling, looking, path, calibrating, holding
    reason: str = ""  # why the task aborted or ended unconverged; '' otherwise
    note: str = ""  # why it is holding right now (e.g. waiting for vision), '' if not
    commands: tuple = ()  # ((phase, number of vision commands or path segments), …)
    phase_start: tuple = ()  # ((phase, time s), …)
    phase_end: tuple = ()
    command_times: tuple = ()  # ((phase, t), …) every vision goal sent, every path segment begun
    orientation_error_deg: float = float("nan")  # peg axis to hole normal, last look
    position_error_Hk: tuple = (float("nan"),) * 3  # eq:psm4 error in the hole frame, last look
    calibration: object = None  # the CalibrationResult in use
    unsafe_refused: int = 0  # goals this sequencer refused to send (non-finite, too large)
    converged: bool = False

    @property
    def finished(self) -> bool:
        return self.phase in ("done", "aborted")

    def count(self, phase: str) -> int:
        return dict(self.commands).get(phase, 0)


# --------------------------------------------------------------------------- calibration

@dataclasses.dataclass(frozen=True)
class VisualOdometryStatus(_Immutable):
    """What the odometry has done since it was last enabled."""

    enabled: bool = False
    num_frames: int = 0  # frames offered since enabled
    num_failures: int = 0  # of those, frames that failed
    last_success: bool = False  # whether the latest frame was tracked
    last_reason: str = ""  # why the latest failed frame failed, empty if none has
    frame_time: float = math.nan  # capture time [s] of the latest frame
    X_C0C: RigidTransform = dataclasses.field(default_factory=RigidTransform)  # at frame_time

    @property
    def failure_fraction(self) -> float:
        return self.num_failures / self.num_frames if self.num_frames else 0.0


@dataclasses.dataclass(frozen=True)
class MotionCalibration(_Immutable):
    """The MotionCalibrator's outcome.

    `phase` is "idle" (nothing recorded yet), "recording", "calibrated" or "failed". `result` is
    set only when calibrated: a failed calibration is never published, its reason is in
    `failure_reason` and a method's own failed result, if it ran, in `rejected_result`. The
    recorded trajectories are kept so that other methods can be run on the same data.
    """

    phase: str = "idle"
    result: CalibrationResult | None = None
    failure_reason: str = ""
    rejected_result: CalibrationResult | None = None
    vo: PoseTrajectory | None = None  # X_C0C(t) from visual odometry
    tcp: PoseTrajectory | None = None  # X_BT(t) from the rigid kinematics
    num_vo_frames_offered: int = 0
    num_vo_failures: int = 0
    calibration_time: float = float("nan")  # simulation time [s] at which it was computed

    @property
    def calibrated(self) -> bool:
        return self.result is not None


# --------------------------------------------------------------------------- tracking

@dataclasses.dataclass(frozen=True)
class TrackedEstimate(ObjectEstimate):
    """An ObjectEstimate of the PoseTracker (its EstimateSet's source is "tracker"): `score` is the
    contour support of the latest frame. While `coasting` the pose is the last confirmed one, held
    (still valid; `note` says why); a lost or uninitialised track has no pose and a reason."""

    status: str = "uninitialised"  # uninitialised, tracking, coasting, lost
    coasting: bool = False
    reinitializations: int = 0  # network poses taken since the start
