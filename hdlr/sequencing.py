"""The look-then-move task of the paper's Section 3.4 as pure step functions: orientation,
the calibration path, position, hold.

`LookThenMove.step` takes the sequencer's state (`SequencerState`: status, goal, look, path)
and this period's inputs and returns the parts that changed, by name; the TaskSequencer keeps
each part in its own abstract state. The status, path status, estimates and goal status are the
messages of hdlr.systems.messages, read by attribute and changed with `dataclasses.replace`
(this layer cannot import them).
"""

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform

from hdlr import alignment
from hdlr.calibration.path import CalibrationPathExecutor
from hdlr.kinematics import rotation_angle
from hdlr.servo import ServoConfig, ServoState


# A scenario section, read by yaml_load_typed: its field types must stay real types here (no
# `from __future__ import annotations` in this module).
@dataclasses.dataclass
class SequencerConfig:
    """The task sequencer: look-then-move (the paper's method) or continuous visual servoing."""

    # "look_then_move" (the paper: each command waits for the crane to settle and for
    # samples_per_look filtered estimates) or "servo" (orientation and position servoed on the
    # pose tracker every frame, hdlr.servo_task; the calibration path between them as here).
    mode: str = "look_then_move"
    # The servo mode's settings; the tolerances, limits and timeouts below apply to both modes.
    servo: ServoConfig = dataclasses.field(default_factory=ServoConfig)

    # Hole k of the slab (index into hole_frames()); the largest (8 mm radial clearance).
    hole_index: int = 3
    # Depth offset z_o of eq:psm4: the tip stops this far in front of the hole (m).
    depth_offset: float = 0.010
    # Approach in two stages: while the lateral error exceeds approach_lateral_tolerance (m), a
    # position command stops approach_standoff (m) further back than depth_offset (0: off), so an
    # early depth error cannot put the peg on the slab's face (a development case touched it 0.6 mm
    # deep, 33 mm off the hole's axis, on its first position command under realistic sensing).
    approach_standoff: float = 0.03
    approach_lateral_tolerance: float = 0.004
    # Update period of the sequencer (s); it also runs the calibration path's executor.
    period_s: float = 0.05
    # Time waited after a move has arrived before looking (s): the boom settles.
    settle_time_s: float = 1.0
    # Accepted estimates that must enter the filter after settling before a look is taken.
    samples_per_look: int = 15
    # A look during which one object has had no accepted estimate for this long aborts the task (s).
    look_timeout_s: float = 6.0
    # A look still short of its samples after this long aborts too (s): too many estimates rejected
    # for the filter to fill (measured: 1 case in 10 needed over 6 s).
    look_max_s: float = 30.0
    # Orientation: converged under this peg-axis error (deg); at most this many commands; after
    # the last one the task goes on only under the acceptance angle (deg).
    orientation_tolerance_deg: float = 0.25
    max_orientation_commands: int = 4
    orientation_accept_deg: float = 1.5
    # Orientation refined near the slab (deg; 0: off; docs/pipeline.md "Near orientation"): RGB
    # sees the slab's normal 1.5-4 deg off from afar, ~0.1-0.3 deg near. After the first position
    # command, a look whose axis error exceeds it turns the tool about the peg tip by eq:rotdiff
    # with its position correction (at most max_near_orientation_commands); R_BC turns with it.
    near_orientation_tolerance_deg: float = 0.0
    max_near_orientation_commands: int = 2
    # Position: converged when the lateral and depth errors are under these (m).
    lateral_tolerance: float = 0.0012
    depth_tolerance: float = 0.006
    max_position_commands: int = 8
    # Largest motion one vision command may ask for; larger ones abort as unsafe (m, deg).
    max_command_translation: float = 1.2
    max_command_rotation_deg: float = 25.0
    # Time for the calibrator to publish its result after the path (s).
    calibration_timeout_s: float = 10.0
    # A calibrated R_BC farther than this from the kinematic camera rotation (the encoders' R_BT at
    # the path start) is refused (deg): mount error (<= ~2 deg) and bending (~0.5 deg) stay well
    # inside it, a calibration from failed odometry does not (169 deg from garbage, docs/faults.md).
    max_calibration_rotation_deg: float = 5.0
    # Held after convergence, for the last-5-s metrics (s).
    final_hold_s: float = 6.0
    # The whole task aborts when not finished by then (s of simulated time).
    task_timeout_s: float = 240.0


@dataclasses.dataclass(frozen=True)
class GoalCommand:
    """The goal on X_BT_ref and what the trajectory has made of the latest vision goal."""

    X_BT_ref: RigidTransform
    sent_time: float = 0.0  # when the latest vision goal was sent
    accepted_at_send: int = 0  # goal_status.accepted and .rejected then
    rejected_at_send: int = 0
    arrival_time: float = math.nan  # when the latest move ends at rest

    def __deepcopy__(self, memo):
        return self  # immutable


@dataclasses.dataclass(frozen=True)
class Look:
    """The look under way: when it started and the filter's sample counts then."""

    start: float = math.nan
    samples_at_start: tuple = ()  # ((obj_id, filter samples), …)


@dataclasses.dataclass(frozen=True)
class SequencerState:
    status: object  # SequencerStatus: phase, step, counts, errors, reasons (the status output)
    goal: GoalCommand
    look: Look
    path: object  # CalibrationPathStatus: the calibration path's executor
    servo: ServoState = ServoState()  # the servo mode's memory (unused by look-then-move)


def _add(pairs: tuple, key, value) -> tuple:
    d = dict(pairs)
    d[key] = d.get(key, 0) + value
    return tuple(d.items())


def _put(pairs: tuple, key, value) -> tuple:
    d = dict(pairs)
    d[key] = value
    return tuple(d.items())


def _changes(old: SequencerState, new: SequencerState) -> dict:
    return {f.name: getattr(new, f.name) for f in dataclasses.fields(SequencerState)
            if getattr(new, f.name) is not getattr(old, f.name)}


class LookThenMove:
    """Looks, then moves, until the peg sits in front of hole k; then holds (see TaskSequencer).

    Orientation (eq:rotdiff, eq:rotdiff2, the peg's twist left out) look after look; then the
    calibration path (eq:psm1–psm3) run by `CalibrationPathExecutor` from the measured pose,
    recording on; then, once the calibrator's result is in and the crane has settled, position
    (eq:psm4–psm6) look after look; then hold. Any fault aborts with its reason.
    """

    def __init__(self, config: SequencerConfig, X_O2Hk: RigidTransform, peg_id: int,
                 slab_id: int, path: CalibrationPathExecutor):
        self.config = config
        self.X_O2Hk = RigidTransform(X_O2Hk)
        self.peg, self.slab = int(peg_id), int(slab_id)
        self.path = path

    def initialize(self, state: SequencerState, t: float, X_BT: RigidTransform) -> dict:
        """The state at the start, from a default one: holding X_BT, awaiting it as a goal (the
        trajectory takes the initial hold as its first goal)."""
        status = dataclasses.replace(state.status, phase_start=(("orientation", t),),
                                     step="awaiting_goal")
        new = dataclasses.replace(state, status=status, goal=GoalCommand(RigidTransform(X_BT), t))
        if not alignment.is_finite_pose(X_BT):
            new = self._abort(new, t, "non-finite X_BT_measured at start")
        return _changes(state, new)

    def step(self, state: SequencerState, t: float, estimates, X_BT: RigidTransform,
             goal_status, calibration) -> dict:
        """One sequencer period: {part name: new value} of the parts that changed."""
        if state.status.finished:
            return {}
        return _changes(state, self._step(state, t, estimates, X_BT, goal_status, calibration))

    # ------------------------------------------------------------------ logic

    def _step(self, s, t, estimates, X_BT, goal_status, calibration) -> SequencerState:
        c = self.config
        if not alignment.is_finite_pose(X_BT):
            return self._abort(s, t, "non-finite X_BT_measured: holding")
        if t > c.task_timeout_s:
            return self._abort(s, t, f"task timeout: not finished after {c.task_timeout_s:g} s")
        step = s.status.step
        if step == "awaiting_goal":
            if goal_status.rejected > s.goal.rejected_at_send:
                return self._abort(s, t, f"goal rejected by the trajectory: "
                                         f"{goal_status.last_rejection}")
            if goal_status.accepted > s.goal.accepted_at_send and \
                    goal_status.goal_time >= s.goal.sent_time - 1e-9:
                goal = dataclasses.replace(s.goal, arrival_time=goal_status.arrival_time)
                return self._status(dataclasses.replace(s, goal=goal), step="moving")
            return s
        if step == "moving":
            return s if t < s.goal.arrival_time else self._status(s, step="settling")
        if step == "settling":
            arrival = s.goal.arrival_time
            if math.isfinite(arrival) and t < arrival + c.settle_time_s:
                return s
            samples = tuple((i, estimates.get(i).samples) for i in (self.peg, self.slab))
            return self._status(dataclasses.replace(s, look=Look(t, samples)), step="looking",
                                note="")
        if step == "path":
            return self._follow_path(s, t, goal_status)
        if step == "calibrating":
            return self._await_calibration(s, t, calibration, X_BT)
        if step == "looking":
            return self._look(s, t, estimates, X_BT, goal_status)
        return s

    def _look(self, s, t, estimates, X_BT, goal_status):
        c = self.config
        ready, missing, lost = [], [], []
        before = dict(s.look.samples_at_start)
        for obj_id, name in ((self.peg, "peg"), (self.slab, "slab")):
            e = estimates.get(obj_id)
            start = before.get(obj_id, 0)
            if e.samples < start:  # the filter restarted since: count from its restart
                start = 0
            fresh = e.valid and e.stamp >= s.look.start - 1e-9 and \
                e.samples - start >= c.samples_per_look
            if fresh:
                ready.append(e)
            else:
                why = e.note or e.reason or "collecting estimates"
                missing.append(f"{name}: {why}")
                # Seen last: the newest accepted image of this look (none yet: the look's start).
                seen = max(s.look.start, e.stamp) if e.valid and e.stamp == e.stamp \
                    else s.look.start
                if t - seen > c.look_timeout_s:
                    lost.append(f"{name}: {why}")
        if missing:
            if lost:
                return self._abort(s, t, f"vision lost for {c.look_timeout_s:g} s: "
                                         + "; ".join(lost))
            if t - s.look.start > c.look_max_s:
                return self._abort(s, t, f"look incomplete after {c.look_max_s:g} s (fewer than "
                                         f"{c.samples_per_look} accepted samples): "
                                         + "; ".join(missing))
            note = "holding: waiting for vision: " + "; ".join(missing)
            return s if note == s.status.note else self._status(s, note=note)
        peg, slab = ready
        if s.status.phase == "orientation":
            return self._orient(s, t, peg.X_CO, slab.X_CO, X_BT, goal_status)
        return self._position(s, t, peg.X_CO, slab.X_CO, X_BT, goal_status)

    def _orient(self, s, t, X_CO1, X_CO2, X_BT, goal_status):
        c = self.config
        error = alignment.axis_angle_deg(X_CO1.rotation(), X_CO2.rotation())
        s = self._status(s, orientation_error_deg=error)
        n = s.status.count("orientation")
        if error < c.orientation_tolerance_deg or n >= c.max_orientation_commands:
            if error >= c.orientation_accept_deg:
                return self._abort(s, t, f"orientation not converged after {n} commands: "
                                         f"{error:.2f} deg > {c.orientation_accept_deg:g} deg")
            return self._start_calibration(s, t, X_BT)
        R_delta = alignment.symmetric_rotation_difference(
            X_CO1.rotation(), X_CO2.rotation())  # eq:rotdiff
        goal = alignment.orientation_reference(X_BT, R_delta)  # eq:rotdiff2
        return self._send(s, t, goal, goal_status)

    def _start_calibration(self, s, t, X_BT):
        s = self._next_phase(s, t, "calibration")
        path = self.path.start(s.path, t, X_BT)  # from the measured pose, as `hdlr calibrate`
        # Every goal within the per-command limits: check the whole path before it starts.
        previous = s.goal.X_BT_ref
        for waypoint in path.waypoints:
            reason = self._refusal(waypoint, previous)
            if reason:
                return self._refuse(s, t, f"calibration path: {reason}")
            previous = waypoint
        s = dataclasses.replace(s, path=path, goal=dataclasses.replace(
            s.goal, X_BT_ref=path.X_BT_ref))
        return self._status(s, step="path", note="")

    def _follow_path(self, s, t, goal_status):
        path = self.path.step(s.path, t, goal_status)
        if path is s.path:
            return s
        began = path.waypoint_index != s.path.waypoint_index
        s = dataclasses.replace(s, path=path)
        if path.phase == "failed":
            return self._abort(s, t, f"calibration path failed: {path.failure_reason}")
        if began:  # a path segment counts as one command of the phase
            s = self._status(s, commands=_add(s.status.commands, "calibration", 1),
                             command_times=s.status.command_times + (("calibration", t),))
        if path.X_BT_ref is not s.goal.X_BT_ref:
            s = dataclasses.replace(s, goal=dataclasses.replace(s.goal, X_BT_ref=path.X_BT_ref))
        if path.phase == "done":  # the last waypoint has settled; the recording stops
            s = dataclasses.replace(s, goal=dataclasses.replace(
                s.goal, arrival_time=goal_status.arrival_time))
            s = self._status(s, step="calibrating")
        return s

    def _await_calibration(self, s, t, calibration, X_BT):
        c = self.config
        if calibration is None or not hasattr(calibration, "success"):
            if t - s.path.end_time > c.calibration_timeout_s:
                return self._abort(s, t, f"calibration: no result {c.calibration_timeout_s:g} s "
                                         "after the path")
            note = "holding: waiting for the calibration result"
            return s if s.status.note == note else self._status(s, note=note)
        if not calibration.success:
            return self._abort(s, t, f"calibration failed: {calibration.failure_reason}")
        R = calibration.R_BC.matrix()
        if not np.all(np.isfinite(R)) or abs(np.linalg.det(R) - 1.0) > 1e-6:
            return self._abort(s, t, "calibration failed: non-finite or improper R_BC")
        R_BT = s.path.waypoints[0].rotation() if s.path.waypoints else X_BT.rotation()
        off = math.degrees(rotation_angle(calibration.R_BC, R_BT))
        if off > c.max_calibration_rotation_deg:
            return self._abort(s, t, f"calibration implausible: R_BC {off:.1f} deg from the "
                                     f"kinematic camera rotation > {c.max_calibration_rotation_deg:g}"
                                     " deg")
        s = self._next_phase(s, t, "position")
        # The first position look, like any after a move, counts only estimates after settling.
        return self._status(s, calibration=calibration, step="settling", note="")

    def _position(self, s, t, X_CO1, X_CO2, X_BT, goal_status):
        c = self.config
        p_C = alignment.position_error_C(X_CO1, X_CO2, self.X_O2Hk, c.depth_offset)  # eq:psm4
        p_Hk = alignment.error_in_hole_frame(X_CO2, self.X_O2Hk, p_C)
        lateral, depth = float(np.hypot(p_Hk[0], p_Hk[1])), float(abs(p_Hk[2]))
        s = self._status(s, position_error_Hk=tuple(float(v) for v in p_Hk))
        n = s.status.count("position")
        turn = self._near_turn(s, X_CO1, X_CO2, n)
        if turn is None and lateral < c.lateral_tolerance and depth < c.depth_tolerance:
            return self._finish(s, t, converged=True, reason="")
        if n >= c.max_position_commands:
            return self._finish(s, t, converged=False, reason=(
                f"position not converged after {n} commands: lateral {1e3 * lateral:.2f} mm, "
                f"depth {1e3 * depth:.2f} mm"))
        if lateral > c.approach_lateral_tolerance and c.approach_standoff > 0:
            # Not yet over the hole: stop short by the standoff (along the hole's normal, like z_o).
            p_C = alignment.position_error_C(X_CO1, X_CO2, self.X_O2Hk, c.depth_offset + c.approach_standoff)
        R_BC = self._R_BC(s)
        p_B = alignment.calibrated_error(R_BC, p_C)  # eq:psm5
        if turn is None:
            goal = alignment.position_reference(
                s.goal.X_BT_ref.rotation(), X_BT.translation(), p_B)  # eq:psm6
            return self._send(s, t, goal, goal_status)
        goal = alignment.turn_about_tip_reference(s.goal.X_BT_ref.rotation(), X_BT.translation(), p_B,
                                                  R_BC, turn, X_CO1.translation())
        s = self._status(s, commands=_add(s.status.commands, "near_orientation", 1))
        return self._send(s, t, goal, goal_status)

    def _near_turn(self, s, X_CO1, X_CO2, n):
        """The camera-frame rotation of a near-orientation command (eq:rotdiff), or None."""
        c = self.config
        if (c.near_orientation_tolerance_deg > 0 and n >= 1
                and s.status.count("near_orientation") < c.max_near_orientation_commands
                and alignment.axis_angle_deg(X_CO1.rotation(), X_CO2.rotation()) > c.near_orientation_tolerance_deg):
            return alignment.symmetric_rotation_difference(X_CO1.rotation(), X_CO2.rotation())
        return None

    def _R_BC(self, s):
        """The calibrated R_BC, turned as the tool has been since the calibration path."""
        R_BC = s.status.calibration.R_BC
        if s.status.count("near_orientation") == 0 or not s.path.waypoints:
            return R_BC
        return s.goal.X_BT_ref.rotation() @ s.path.waypoints[0].rotation().inverse() @ R_BC

    # ------------------------------------------------------------------ helpers

    def _refusal(self, goal: RigidTransform, X_BT_from: RigidTransform) -> str:
        """Why `goal` must not be sent after X_BT_from ('' when it may)."""
        c = self.config
        if not alignment.is_finite_pose(goal):
            return "non-finite goal"
        move = float(np.linalg.norm(goal.translation() - X_BT_from.translation()))
        turn = math.degrees(rotation_angle(X_BT_from.rotation(), goal.rotation()))
        if move > c.max_command_translation:
            return f"goal {move:.2f} m away > {c.max_command_translation:g} m"
        if turn > c.max_command_rotation_deg:
            return f"goal turns {turn:.1f} deg > {c.max_command_rotation_deg:g} deg"
        return ""

    def _refuse(self, s, t, reason):
        s = self._status(s, unsafe_refused=s.status.unsafe_refused + 1)
        return self._abort(s, t, f"unsafe command refused: {reason}")

    def _send(self, s, t, goal, goal_status):
        reason = self._refusal(goal, s.goal.X_BT_ref)
        if reason:
            return self._refuse(s, t, reason)
        phase = s.status.phase
        s = self._status(s, step="awaiting_goal", note="",
                         commands=_add(s.status.commands, phase, 1),
                         command_times=s.status.command_times + ((phase, t),))
        return dataclasses.replace(s, goal=dataclasses.replace(
            s.goal, X_BT_ref=goal, sent_time=t, accepted_at_send=goal_status.accepted,
            rejected_at_send=goal_status.rejected))

    @staticmethod
    def _status(s, **changes):
        return dataclasses.replace(s, status=dataclasses.replace(s.status, **changes))

    def _next_phase(self, s, t, phase):
        status = s.status
        return self._status(s, phase=phase, phase_end=_put(status.phase_end, status.phase, t),
                            phase_start=_put(status.phase_start, phase, t))

    def _finish(self, s, t, converged, reason):
        s = self._next_phase(s, t, "done")
        return self._status(s, converged=converged, reason=reason, step="holding", note="")

    def _abort(self, s, t, reason):
        s = self._next_phase(s, t, "aborted")
        return self._status(s, reason=reason, step="holding", note="", converged=False)
