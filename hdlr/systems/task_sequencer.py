"""The reference generator: look, then move — orientation, calibration, position, hold."""

from __future__ import annotations

from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from hdlr.calibration.path import CalibrationPathConfig, CalibrationPathExecutor, CalibrationSequencerConfig
from hdlr.sequencing import GoalCommand, Look, LookThenMove, SequencerConfig, SequencerState
from hdlr.systems.messages import CalibrationPathStatus, EstimateSet, GoalStatus, SequencerStatus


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
    the calibration path (eq:psm1–psm3) runs from the measured pose exactly as in `hdlr calibrate`
    (`CalibrationPathExecutor` with the scenario's ``calibration.execution``: a lead time at rest,
    streamed quintic references, a rest after each arrival) with ``calibration_recording`` high,
    and the calibrator's result is awaited on ``calibration``; then, the crane settled, position
    (eq:psm4–psm6, depth offset z_o) look after look until converged; then hold. A look uses
    filtered estimates of both objects with at least `samples_per_look` accepted images since
    the crane settled. Vision lost or rejected: the crane holds at its last goal and
    ``status.note`` says why; after the look timeout, a failed calibration, a rejected goal or a
    non-finite input the task aborts with the reason in ``status.reason``. Every goal is finite
    and within the per-command limits.

    The logic is `hdlr.sequencing.LookThenMove`; its four parts (status, goal, look, path) are
    separate abstract states, each updated only when it changes. The path runs at this system's
    period, so its rests end on a ``period_s`` tick (in `hdlr calibrate`, on a 10 ms one).
    `logic` (a LookThenMove class) and `period_s` let `VisualServo` run the servo mode in the same
    system; its fifth part (servo) is unused here.
    """

    def __init__(self, config: SequencerConfig, X_O2Hk: RigidTransform, peg_id: int,
                 slab_id: int, path: CalibrationPathConfig,
                 execution: CalibrationSequencerConfig, logic=LookThenMove, period_s: float | None = None):
        super().__init__()
        self._logic = logic(config, X_O2Hk, peg_id, slab_id, CalibrationPathExecutor(path, execution))
        period_s = config.period_s if period_s is None else period_s
        self.estimates_input = self.DeclareAbstractInputPort("estimates", Value(EstimateSet()))
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform()))
        self.goal_status_input = self.DeclareAbstractInputPort(
            "goal_status", Value(GoalStatus()))
        self.calibration_input = self.DeclareAbstractInputPort("calibration", Value(object()))
        initial = self._default_state()
        self._status = self.DeclareAbstractState(Value(initial.status))
        self._goal = self.DeclareAbstractState(Value(initial.goal))
        self._look = self.DeclareAbstractState(Value(initial.look))
        self._path = self.DeclareAbstractState(Value(initial.path))
        self._servo = self.DeclareAbstractState(Value(initial.servo))
        self._index = {"status": self._status, "goal": self._goal, "look": self._look,
                       "path": self._path, "servo": self._servo}
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.X_BT_ref_output = self.DeclareAbstractOutputPort(
            "X_BT_ref", lambda: Value(RigidTransform()),
            lambda context, out: out.set_value(self._get(context, self._goal).X_BT_ref),
            {self.abstract_state_ticket(self._goal)})
        self.status_output = self.DeclareStateOutputPort("status", self._status)
        self.calibration_recording_output = self.DeclareVectorOutputPort(
            "calibration_recording", 1, self._calc_recording,
            {self.abstract_state_ticket(self._status), self.abstract_state_ticket(self._path)})

    @staticmethod
    def _default_state() -> SequencerState:
        return SequencerState(SequencerStatus(), GoalCommand(RigidTransform()), Look(),
                              CalibrationPathStatus())

    def _get(self, context, index):
        return context.get_abstract_state(int(index)).get_value()

    def _state(self, context) -> SequencerState:
        return SequencerState(*(self._get(context, index) for index in
                                (self._status, self._goal, self._look, self._path, self._servo)))

    def _write(self, state, changes: dict):
        for name, value in changes.items():
            state.get_mutable_abstract_state(int(self._index[name])).set_value(value)

    def _calc_recording(self, context, output: BasicVector):
        on = self._get(context, self._path).recording and \
            not self._get(context, self._status).finished
        output.SetAtIndex(0, 1.0 if on else 0.0)

    def _initialize(self, context, state):
        default = self._default_state()
        changes = self._logic.initialize(default, context.get_time(),
                                         self.X_BT_measured_input.Eval(context))
        self._write(state, dict(vars(default), **changes))  # every part, fresh

    def _estimates(self, context):
        """What the logic's step gets as its estimates (VisualServo adds the network's)."""
        return self.estimates_input.Eval(context)

    def _update(self, context, state):
        current = self._state(context)
        if current.status.finished:
            return
        calibration = (self.calibration_input.Eval(context)
                       if self.calibration_input.HasValue(context) else None)
        changes = self._logic.step(
            current, context.get_time(), self._estimates(context),
            self.X_BT_measured_input.Eval(context), self.goal_status_input.Eval(context),
            calibration)
        self._write(state, changes)
