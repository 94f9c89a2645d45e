"""The GMA maths and the GmaFilter's step, without a simulator."""

import math

import numpy as np
import pytest
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from hdlr import gma
from hdlr.systems.messages import EstimateSet, ObjectEstimate


def _R(rpy_deg):
    return RotationMatrix(RollPitchYaw(np.radians(rpy_deg)))


def test_gma_update_is_sign_consistent_and_interpolates():
    X0 = RigidTransform(_R([0, 0, 0]), [0, 0, 0])
    q = _R([0, 0, 20]).ToQuaternion().wxyz()
    X1_minus = RigidTransform(Quaternion(-q), [1.0, 0, 0])  # -q is the same rotation
    X = gma.gma_update(X0, X1_minus, 0.5)
    np.testing.assert_allclose(X.translation(), [0.5, 0, 0])
    assert math.degrees(X.rotation().ToAngleAxis().angle()) == pytest.approx(10.0, abs=1e-9)
    assert gma.gma_update(None, X1_minus, 0.3).IsExactlyEqualTo(X1_minus)
    with pytest.raises(ValueError):
        gma.gma_update(X0, X0, 0.0)


def test_gma_delay_and_measured_lag():
    delay = gma.gma_delay(0.25, 0.3)
    assert delay["mean_lag_s"] == pytest.approx(0.9)
    assert delay["step_50_percent_s"] == pytest.approx(0.6)  # 1 - 0.75^3 > 0.5
    # A ramp filtered by the GMA lags by (1 - w)/w samples.
    times = np.arange(60) * 0.3
    raw = np.minimum(times, 9.0)
    filtered = np.array([X.translation()[0] for X in gma.gma_filter_sequence(
        [RigidTransform([r, 0, 0]) for r in raw], 0.25)])
    assert gma.measured_lag_s(times, raw, filtered) == pytest.approx(0.9, abs=0.31)
    assert math.isnan(gma.measured_lag_s(times[:3], raw[:3], filtered[:3]))


def _set(stamp, x, valid=True):
    X = RigidTransform(RollPitchYaw(0, 0, math.radians(10 * x)), [x, 0, 1])
    e = ObjectEstimate(2, X if valid else None, 0.8, "" if valid else "not detected: dropout", stamp)
    return EstimateSet(stamp, stamp, "oracle+checked", (e,))


def test_filter_step_averages_holds_and_restarts():
    config = gma.GmaConfig(weight=0.5, reset_after_s=1.0)
    state = gma.filter_estimates({}, _set(0.0, 0.0), [2], config)
    assert state[2].samples == 1 and state[2].score == 0.8 and state[2].note == ""
    state = gma.filter_estimates(state, _set(0.3, 1.0), [2], config)
    assert state[2].samples == 2 and state[2].stamp == pytest.approx(0.3)
    assert state[2].X_CO.translation()[0] == pytest.approx(0.5)
    assert math.degrees(state[2].X_CO.rotation().ToAngleAxis().angle()) == pytest.approx(5.0)
    state = gma.filter_estimates(state, _set(0.6, 0.0, valid=False), [2], config)
    held = state[2]
    assert held.valid and held.stamp == pytest.approx(0.3) and "dropout" in held.note
    assert held.X_CO.translation()[0] == pytest.approx(0.5)  # the pose is held, not averaged
    state = gma.filter_estimates(state, _set(2.0, 1.0), [2], config)  # 1.7 s without: restart
    assert state[2].samples == 1 and state[2].X_CO.translation()[0] == pytest.approx(1.0)
    never = gma.filter_estimates({}, _set(0.0, 0.0, valid=False), [2], config)
    assert not never[2].valid and "dropout" in never[2].reason and never[2].samples == 0
    missing = gma.filter_estimates({}, EstimateSet(0.0, 0.0, "oracle", ()), [2], config)
    assert missing[2].X_CO is None and missing[2].reason == "no estimate yet"
