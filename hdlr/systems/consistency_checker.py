"""Consistency checks on the raw pose estimates before they may reach the controller."""

from __future__ import annotations

import dataclasses

from pydrake.common.value import Value
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hdlr import vision_control
from hdlr.systems.pose_estimator import EstimateSet


@dataclasses.dataclass(frozen=True)
class _CheckerState:
    last_stamp: float
    previous: tuple  # ((obj_id, (X_CO, image stamp) of the last accepted estimate), …)
    published: EstimateSet
    rejected: int  # estimates rejected so far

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
    A rejected estimate keeps its pose for the logs and carries "rejected: <check>: <why>".
    """

    def __init__(self, config, X_CO1_nominal: RigidTransform, peg_id: int, slab_id: int,
                 poll_period_s: float = 0.01):
        super().__init__()
        self._config = config
        self._X_CO1_nominal = RigidTransform(X_CO1_nominal)
        self._peg, self._slab = int(peg_id), int(slab_id)
        self.estimates_input = self.DeclareAbstractInputPort("estimates", Value(EstimateSet()))
        self.X_BT_measured_input = self.DeclareAbstractInputPort(
            "X_BT_measured", Value(RigidTransform()))
        self._state = self.DeclareAbstractState(
            Value(_CheckerState(float("nan"), (), EstimateSet(), 0)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period_s, 0.0, self._update)
        ticket = {self.abstract_state_ticket(self._state)}
        self.estimates_output = self.DeclareAbstractOutputPort(
            "estimates", lambda: Value(EstimateSet()),
            lambda context, out: out.set_value(self._get(context).published), ticket)
        self.rejected_count_output = self.DeclareVectorOutputPort(
            "rejected_count", 1,
            lambda context, out: out.SetAtIndex(0, self._get(context).rejected), ticket)

    def _get(self, context) -> _CheckerState:
        return context.get_abstract_state(int(self._state)).get_value()

    def check(self, estimates: EstimateSet, previous: dict, X_BT: RigidTransform
              ) -> tuple[EstimateSet, dict, int]:
        """The checked set, the updated last-accepted poses and how many were rejected."""
        c = self._config
        reasons = {}
        for estimate in estimates.estimates:
            if not estimate.valid:
                continue
            X = estimate.X_CO
            if not vision_control.is_finite_pose(X):
                reasons[estimate.obj_id] = "non-finite pose"
                continue
            if estimate.obj_id == self._slab:
                why = vision_control.check_slab(X, X_BT.rotation(), c)
                label = "slab"
            elif estimate.obj_id == self._peg:
                why = vision_control.check_peg(X, self._X_CO1_nominal, c)
                label = "peg mount"
            else:
                why, label = "", ""
            last = previous.get(estimate.obj_id)
            if not why and last is not None and estimates.stamp - last[1] <= c.jump_max_age_s:
                # Only against a recent look: an outlier that slipped through (or a move made
                # while the object was not seen) must not lock every later estimate out.
                why = vision_control.check_jump(X, last[0], c)
                label = "jump"
            if why:
                reasons[estimate.obj_id] = f"{label}: {why}"
        peg, slab = estimates.get(self._peg), estimates.get(self._slab)
        if (peg.valid and slab.valid and self._peg not in reasons and self._slab not in reasons):
            why = vision_control.check_pair(peg.X_CO, slab.X_CO, c)
            if why:
                reasons[self._slab] = f"pair: {why}"
        out, previous = [], dict(previous)
        for estimate in estimates.estimates:
            if estimate.obj_id in reasons:
                estimate = dataclasses.replace(
                    estimate, reason=f"rejected: {reasons[estimate.obj_id]}")
            elif estimate.valid:
                previous[estimate.obj_id] = (estimate.X_CO, estimates.stamp)
            out.append(estimate)
        checked = EstimateSet(estimates.stamp, estimates.published,
                              f"{estimates.source}+checked", tuple(out))
        return checked, previous, len(reasons)

    def _update(self, context, state):
        current = self._get(context)
        estimates = self.estimates_input.Eval(context)
        if not estimates.stamp == estimates.stamp or estimates.stamp == current.last_stamp:
            return  # nothing new (nan stamp: nothing published yet)
        X_BT = self.X_BT_measured_input.Eval(context)
        if not vision_control.is_finite_pose(X_BT):
            invalid = tuple(dataclasses.replace(e, reason="rejected: non-finite X_BT_measured")
                            if e.valid else e for e in estimates.estimates)
            checked = EstimateSet(estimates.stamp, estimates.published,
                                  f"{estimates.source}+checked", invalid)
            new = _CheckerState(estimates.stamp, current.previous, checked,
                                current.rejected + sum(e.valid for e in estimates.estimates))
        else:
            checked, previous, rejected = self.check(
                estimates, dict(current.previous), X_BT)
            new = _CheckerState(estimates.stamp, tuple(previous.items()), checked,
                                current.rejected + rejected)
        state.get_mutable_abstract_state(int(self._state)).set_value(new)
