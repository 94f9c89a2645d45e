"""Geometric moving average of the accepted pose estimates on SE(3)."""

from __future__ import annotations

from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from hdlr.gma import GmaConfig, check_weight, filter_estimates
from hdlr.systems.messages import EstimateSet, ObjectEstimate


class GmaFilter(LeafSystem):
    """Smooths each object's accepted estimates: z_k = w x_k + (1 - w) z_{k-1} on SE(3).

    .. pydrake_system::

        name: GmaFilter
        input_ports:
        - estimates
        output_ports:
        - estimates

    Positions average linearly, orientations by sign-consistent quaternion slerp
    (`hdlr.gma.filter_estimates`). A missing or rejected estimate leaves the filtered pose as it
    was (its stamp, the time of its last accepted image, shows how old it is) and passes its
    reason on; after `reset_after_s` without an accepted estimate the filter restarts from the
    next one. The filtered pose lags the raw one by about (1 - w)/w perception periods
    (`hdlr.gma.gma_delay`).

    It runs when a checked set is published: a periodic update at the estimator's ``period_s``
    with ``offset_s`` strictly after the checker's update (Drake evaluates simultaneous updates on
    the same pre-update context). A set whose stamp was already filtered is not filtered again.
    """

    def __init__(self, obj_ids, config: GmaConfig, period_s: float, offset_s: float):
        super().__init__()
        check_weight(config.weight)
        self._obj_ids = tuple(int(i) for i in obj_ids)
        self._config = config
        self.estimates_input = self.DeclareAbstractInputPort("estimates", Value(EstimateSet()))
        initial = EstimateSet(estimates=tuple(
            ObjectEstimate(i, None, reason="no estimate yet") for i in self._obj_ids))
        self._filtered = self.DeclareAbstractState(Value(initial))
        self.period_s = period_s  # the update period, for wiring checks
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._update)
        self.estimates_output = self.DeclareStateOutputPort("estimates", self._filtered)

    def _update(self, context, state):
        current = context.get_abstract_state(int(self._filtered)).get_value()
        estimates = self.estimates_input.Eval(context)
        if not estimates.stamp == estimates.stamp or estimates.stamp == current.stamp:
            return  # nothing new (nan stamp: nothing published yet)
        filtered = filter_estimates({e.obj_id: e for e in current.estimates}, estimates,
                                    self._obj_ids, self._config)
        state.get_mutable_abstract_state(int(self._filtered)).set_value(EstimateSet(
            estimates.stamp, estimates.stamp, f"{estimates.source}+gma",
            tuple(filtered[i] for i in self._obj_ids)))
