"""hdlr.faults (what each fault does to a signal) and the scenario's `faults` section."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform

from hdlr import faults
from hdlr.scenario import load_scenario, scenario_text
from hdlr.scenario.faults import FAULT_NAMES, FaultsConfig
from hdlr.systems.messages import EstimateSet, ObjectEstimate


def test_fault_window_counts_from_its_phase():
    starts = {"orientation": 0.0, "position": 30.0}
    assert faults.fault_start_time(starts, "position", 1.5) == 31.5
    assert faults.fault_start_time(starts, "calibration", 1.0) == math.inf  # not begun yet
    assert faults.fault_start_time(starts, "", 4.0) == 4.0
    assert not faults.fault_active(31.4, starts, "position", 1.5, 2.0)
    assert faults.fault_active(31.5, starts, "position", 1.5, 2.0)
    assert faults.fault_active(33.4, starts, "position", 1.5, 2.0)
    assert not faults.fault_active(33.5, starts, "position", 1.5, 2.0)  # half-open window
    assert not faults.fault_active(100.0, {"orientation": 0.0}, "position", 0.0, math.inf)


def test_image_faults():
    rng = np.random.default_rng(0)
    rgba = rng.integers(0, 256, (6, 8, 4), dtype=np.uint8)
    black = faults.black_image(rgba)
    assert black[..., :3].max() == 0 and black[..., 3].min() == 255
    dim = faults.scaled_image(rgba, 0.5)
    np.testing.assert_array_equal(dim[..., :3], np.rint(rgba[..., :3] * 0.5).astype(np.uint8))
    np.testing.assert_array_equal(dim[..., 3], rgba[..., 3])
    assert faults.scaled_image(rgba, 10.0)[..., :3].max() == 255  # clipped, no overflow
    garbage = faults.garbage_image(rgba, np.random.default_rng(1))
    assert garbage.shape == rgba.shape and garbage.dtype == np.uint8
    np.testing.assert_array_equal(garbage, faults.garbage_image(rgba, np.random.default_rng(1)))
    depth = np.full((10, 20, 1), 1.5, np.float32)
    dropped = faults.depth_dropout(depth, (0.25, 0.5, 0.75, 1.0))
    assert (dropped[5:10, 5:15] == 0).all() and dropped.sum() == pytest.approx(1.5 * (200 - 50))
    assert (depth == 1.5).all()  # the input is untouched
    with pytest.raises(ValueError, match="region"):
        faults.region_pixels(depth.shape, (0.5, 0.0, 0.4, 1.0))


def test_estimate_faults():
    X = RigidTransform([0.1, 0.2, 1.0])
    estimates = EstimateSet(1.0, 1.3, "oracle", (
        ObjectEstimate(1, X, 0.9, "", 1.0), ObjectEstimate(2, None, 0.0, "not detected", 1.0)))
    nan = faults.nan_estimates(estimates)
    assert np.isnan(nan.get(1).X_CO.GetAsMatrix4()[:3]).all() and nan.get(1).score == 0.9
    assert nan.get(2).X_CO is None and nan.get(2).reason == "not detected"
    assert nan.stamp == 1.0 and nan.published == 1.3
    history = [(0.0, "a"), (0.3, "b"), (0.6, "c")]
    assert faults.delayed_estimates(history, 2.35, 2.0, "none") == "b"
    assert faults.delayed_estimates(history, 1.9, 2.0, "none") == "none"
    assert faults.delayed_estimates(history, 9.0, 2.0, "none") == "c"


def test_joint_and_geometry_faults():
    q = np.zeros(6)
    np.testing.assert_array_equal(faults.encoder_spike(q, 2, 0.1), [0, 0, 0.1, 0, 0, 0])
    assert (q == 0).all()
    np.testing.assert_array_equal(faults.stuck_valve(np.ones(6) * 0.3, 1, 2.0),
                                  [0.3, 1.0, 0.3, 0.3, 0.3, 0.3])
    half = faults.sweep_half_width(0.6, 1000.0, 1280, 0.3)
    assert half == pytest.approx(0.5 * 1280 * 0.6 / 1000 + 0.15)
    start, middle, end = (faults.occluder_pose_C(p, 0.6, half).translation() for p in (0, 0.5, 1))
    np.testing.assert_allclose(start, [-half, 0, 0.6])
    np.testing.assert_allclose(middle, [0, 0, 0.6])
    np.testing.assert_allclose(end, [half, 0, 0.6])
    # The board is outside the 1280 px wide image at both ends (u = fx x / z + cx).
    assert abs(1000 * (half - 0.15) / 0.6) >= 640 - 1e-9


def test_faults_section_loads_and_round_trips():
    assert load_scenario().faults == FaultsConfig() and FaultsConfig().enabled() == []
    scenario = load_scenario(data="{faults: {camera_blackout: {start_s: 12}}}")
    assert scenario.faults.enabled() == ["camera_blackout"]
    assert scenario.faults.camera_blackout.start_s == 12.0
    assert scenario.faults.camera_blackout.duration_s == 2.0
    assert scenario.faults.camera_blackout.phase == "position"
    assert load_scenario(data=scenario_text(scenario)).faults == scenario.faults
    every = load_scenario(data="{faults: {" + ", ".join(f"{n}: {{}}" for n in FAULT_NAMES) + "}}")
    assert every.faults.enabled() == list(FAULT_NAMES) and len(FAULT_NAMES) == 11
    assert every.faults.odometry_failure.phase == "calibration"
    assert every.faults.slab_bump.offset_m == 0.02
    with pytest.raises(ValueError, match="start_time"):
        load_scenario(data="{faults: {frozen_frame: {start_time: 1}}}")
