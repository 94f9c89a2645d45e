"""Runs the calibration path of eq:psm1–psm3 and switches the recording on around it."""

from __future__ import annotations

from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr.calibration.path import CalibrationPathConfig, CalibrationPathExecutor, CalibrationSequencerConfig
from hdlr.systems.messages import CalibrationPathStatus, GoalStatus


class CalibrationPathSequencer(LeafSystem):
    """Starts the calibration path at ``start_time_s`` and runs it, recording around it.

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
    (orientation held) and raises ``recording``; the path then runs as
    `hdlr.calibration.path.CalibrationPathExecutor` says (lead time, streamed quintic segments,
    a rest after each arrival), the executor the loop's TaskSequencer runs too. After the last
    waypoint settles, ``recording`` falls. A rejected goal stops the path ("failed") with the
    reason. Until the start, X_BT_ref holds the pose measured at initialization.
    """

    def __init__(self, path: CalibrationPathConfig, execution: CalibrationSequencerConfig,
                 period: float = 0.01):
        super().__init__()
        self._executor = CalibrationPathExecutor(path, execution)  # validates the path now
        self._start_time = execution.start_time_s
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform()))
        self.goal_status_input = self.DeclareAbstractInputPort(
            "goal_status", Value(GoalStatus()))
        self._status = self.DeclareAbstractState(Value(CalibrationPathStatus()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._status)}
        self.X_BT_ref_output = self.DeclareAbstractOutputPort(
            "X_BT_ref", lambda: Value(RigidTransform()),
            lambda context, out: out.set_value(self._get(context).X_BT_ref), ticket)
        self.recording_output = self.DeclareVectorOutputPort(
            "recording", 1, self._calc_recording, ticket)
        self.status_output = self.DeclareStateOutputPort("status", self._status)

    def _get(self, context) -> CalibrationPathStatus:
        return context.get_abstract_state(int(self._status)).get_value()

    def _initialize(self, context, state):
        X_BT = RigidTransform(self.X_BT_measured_input.Eval(context))
        state.get_mutable_abstract_state(int(self._status)).set_value(
            CalibrationPathStatus(X_BT_ref=X_BT))

    def _update(self, context, state):
        status, t = self._get(context), context.get_time()
        if status.finished or t < self._start_time - 1e-9:
            return
        if status.phase == "waiting":
            new = self._executor.start(status, t, RigidTransform(
                self.X_BT_measured_input.Eval(context)))
        else:
            new = self._executor.step(status, t, self.goal_status_input.Eval(context))
        if new is not status:
            state.get_mutable_abstract_state(int(self._status)).set_value(new)

    def _calc_recording(self, context, output: BasicVector):
        output.SetFromVector([1.0 if self._get(context).recording else 0.0])
