"""Task-space point-to-point trajectory generator."""

import dataclasses

import numpy as np
from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from hdlr.kinematics import CraneKinematics, GoalRejected, check_goal
from hdlr.systems.messages import GoalStatus
from hdlr.trajectories import MotionLimits, QuinticSegment


@dataclasses.dataclass(frozen=True)
class _TrajectoryState:
    segment: QuinticSegment
    last_goal: np.ndarray | None  # 4x4 of the latest goal seen on the input, valid or not
    status: GoalStatus

    def __deepcopy__(self, memo):
        # Immutable (the goal array is never written after it is stored): share, don't copy.
        return self


class QuinticTrajectory(LeafSystem):
    """Quintic point-to-point motion of the TCP from where it is to a goal pose.

    .. pydrake_system::

        name: QuinticTrajectory
        input_ports:
        - X_BT_ref
        - X_BT_measured
        - q
        output_ports:
        - X_BT_d
        - V_BT_d
        - goal_status

    Starts holding ``X_BT_measured`` (the rigid kinematics of the encoders at initialization).
    Whenever ``X_BT_ref`` changes, the goal is checked (finite, reachable inside the joint
    limits along the straight path, solved from the measured ``q``) and, if accepted, a new
    segment starts from the current desired pose, velocity and acceleration, so nothing jumps.
    A rejected goal is ignored and reported in ``goal_status``; the current motion goes on.
    """

    def __init__(self, kinematics: CraneKinematics, time_step: float, limits: MotionLimits,
                 joint_limit_margin: float = 0.02):
        super().__init__()
        self._kinematics = kinematics
        self._limits = limits
        self._margin = joint_limit_margin
        self.X_BT_ref_input = self.DeclareAbstractInputPort("X_BT_ref", Value(RigidTransform()))
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform())
        )
        self.q_input = self.DeclareVectorInputPort("q", kinematics.num_joints)
        initial = _TrajectoryState(QuinticSegment.hold(0.0, RigidTransform()), None, GoalStatus())
        self._state = self.DeclareAbstractState(Value(initial))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(time_step, 0.0, self._update)
        # Both outputs come from one evaluation of the segment, cached per time and state.
        self._desired = self.DeclareCacheEntry(
            "desired motion",
            ValueProducer(
                allocate=Value((RigidTransform(), np.zeros(6))).Clone,
                calc=self._calc_desired,
            ),
            {self.time_ticket(), self.abstract_state_ticket(self._state)},
        )
        self.X_BT_d_output = self.DeclareAbstractOutputPort(
            "X_BT_d", lambda: Value(RigidTransform()), self._calc_X_BT_d,
            {self._desired.ticket()},
        )
        self.V_BT_d_output = self.DeclareVectorOutputPort(
            "V_BT_d", 6, self._calc_V_BT_d, {self._desired.ticket()},
        )
        self.goal_status_output = self.DeclareAbstractOutputPort(
            "goal_status", lambda: Value(GoalStatus()), self._calc_status,
            {self.abstract_state_ticket(self._state)},
        )

    def _initialize(self, context, state):
        # Any goal already present is treated as new at the first periodic update.
        segment = QuinticSegment.hold(context.get_time(), self.X_BT_measured_input.Eval(context))
        state.get_mutable_abstract_state(int(self._state)).set_value(
            _TrajectoryState(segment, None, GoalStatus())
        )

    def _update(self, context, state):
        current = context.get_abstract_state(int(self._state)).get_value()
        if not self.X_BT_ref_input.HasValue(context):
            return
        goal = self.X_BT_ref_input.Eval(context)
        T_goal = goal.GetAsMatrix4()
        if current.last_goal is not None and _same_goal(T_goal, current.last_goal):
            return
        t = context.get_time()
        X_now, V_now, A_now = current.segment.evaluate(t)
        status = current.status
        try:
            check_goal(
                self._kinematics, X_now, goal, self.q_input.Eval(context),
                limit_margin=self._margin,
            )
        except GoalRejected as rejection:
            status = dataclasses.replace(
                status, rejected=status.rejected + 1, last_rejection=str(rejection)
            )
            new = _TrajectoryState(current.segment, T_goal.copy(), status)
        else:
            segment = QuinticSegment.plan(t, X_now, V_now, A_now, goal, self._limits)
            status = dataclasses.replace(
                status, accepted=status.accepted + 1, goal_time=t, arrival_time=segment.end_time
            )
            new = _TrajectoryState(segment, T_goal.copy(), status)
        state.get_mutable_abstract_state(int(self._state)).set_value(new)

    def _segment(self, context) -> QuinticSegment:
        return context.get_abstract_state(int(self._state)).get_value().segment

    def _calc_desired(self, context, value):
        X_BT_d, V_BT_d, _ = self._segment(context).evaluate(context.get_time())
        value.set_value((X_BT_d, V_BT_d))

    def _calc_X_BT_d(self, context, output):
        output.set_value(self._desired.Eval(context)[0])

    def _calc_V_BT_d(self, context, output: BasicVector):
        output.SetFromVector(self._desired.Eval(context)[1])

    def _calc_status(self, context, output):
        output.set_value(context.get_abstract_state(int(self._state)).get_value().status)


def _same_goal(T_a: np.ndarray, T_b: np.ndarray) -> bool:
    # NaN != NaN, so a NaN goal is compared by its bits: it is rejected once, not every period.
    return T_a.tobytes() == T_b.tobytes()
