"""Faults of the pose estimates, between the PoseEstimator and the ConsistencyChecker."""

from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from hdlr import faults
from hdlr.systems.messages import EstimateSet


class EstimateFaults(LeafSystem):
    """Passes the estimates through, or while ``active`` the faulty ones.

    .. pydrake_system::

        name: EstimateFaults
        input_ports:
        - estimates
        - active
        output_ports:
        - estimates

    "nan": every pose is NaN (hdlr.faults.nan_estimates). "delay": publications are held back
    `extra_latency_s` (hdlr.faults.delayed_estimates); what arrives is recorded once per
    perception period at `offset_s`, the time the estimator's consumers update.
    """

    def __init__(self, mode: str, period_s: float = 0.3, offset_s: float = 0.0,
                 extra_latency_s: float = 0.0):
        super().__init__()
        if mode not in ("nan", "delay"):
            raise ValueError(f"estimate fault mode must be nan or delay, got {mode!r}")
        self._mode, self._extra = mode, float(extra_latency_s)
        self._keep_s = self._extra + 2.0 * period_s
        self.estimates_input = self.DeclareAbstractInputPort("estimates", Value(EstimateSet()))
        self.active_input = self.DeclareVectorInputPort("active", 1)
        self._history = None
        if mode == "delay":
            self._history = self.DeclareAbstractState(Value(()))
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, offset_s, self._record)
        self.estimates_output = self.DeclareAbstractOutputPort(
            "estimates", lambda: Value(EstimateSet()), self._calc_estimates)

    def _record(self, context, state):
        t = context.get_time()
        history = context.get_abstract_state(int(self._history)).get_value()
        kept = tuple(item for item in history if item[0] >= t - self._keep_s)
        state.get_mutable_abstract_state(int(self._history)).set_value(
            kept + ((t, self.estimates_input.Eval(context)),))

    def _calc_estimates(self, context, output):
        estimates = self.estimates_input.Eval(context)
        if self.active_input.Eval(context)[0] <= 0.5:
            output.set_value(estimates)
        elif self._mode == "nan":
            output.set_value(faults.nan_estimates(estimates))
        else:
            history = context.get_abstract_state(int(self._history)).get_value()
            output.set_value(faults.delayed_estimates(
                history, context.get_time(), self._extra, EstimateSet()))
