"""The task in `servo` mode: orientation servoed, the calibration path, position servoed, hold.

`ServoTask` is `LookThenMove` with its looks replaced by continuous pose-based visual servoing on
the tracker's poses (hdlr.servo): where look-then-move waits for the crane to settle and for 15
filtered estimates before each command, the servo streams a reference every tracked frame. The
calibration path runs between the two servo phases exactly as in look-then-move (the same
executor): eq:psm5 needs R_BC before any position goal, and the path needs the crane's
orientation at the end of the orientation phase, since the boom's bending depends on the pose —
interleaving it with the orientation servo would calibrate a camera rotation the position phase
no longer has.
"""

import dataclasses
import math

import numpy as np
from pydrake.math import RigidTransform

from hdlr import alignment, servo
from hdlr.kinematics import rotation_angle
from hdlr.sequencing import LookThenMove, SequencerState, _add

# Frames missing for longer than this restart the convergence hold (s); one dropped frame does not.
_CONVERGENCE_GAP_S = 0.25


class ServoTask(LookThenMove):
    """Servos orientation, runs the calibration path, servos position, holds (see VisualServo)."""

    def _step(self, s, t, estimates, X_BT, goal_status, calibration) -> SequencerState:
        network = None
        if isinstance(estimates, servo.ServoInputs):
            estimates, network = estimates.tracked, estimates.network
        s = self._remember(s, t, X_BT)
        if s.status.step == "servo":
            c = self.config
            if not np.all(np.isfinite(X_BT.GetAsMatrix4())):
                return self._abort(s, t, "non-finite X_BT_measured: holding")
            if t > c.task_timeout_s:
                return self._abort(s, t, f"task timeout: not finished after {c.task_timeout_s:g} s")
            return self._servo(s, t, estimates, X_BT, goal_status, network)
        new = super()._step(s, t, estimates, X_BT, goal_status, calibration)
        if new.status.step in ("settling", "looking") and not new.status.finished \
                and new.status.phase in ("orientation", "position") \
                and math.isfinite(new.goal.arrival_time) and t >= new.goal.arrival_time:
            return self._begin_servo(new, t, goal_status)
        return new

    # ------------------------------------------------------------------ servo

    def _remember(self, s, t, X_BT):
        v = s.servo
        keep = self.config.servo.history_s
        # A copy: X_BT may be the upstream cache's value, which the next evaluation overwrites.
        history = tuple(h for h in v.history if h[0] >= t - keep) + ((t, RigidTransform(X_BT)),)
        return dataclasses.replace(s, servo=dataclasses.replace(v, history=history))

    def _begin_servo(self, s, t, goal_status):
        anchor = s.goal.X_BT_ref
        v = servo.ServoState(history=s.servo.history, last_seen=t, sent=anchor)
        phase = s.status.phase
        goal = dataclasses.replace(s.goal, sent_time=t, accepted_at_send=goal_status.accepted,
                                   rejected_at_send=goal_status.rejected)
        s = dataclasses.replace(s, servo=v, goal=goal)
        # One servo phase counts as one command of the phase.
        return self._status(s, step="servo", note="", commands=_add(s.status.commands, phase, 1),
                            command_times=s.status.command_times + ((phase, t),))

    def _servo(self, s, t, estimates, X_BT, goal_status, network=None):
        c, sc = self.config, self.config.servo
        if goal_status.rejected > s.goal.rejected_at_send:
            return self._abort(s, t, f"goal rejected by the trajectory: {goal_status.last_rejection}")
        v = s.servo
        peg, slab = estimates.get(self.peg), estimates.get(self.slab)
        why = _unusable(peg, "peg", sc.min_confidence) or _unusable(slab, "slab", sc.min_confidence)
        stamp = estimates.stamp
        X_image = servo.pose_at(v.history, stamp) if not why and stamp > v.last_stamp else None
        if not why and stamp > v.last_stamp and X_image is None:
            why = f"no encoder pose at the image time {stamp:.3f} s"
        if why:
            if t - v.last_seen > c.look_timeout_s:
                return self._abort(s, t, f"vision lost for {c.look_timeout_s:g} s: {why}")
            note = f"holding: {why}"
            s = s if note == s.status.note else self._status(s, note=note)
            if t - v.last_seen > _CONVERGENCE_GAP_S:  # more than a dropped frame: count again
                s = dataclasses.replace(s, servo=dataclasses.replace(v, converged_since=math.nan))
            return s
        if s.status.note:
            s = self._status(s, note="")
        if X_image is not None:  # a new tracked frame
            goal = self._frame_goal(s, X_image, peg.X_CO, slab.X_CO, network)
            dt = stamp - v.last_stamp if math.isfinite(v.last_stamp) else sc.period_s
            v = dataclasses.replace(v, goal=servo.filter_goal(v.goal, goal, dt, sc.filter_time_constant_s),
                                    last_stamp=stamp, last_seen=t, frames=v.frames + 1)
        if v.goal is None:
            return dataclasses.replace(s, servo=v)
        s = dataclasses.replace(s, servo=v)
        reason = self._departure(v.goal, s)
        if reason:
            return self._refuse(s, t, reason)
        # Stream: towards the filtered goal, rate-limited, only outside the deadband.
        if servo.moved_beyond(s.goal.X_BT_ref, v.goal, sc.deadband_m, sc.deadband_deg):
            ref = servo.step_towards(s.goal.X_BT_ref, v.goal, sc.max_step_m, sc.max_step_deg)
            s = dataclasses.replace(s, goal=dataclasses.replace(s.goal, X_BT_ref=ref))
        return self._check_convergence(s, t, X_BT, peg.X_CO, slab.X_CO, network)

    def _frame_goal(self, s, X_image, X_CO1, X_CO2, network=None):
        c = self.config
        if s.status.phase == "orientation":
            return servo.orientation_goal(X_image, X_CO1, X_CO2, s.servo.sent.translation())
        offset = c.depth_offset
        if c.servo.approach_standoff > 0 and not self._over_the_hole(s, network):
            offset += c.servo.approach_standoff  # not yet over the hole (nan: first frame): stop short
        return servo.position_goal(X_image, X_CO1, X_CO2, self.X_O2Hk, offset,
                                   s.status.calibration.R_BC, s.servo.sent.rotation())

    def _over_the_hole(self, s, network=None) -> bool:
        """Whether the standoff may go: the tracked lateral error is under
        sequencer.approach_lateral_tolerance and, where the networks' filtered estimates are wired
        in, theirs is too. Measured (test seed 500, case 4): with the tracked error alone the servo
        released the standoff while the track was wrong near the rim, and the peg touched it."""
        tolerance = self.config.approach_lateral_tolerance
        if not float(np.hypot(*s.status.position_error_Hk[:2])) <= tolerance:
            return False
        if network is None or not self.config.servo.standoff_needs_network:
            return True
        peg, slab = network.get(self.peg), network.get(self.slab)
        if not (peg.valid and slab.valid):
            return False
        p_C = alignment.position_error_C(peg.X_CO, slab.X_CO, self.X_O2Hk, 0.0)
        p_H = alignment.error_in_hole_frame(slab.X_CO, self.X_O2Hk, p_C)
        return float(np.hypot(p_H[0], p_H[1])) <= tolerance

    def _departure(self, goal, s) -> str:
        """Why the filtered goal has strayed too far from where the phase started ('' if not)."""
        reason = self._refusal(goal, s.servo.sent)
        return f"servo goal beyond one command's limits from the phase start: {reason}" if reason else ""

    def _check_convergence(self, s, t, X_BT, X_CO1, X_CO2, network=None):
        c, sc, v = self.config, self.config.servo, s.servo
        phase = s.status.phase
        if phase == "orientation":
            angle = math.degrees(rotation_angle(v.goal.rotation(), X_BT.rotation()))
            s = self._status(s, orientation_error_deg=angle)
            ok = angle < c.orientation_tolerance_deg
        else:
            r = servo.remaining_in_hole(v.goal, X_BT, s.status.calibration.R_BC, X_CO2, self.X_O2Hk)
            s = self._status(s, position_error_Hk=tuple(float(x) for x in r))
            ok = float(np.hypot(r[0], r[1])) < c.lateral_tolerance and abs(float(r[2])) < c.depth_tolerance
        if ok:
            since = v.converged_since if math.isfinite(v.converged_since) else t
            s = dataclasses.replace(s, servo=dataclasses.replace(v, converged_since=since))
            if t - since >= sc.converge_hold_s:
                why, disagrees = self._unconfirmed(phase, X_CO1, X_CO2, network, since)
                if not why:
                    return self._converged(s, t, X_BT)
                if disagrees:  # hold again, on frames after this one
                    s = dataclasses.replace(s, servo=dataclasses.replace(s.servo, converged_since=math.nan))
                note = f"converged on the tracker; {why}"
                s = s if note == s.status.note else self._status(s, note=note)
        elif math.isfinite(v.converged_since):
            s = dataclasses.replace(s, servo=dataclasses.replace(v, converged_since=math.nan))
        return self._phase_timeout(s, t, X_BT)

    def _unconfirmed(self, phase, X_CO1, X_CO2, network, since: float) -> tuple[str, bool]:
        """(why the network does not (yet) confirm the tracker's convergence, '' if it does; whether
        it disagrees rather than not having looked yet): its filtered estimates of both objects, of
        images taken since `since`, must put the peg tip within `servo.confirm_lateral_m` of the
        tracker's, laterally (position), or ask for a swing of the peg axis within
        `servo.confirm_orientation_deg` of the tracker's (orientation)."""
        sc = self.config.servo
        limit = sc.confirm_orientation_deg if phase == "orientation" else sc.confirm_lateral_m
        if network is None or not limit > 0:
            return "", False
        peg, slab = network.get(self.peg), network.get(self.slab)
        if not (peg.valid and slab.valid and peg.stamp >= since and slab.stamp >= since):
            return "waiting for the network's estimates to confirm it", False
        if phase == "orientation":
            angle = servo.network_swing_disagreement_deg(X_CO1, X_CO2, peg.X_CO, slab.X_CO)
            if angle > limit:
                return f"network disagrees by {angle:.2f} deg > {limit:g} deg on the peg axis", True
            return "", False
        lateral = servo.network_disagreement(X_CO1, X_CO2, peg.X_CO, slab.X_CO, self.X_O2Hk)
        if lateral > limit:
            return f"network disagrees by {1e3 * lateral:.1f} mm > {1e3 * limit:g} mm laterally", True
        return "", False

    def _converged(self, s, t, X_BT):
        if s.status.phase == "orientation":
            return self._start_calibration(s, t, X_BT)
        return self._finish(s, t, converged=True, reason="")

    def _phase_timeout(self, s, t, X_BT):
        c, sc = self.config, self.config.servo
        phase = s.status.phase
        elapsed = t - dict(s.status.phase_start).get(phase, 0.0)
        if phase == "orientation" and elapsed > sc.orientation_max_s:
            error = s.status.orientation_error_deg
            if not error < c.orientation_accept_deg:
                return self._abort(s, t, f"orientation not converged after {sc.orientation_max_s:g} s of "
                                         f"servoing: {error:.2f} deg > {c.orientation_accept_deg:g} deg")
            return self._start_calibration(s, t, X_BT)
        if phase == "position" and elapsed > sc.position_max_s:
            p = s.status.position_error_Hk
            return self._finish(s, t, converged=False, reason=(
                f"position not converged after {sc.position_max_s:g} s of servoing: lateral "
                f"{1e3 * float(np.hypot(p[0], p[1])):.2f} mm, depth {1e3 * abs(p[2]):.2f} mm"))
        return s


def _unusable(estimate, name: str, min_confidence: float) -> str:
    """Why a tracked estimate cannot drive the servo ('' when it can)."""
    if not estimate.valid:
        return f"{name}: {estimate.reason or 'no pose'}"
    if getattr(estimate, "coasting", False):
        return f"{name}: {estimate.note or 'coasting'}"
    if estimate.score < min_confidence:
        return f"{name}: confidence {estimate.score:.2f} < {min_confidence:g}"
    return ""
