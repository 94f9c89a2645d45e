"""The reference generator: look, then move — orientation, calibration, position, hold."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr import vision_control as vc
from hdlr.calibration.path import CalibrationPathConfig, calibration_path_waypoints
from hdlr.systems.pose_estimator import EstimateSet
from hdlr.systems.quintic_trajectory import GoalStatus

PHASES = ("orientation", "calibration", "position", "done", "aborted")


@dataclasses.dataclass(frozen=True)
class SequencerStatus:
    """What the sequencer is doing and why (the `status` output)."""

    phase: str = "orientation"  # one of PHASES
    step: str = "settling"  # awaiting_goal, moving, settling, looking, calibrating
    reason: str = ""  # why the task aborted or ended unconverged; '' otherwise
    note: str = ""  # why it is holding right now (e.g. waiting for vision), '' if not
    commands: tuple = ()  # ((phase, number of vision/path commands), …)
    phase_start: tuple = ()  # ((phase, time s), …)
    phase_end: tuple = ()
    command_times: tuple = ()  # ((phase, t), …) every goal sent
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

    def __deepcopy__(self, memo):
        return self


@dataclasses.dataclass(frozen=True)
class _State:
    status: SequencerStatus
    goal: RigidTransform
    sent_time: float  # when `goal` was sent
    accepted_at_send: int
    rejected_at_send: int
    arrival_time: float
    look_start: float
    samples_at_look: tuple  # ((obj_id, filter samples when the look started), …)
    waypoints: tuple  # calibration path still to go
    recording: bool
    wait_start: float  # when waiting for the calibration result started

    def __deepcopy__(self, memo):
        return self


def _add(pairs: tuple, key, value) -> tuple:
    d = dict(pairs)
    d[key] = d.get(key, 0) + value
    return tuple(d.items())


def _put(pairs: tuple, key, value) -> tuple:
    d = dict(pairs)
    d[key] = value
    return tuple(d.items())


class TaskSequencer(LeafSystem):
    """Looks, then moves, until the peg sits in front of hole k; then holds.

    .. pydrake_system::

        name: TaskSequencer
        input_ports:
        - estimates
        - X_BT_measured
        - goal_status
        - calibration
        output_ports:
        - X_BT_ref
        - status
        - calibration_recording

    Orientation (eq:rotdiff, eq:rotdiff2, the peg's twist left out) is commanded look after look
    until the peg axis is within tolerance of the hole normal or the command limit is reached; then
    the calibration path (eq:psm1–psm3) is driven with ``calibration_recording`` high and the
    calibrator's result awaited on ``calibration``; then position (eq:psm4–psm6, depth offset z_o)
    look after look until converged; then hold. A look uses filtered estimates of both objects
    with at least `samples_per_look` accepted images since the crane settled. Vision lost or
    rejected: the crane holds at its last goal and ``status.note`` says why; after the look
    timeout, a failed calibration, a rejected goal or a non-finite input the task aborts with the
    reason in ``status.reason``. Every goal is finite and within the per-command limits.
    """

    def __init__(self, config, X_O2Hk: RigidTransform, peg_id: int, slab_id: int,
                 path_config: CalibrationPathConfig = CalibrationPathConfig()):
        super().__init__()
        self._config = config
        self._X_O2Hk = RigidTransform(X_O2Hk)
        self._peg, self._slab = int(peg_id), int(slab_id)
        self._path = path_config
        self.estimates_input = self.DeclareAbstractInputPort("estimates", Value(EstimateSet()))
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform()))
        self.goal_status_input = self.DeclareAbstractInputPort(
            "goal_status", Value(GoalStatus()))
        self.calibration_input = self.DeclareAbstractInputPort("calibration", Value(object()))
        initial = _State(SequencerStatus(), RigidTransform(), 0.0, 0, 0, 0.0, 0.0, (), (),
                         False, 0.0)
        self._state = self.DeclareAbstractState(Value(initial))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(config.period_s, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._state)}
        self.X_BT_ref_output = self.DeclareAbstractOutputPort(
            "X_BT_ref", lambda: Value(RigidTransform()),
            lambda context, out: out.set_value(self._get(context).goal), ticket)
        self.status_output = self.DeclareAbstractOutputPort(
            "status", lambda: Value(SequencerStatus()),
            lambda context, out: out.set_value(self._get(context).status), ticket)
        self.calibration_recording_output = self.DeclareVectorOutputPort(
            "calibration_recording", 1, self._calc_recording, ticket)

    def _get(self, context) -> _State:
        return context.get_abstract_state(int(self._state)).get_value()

    def _calc_recording(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self._get(context).recording else 0.0)

    # ------------------------------------------------------------------ events

    def _initialize(self, context, state):
        X_BT = self.X_BT_measured_input.Eval(context)
        t = context.get_time()
        status = SequencerStatus(phase_start=(("orientation", t),))
        # The trajectory takes the initial hold as its first goal: wait for it like for any other.
        new = _State(status, RigidTransform(X_BT), t, 0, 0, float("nan"), float("nan"), (), (),
                     False, 0.0)
        new = dataclasses.replace(new, status=dataclasses.replace(status, step="awaiting_goal"))
        if not vc.is_finite_pose(X_BT):
            new = self._abort(new, t, "non-finite X_BT_measured at start")
        state.get_mutable_abstract_state(int(self._state)).set_value(new)

    def _update(self, context, state):
        s = self._get(context)
        if s.status.finished:
            return
        new = self.step(s, context.get_time(), self.estimates_input.Eval(context),
                        self.X_BT_measured_input.Eval(context),
                        self.goal_status_input.Eval(context),
                        self.calibration_input.Eval(context) if self.calibration_input.HasValue(
                            context) else None)
        if new is not s:
            state.get_mutable_abstract_state(int(self._state)).set_value(new)

    # ------------------------------------------------------------------ logic

    def step(self, s: _State, t: float, estimates: EstimateSet, X_BT: RigidTransform,
             goal_status: GoalStatus, calibration) -> _State:
        """One sequencer period: the new state (`s` itself when nothing changes)."""
        c = self._config
        if not vc.is_finite_pose(X_BT):
            return self._abort(s, t, "non-finite X_BT_measured: holding")
        if t > c.task_timeout_s:
            return self._abort(s, t, f"task timeout: not finished after {c.task_timeout_s:g} s")
        step = s.status.step
        if step == "awaiting_goal":
            if goal_status.rejected > s.rejected_at_send:
                return self._abort(s, t, f"goal rejected by the trajectory: "
                                         f"{goal_status.last_rejection}")
            if goal_status.accepted > s.accepted_at_send and goal_status.goal_time >= \
                    s.sent_time - 1e-9:
                return self._set(s, step="moving", arrival_time=goal_status.arrival_time)
            return s
        if step == "moving":
            if t < s.arrival_time:
                return s
            if s.waypoints:  # the calibration path goes on at once
                return self._send(s, t, s.waypoints[0], goal_status, waypoints=s.waypoints[1:])
            if s.status.phase == "calibration":
                settle = s.arrival_time + c.settle_time_s
                if t < settle:
                    return s
                return self._set(s, step="calibrating", recording=False, wait_start=t)
            return self._set(s, step="settling")
        if step == "settling":
            if math.isfinite(s.arrival_time) and t < s.arrival_time + c.settle_time_s:
                return s
            samples = tuple((i, estimates.get(i).samples) for i in (self._peg, self._slab))
            return self._set(s, step="looking", look_start=t, samples_at_look=samples, note="")
        if step == "calibrating":
            return self._await_calibration(s, t, calibration, X_BT)
        if step == "looking":
            return self._look(s, t, estimates, X_BT, goal_status)
        return s

    def _look(self, s, t, estimates, X_BT, goal_status):
        c = self._config
        ready, missing, lost = [], [], []
        before = dict(s.samples_at_look)
        for obj_id, name in ((self._peg, "peg"), (self._slab, "slab")):
            e = estimates.get(obj_id)
            start = before.get(obj_id, 0)
            if e.samples < start:  # the filter restarted since: count from its restart
                start = 0
            fresh = e.valid and e.stamp >= s.look_start - 1e-9 and \
                e.samples - start >= c.samples_per_look
            if fresh:
                ready.append(e)
            else:
                why = e.note or e.reason or "collecting estimates"
                missing.append(f"{name}: {why}")
                # Seen last: the newest accepted image of this look (none yet: the look's start).
                seen = max(s.look_start, e.stamp) if e.valid and e.stamp == e.stamp else s.look_start
                if t - seen > c.look_timeout_s:
                    lost.append(f"{name}: {why}")
        if missing:
            if lost:
                return self._abort(s, t, f"vision lost for {c.look_timeout_s:g} s: "
                                         + "; ".join(lost))
            if t - s.look_start > c.look_max_s:
                return self._abort(s, t, f"look incomplete after {c.look_max_s:g} s (fewer than "
                                         f"{c.samples_per_look} accepted samples): "
                                         + "; ".join(missing))
            note = "holding: waiting for vision: " + "; ".join(missing)
            return s if note == s.status.note else self._set(s, note=note)
        peg, slab = ready
        if s.status.phase == "orientation":
            return self._orient(s, t, peg.X_CO, slab.X_CO, X_BT, goal_status)
        return self._position(s, t, peg.X_CO, slab.X_CO, X_BT, goal_status)

    def _orient(self, s, t, X_CO1, X_CO2, X_BT, goal_status):
        c = self._config
        error = vc.axis_angle_deg(X_CO1.rotation(), X_CO2.rotation())
        s = self._set(s, orientation_error_deg=error)
        n = s.status.count("orientation")
        if error < c.orientation_tolerance_deg or n >= c.max_orientation_commands:
            if error >= c.orientation_accept_deg:
                return self._abort(s, t, f"orientation not converged after {n} commands: "
                                         f"{error:.2f} deg > {c.orientation_accept_deg:g} deg")
            return self._start_calibration(s, t, X_BT, goal_status)
        R_delta = vc.symmetric_rotation_difference(X_CO1.rotation(), X_CO2.rotation())  # eq:rotdiff
        goal = vc.orientation_reference(X_BT, R_delta)  # eq:rotdiff2
        return self._send(s, t, goal, goal_status)

    def _start_calibration(self, s, t, X_BT, goal_status):
        s = self._next_phase(s, t, "calibration")
        start = RigidTransform(s.goal.rotation(), X_BT.translation())
        try:
            waypoints = calibration_path_waypoints(start, self._path)[1:]
        except ValueError as error:
            return self._abort(s, t, f"calibration path: {error}")
        s = self._set(s, recording=True)
        s = self._send(s, t, waypoints[0], goal_status, waypoints=tuple(waypoints[1:]))
        return s

    def _await_calibration(self, s, t, calibration, X_BT):
        c = self._config
        if calibration is None or not hasattr(calibration, "success"):
            if t - s.wait_start > c.calibration_timeout_s:
                return self._abort(s, t, f"calibration: no result {c.calibration_timeout_s:g} s "
                                         "after the path")
            note = "holding: waiting for the calibration result"
            return s if s.status.note == note else self._set(s, note=note)
        if not calibration.success:
            return self._abort(s, t, f"calibration failed: {calibration.failure_reason}")
        R = calibration.R_BC.matrix()
        if not np.all(np.isfinite(R)) or abs(np.linalg.det(R) - 1.0) > 1e-6:
            return self._abort(s, t, "calibration failed: non-finite or improper R_BC")
        s = self._next_phase(s, t, "position")
        s = self._set(s, calibration=calibration, note="")
        samples = dict(s.samples_at_look)
        return self._set(s, step="looking", look_start=t, samples_at_look=tuple(samples.items()))

    def _position(self, s, t, X_CO1, X_CO2, X_BT, goal_status):
        c = self._config
        p_C = vc.position_error_C(X_CO1, X_CO2, self._X_O2Hk, c.depth_offset)  # eq:psm4
        R_CHk = (X_CO2 @ self._X_O2Hk).rotation().matrix()
        p_Hk = R_CHk.T @ p_C
        lateral, depth = float(np.hypot(p_Hk[0], p_Hk[1])), float(abs(p_Hk[2]))
        s = self._set(s, position_error_Hk=tuple(float(v) for v in p_Hk))
        n = s.status.count("position")
        if lateral < c.lateral_tolerance and depth < c.depth_tolerance:
            return self._finish(s, t, converged=True, reason="")
        if n >= c.max_position_commands:
            return self._finish(s, t, converged=False, reason=(
                f"position not converged after {n} commands: lateral {1e3 * lateral:.2f} mm, "
                f"depth {1e3 * depth:.2f} mm"))
        p_B = vc.calibrated_error(s.status.calibration.R_BC, p_C)  # eq:psm5
        goal = vc.position_reference(s.goal.rotation(), X_BT.translation(), p_B)  # eq:psm6
        return self._send(s, t, goal, goal_status)

    # ------------------------------------------------------------------ helpers

    def _send(self, s, t, goal, goal_status, waypoints=()):
        c = self._config
        X_BT_from = s.goal
        reason = ""
        if not vc.is_finite_pose(goal):
            reason = "non-finite goal"
        else:
            move = float(np.linalg.norm(goal.translation() - X_BT_from.translation()))
            turn = vc.rotation_angle_deg(goal.rotation(), X_BT_from.rotation())
            if move > c.max_command_translation:
                reason = f"goal {move:.2f} m away > {c.max_command_translation:g} m"
            elif turn > c.max_command_rotation_deg:
                reason = f"goal turns {turn:.1f} deg > {c.max_command_rotation_deg:g} deg"
        if reason:
            status = dataclasses.replace(s.status, unsafe_refused=s.status.unsafe_refused + 1)
            return self._abort(dataclasses.replace(s, status=status), t,
                               f"unsafe command refused: {reason}")
        phase = s.status.phase
        status = dataclasses.replace(
            s.status, step="awaiting_goal", note="",
            commands=_add(s.status.commands, phase, 1),
            command_times=s.status.command_times + ((phase, t),))
        return dataclasses.replace(
            s, status=status, goal=goal, sent_time=t, accepted_at_send=goal_status.accepted,
            rejected_at_send=goal_status.rejected, waypoints=tuple(waypoints))

    def _set(self, s, **changes):
        state_fields = {f.name for f in dataclasses.fields(_State)}
        mine = {k: v for k, v in changes.items() if k in state_fields}
        status = {k: v for k, v in changes.items() if k not in state_fields}
        if status:
            mine["status"] = dataclasses.replace(s.status, **status)
        return dataclasses.replace(s, **mine)

    def _next_phase(self, s, t, phase):
        status = s.status
        status = dataclasses.replace(
            status, phase=phase, phase_end=_put(status.phase_end, status.phase, t),
            phase_start=_put(status.phase_start, phase, t))
        return dataclasses.replace(s, status=status)

    def _finish(self, s, t, converged, reason):
        s = self._next_phase(s, t, "done")
        return self._set(s, converged=converged, reason=reason, step="holding", note="",
                         recording=False)

    def _abort(self, s, t, reason):
        s = self._next_phase(s, t, "aborted")
        return self._set(s, reason=reason, step="holding", note="", converged=False,
                         recording=False, waypoints=())
