"""Consistency checks on the raw pose estimates before they may reach the controller."""

from __future__ import annotations

import dataclasses

from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hdlr.consistency import ConsistencyConfig, check_estimates
from hdlr.systems.messages import EstimateSet


@dataclasses.dataclass(frozen=True)
class _LastAccepted:
    poses: tuple = ()  # ((obj_id, (X_CO, image stamp) of the last accepted estimate), …)

    def __deepcopy__(self, memo):
        return self


class ConsistencyChecker(LeafSystem):
    """Accepts or rejects each new estimate by the declarative checks of a ConsistencyConfig.

    .. pydrake_system::

        name: ConsistencyChecker
        input_ports:
        - estimates
        - X_BT_measured
        output_ports:
        - estimates
        - rejected_count

    Slab: upright (its up axis, through the kinematic camera rotation R_BT, near base +z), facing
    the camera, within the distance range. Peg: near its known mount X_CO1_nominal. Both: no jump
    larger than allowed since the last accepted look; the two objects within their distance range.
    A rejected estimate keeps its pose for the logs and carries "rejected: <check>: <why>"
    (`hdlr.consistency.check_estimates`).

    It runs when an estimate set is published, not by polling: a periodic update at the
    estimator's ``period_s`` with ``offset_s`` strictly after its publication offset (Drake
    evaluates simultaneous updates of different systems on the same pre-update context, so an
    update at the publication instant would still see the previous set). A set whose stamp was
    already checked is not checked again.
    """

    def __init__(self, config: ConsistencyConfig, X_CO1_nominal: RigidTransform, peg_id: int,
                 slab_id: int, period_s: float, offset_s: float):
        super().__init__()
        self._config = config
        self._X_CO1_nominal = RigidTransform(X_CO1_nominal)
        self._peg, self._slab = int(peg_id), int(slab_id)
        self.estimates_input = self.DeclareAbstractInputPort("estimates", Value(EstimateSet()))
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform()))
        self._checked = self.DeclareAbstractState(Value(EstimateSet()))
        self._last_accepted = self.DeclareAbstractState(Value(_LastAccepted()))
        self._rejected = self.DeclareDiscreteState(1)
        self.period_s = period_s  # the update period, for wiring checks
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._update)
        self.estimates_output = self.DeclareStateOutputPort("estimates", self._checked)
        self.rejected_count_output = self.DeclareStateOutputPort("rejected_count", self._rejected)

    def _update(self, context, state):
        estimates = self.estimates_input.Eval(context)
        last_stamp = context.get_abstract_state(int(self._checked)).get_value().stamp
        if not estimates.stamp == estimates.stamp or estimates.stamp == last_stamp:
            return  # nothing new (nan stamp: nothing published yet)
        last = context.get_abstract_state(int(self._last_accepted)).get_value()
        checked, previous, rejected = check_estimates(
            estimates, dict(last.poses), self.X_BT_measured_input.Eval(context),
            self._X_CO1_nominal, self._peg, self._slab, self._config)
        state.get_mutable_abstract_state(int(self._checked)).set_value(checked)
        state.get_mutable_abstract_state(int(self._last_accepted)).set_value(
            _LastAccepted(tuple(previous.items())))
        count = state.get_mutable_discrete_state(self._rejected)
        count.SetAtIndex(0, count.GetAtIndex(0) + rejected)
