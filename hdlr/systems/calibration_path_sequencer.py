"""Runs the calibration path of eq:psm1–psm3 and switches the recording on around it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr.calibration.path import (
    CalibrationPathConfig, CalibrationSequencerConfig, calibration_path_waypoints,
    quintic_time_scaling)
from hdlr.systems.quintic_trajectory import GoalStatus


@dataclasses.dataclass(frozen=True)
class CalibrationPathStatus:
    """Where the path is: phase "waiting", "recording" (at rest before the first move),
    "moving", "done" or "failed" (a waypoint was rejected; the reason says why)."""

    phase: str = "waiting"
    waypoint_index: int = 0  # index of the waypoint being approached (1 … n)
    num_waypoints: int = 0  # n + 1 including the start
    segment_start_time: float = math.nan
    accepted_before: int = 0  # goal_status.accepted when the current waypoint was sent
    rejected_before: int = 0  # goal_status.rejected when the current segment started
    waypoint_sent: bool = False  # whether the segment's end waypoint itself has been sent
    last_reference_time: float = math.nan  # when the latest streamed goal was sent
    end_time: float = math.nan  # when the path finished (done or failed)
    failure_reason: str = ""
    waypoints: tuple = ()  # X_BT of eq:psm1–psm3, the start first; empty before the start

    @property
    def finished(self) -> bool:
        return self.phase in ("done", "failed")


@dataclasses.dataclass(frozen=True)
class _State:
    status: CalibrationPathStatus
    waypoints: tuple  # of RigidTransform, empty before the start
    X_BT_ref: RigidTransform

    def __deepcopy__(self, memo):
        return self  # immutable


def _along(X_start: RigidTransform, X_end: RigidTransform, tau: float) -> RigidTransform:
    """The pose at normalised time tau of the quintic point-to-point motion between two poses
    of the same orientation (the path holds it)."""
    s = float(quintic_time_scaling(np.array([tau]))[0])
    p = (1.0 - s) * X_start.translation() + s * X_end.translation()
    return RigidTransform(X_start.rotation(), p)


class CalibrationPathSequencer(LeafSystem):
    """Sends the waypoints of the calibration path one at a time and records around them.

    .. pydrake_system::

        name: CalibrationPathSequencer
        input_ports:
        - X_BT_measured
        - goal_status
        output_ports:
        - X_BT_ref
        - recording
        - status

    At ``start_time_s`` it takes the waypoints of eq:psm1–psm3 from the current X_BT_measured
    (orientation held) and raises ``recording``; ``lead_time_s`` later the first segment starts.
    A segment streams goals to the trajectory's X_BT_ref every ``reference_period_s`` along its
    quintic profile over its ``segment_durations``, then sends its end waypoint; the next
    segment starts once ``goal_status`` reports that waypoint accepted and arrived and
    ``settle_time_s`` has passed. After the last one settles, ``recording`` falls. A rejected
    goal stops the path ("failed") with the reason. Until the start, X_BT_ref holds the pose
    measured at initialization.
    """

    def __init__(self, path: CalibrationPathConfig = CalibrationPathConfig(),
                 config: CalibrationSequencerConfig = CalibrationSequencerConfig(),
                 period: float = 0.01):
        super().__init__()
        calibration_path_waypoints(RigidTransform(), path)  # validates the path now
        self._path = path
        self._config = config
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform()))
        self.goal_status_input = self.DeclareAbstractInputPort(
            "goal_status", Value(GoalStatus()))
        self._state = self.DeclareAbstractState(
            Value(_State(CalibrationPathStatus(), (), RigidTransform())))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._state)}
        self.X_BT_ref_output = self.DeclareAbstractOutputPort(
            "X_BT_ref", lambda: Value(RigidTransform()), self._calc_X_BT_ref, ticket)
        self.recording_output = self.DeclareVectorOutputPort(
            "recording", 1, self._calc_recording, ticket)
        self.status_output = self.DeclareAbstractOutputPort(
            "status", lambda: Value(CalibrationPathStatus()), self._calc_status, ticket)

    def _set(self, state, value: _State):
        state.get_mutable_abstract_state(int(self._state)).set_value(value)

    def _initialize(self, context, state):
        X_BT = RigidTransform(self.X_BT_measured_input.Eval(context))
        self._set(state, _State(CalibrationPathStatus(), (), X_BT))

    def _update(self, context, state):
        current = context.get_abstract_state(int(self._state)).get_value()
        status, t, config = current.status, context.get_time(), self._config
        if status.finished or t < config.start_time_s - 1e-9:
            return
        if status.phase == "waiting":
            waypoints = tuple(calibration_path_waypoints(
                RigidTransform(self.X_BT_measured_input.Eval(context)), self._path))
            status = CalibrationPathStatus(phase="recording", num_waypoints=len(waypoints),
                                           segment_start_time=t, waypoints=waypoints)
            # Hold the pose the path starts from (not the one measured at initialization).
            self._set(state, _State(status, waypoints, waypoints[0]))
            return
        goal = self.goal_status_input.Eval(context)
        if status.phase == "recording":
            if t >= status.segment_start_time + config.lead_time_s - 1e-9:
                self._send(state, current, 1, t, goal)
            return
        # Moving towards waypoint i.
        if goal.rejected > status.rejected_before:
            self._set(state, dataclasses.replace(
                current, status=dataclasses.replace(
                    status, phase="failed", end_time=t,
                    failure_reason=f"waypoint {status.waypoint_index} rejected: "
                                   f"{goal.last_rejection}")))
            return
        i = status.waypoint_index
        duration = self._path.segment_durations[i - 1]
        if not status.waypoint_sent:
            tau = (t - status.segment_start_time) / duration
            if tau >= 1.0 - 1e-9:
                self._set(state, _State(dataclasses.replace(
                    status, waypoint_sent=True, accepted_before=goal.accepted,
                    last_reference_time=t), current.waypoints, current.waypoints[i]))
            elif t >= status.last_reference_time + config.reference_period_s - 1e-9:
                self._set(state, _State(
                    dataclasses.replace(status, last_reference_time=t), current.waypoints,
                    _along(current.waypoints[i - 1], current.waypoints[i], tau)))
            return
        if goal.accepted <= status.accepted_before:
            return  # the trajectory has not taken the goal yet
        ready = max(goal.arrival_time + config.settle_time_s,
                    status.segment_start_time + duration)
        if t < ready - 1e-9:
            return
        if i + 1 < status.num_waypoints:
            self._send(state, current, i + 1, t, goal)
        else:
            self._set(state, dataclasses.replace(
                current, status=dataclasses.replace(status, phase="done", end_time=t)))

    def _send(self, state, current: _State, index: int, t: float, goal: GoalStatus):
        """Starts segment `index`: its end waypoint at once, or the first streamed goal."""
        streamed = self._config.reference_period_s > 0.0
        status = dataclasses.replace(
            current.status, phase="moving", waypoint_index=index, segment_start_time=t,
            accepted_before=goal.accepted, rejected_before=goal.rejected,
            waypoint_sent=not streamed, last_reference_time=t)
        X_BT_ref = (_along(current.waypoints[index - 1], current.waypoints[index], 0.0)
                    if streamed else current.waypoints[index])
        self._set(state, _State(status, current.waypoints, X_BT_ref))

    def _calc_X_BT_ref(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().X_BT_ref)

    def _calc_recording(self, context, output: BasicVector):
        phase = context.get_abstract_state(int(self._state)).get_value().status.phase
        output.SetFromVector([1.0 if phase in ("recording", "moving") else 0.0])

    def _calc_status(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().status)
