"""Continuous pose-based visual servoing: the task sequencer's `servo` mode."""

from __future__ import annotations

from pydrake.common.value import Value
from pydrake.math import RigidTransform

from hdlr.calibration.path import CalibrationPathConfig, CalibrationSequencerConfig
from hdlr.sequencing import SequencerConfig
from hdlr.servo import ServoInputs
from hdlr.servo_task import ServoTask
from hdlr.systems.messages import EstimateSet
from hdlr.systems.task_sequencer import TaskSequencer


class VisualServo(TaskSequencer):
    """Servos the peg onto hole k on the tracker's poses every frame; then holds.

    .. pydrake_system::

        name: VisualServo
        input_ports:
        - estimates
        - X_BT_measured
        - goal_status
        - calibration
        - network_estimates (optional)
        output_ports:
        - X_BT_ref
        - status
        - calibration_recording
        - tracking

    The ports are the TaskSequencer's, so it takes its place in the loop; ``estimates`` are the
    PoseTracker's (`TrackedEstimate`s). Every ``sequencer.servo.period_s`` (the tracker's frame
    period) the newest tracked frame of both objects gives a goal for the TCP from the encoders'
    kinematics at the frame's image time (eq:rotdiff2 in the orientation phase, eq:psm4–psm6 with
    the calibrated R_BC in the position phase, `hdlr.servo`); the goals are low-passed and the
    reference streamed towards them, rate-limited, through the quintic / resolved-rate /
    joint-control chain. A coasting, lost or low-confidence object holds the reference where it
    is (``status.note`` says why) and, after ``look_timeout_s``, aborts. Between the phases the
    calibration path runs as in look-then-move. ``tracking`` (1/0) asks for the tracker: off
    along the calibration path (until its last segment's streamed profile has ended), which needs
    no servo and moves the camera too far for the tracks to be worth keeping, and once the task
    has ended. The optional ``network_estimates`` (the GMA-filtered network estimates) confirm
    the position phase's convergence: the servo converges on the tracker, and finishes only once
    the network puts the peg within ``servo.confirm_lateral_m`` of it (`ServoTask._unconfirmed`).
    The logic is `hdlr.servo_task.ServoTask`.
    """

    def __init__(self, config: SequencerConfig, X_O2Hk: RigidTransform, peg_id: int,
                 slab_id: int, path: CalibrationPathConfig,
                 execution: CalibrationSequencerConfig):
        super().__init__(config, X_O2Hk, peg_id, slab_id, path, execution, logic=ServoTask,
                         period_s=config.servo.period_s)
        self._last_segment_s = float(path.segment_durations[-1])
        self.network_estimates_input = self.DeclareAbstractInputPort("network_estimates", Value(EstimateSet()))
        self.tracking_output = self.DeclareVectorOutputPort(
            "tracking", 1, self._calc_tracking,
            {self.abstract_state_ticket(self._status), self.abstract_state_ticket(self._path), self.time_ticket()})

    def _estimates(self, context):
        network = (self.network_estimates_input.Eval(context)
                   if self.network_estimates_input.HasValue(context) else None)
        return ServoInputs(self.estimates_input.Eval(context), network)

    def _calc_tracking(self, context, output):
        status, path = self._get(context, self._status), self._get(context, self._path)
        on = not status.finished and (status.step != "path" or _arriving(path, context.get_time(),
                                                                          self._last_segment_s))
        output.SetAtIndex(0, 1.0 if on else 0.0)


def _arriving(path, t: float, last_segment_s: float) -> bool:
    """Whether the calibration path is on its last segment and past its streamed profile (the crane
    arriving, slowly: the tracker restarts here, so that it tracks again when the position servo
    starts)."""
    return path.waypoint_index == path.num_waypoints - 1 and t >= path.segment_start_time + last_segment_s
