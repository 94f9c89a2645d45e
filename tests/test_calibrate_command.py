import json

import numpy as np
import pytest

from hdlr.cli import main
from hdlr.experiments.calibration import run_calibration
from hdlr.experiments.plots import plot_calibration
from hdlr.scenario import load_scenario

# Small settings: a 320x240 odometry stream at 15 Hz and a 3 cm + 10 cm path at the
# trajectory's speed limits (about 4 s simulated).
SMALL = """
odometry_camera: {width: 320, height: 240, fx: 192.0, fy: 192.0, cx: 159.5, cy: 119.5}
calibration:
  path: {segment_lengths: [%s, %s], segment_durations: [0.5, 0.5]}
  odometry_rate_hz: 15.0
"""


# Ideal sensor noise with the realistic mounting error (up to 2 deg / 15 mm): what the motion-based
# calibration must find. The realistic sensor's noise is the second test's.
MOUNT = "sensing: {preset: ideal, camera_mount: {max_angle_deg: 2.0, max_translation_m: 0.015}}"


@pytest.fixture(scope="module")
def small_run():
    return run_calibration(load_scenario(data=[SMALL % (0.03, 0.1), MOUNT]))


def test_calibrates_in_simulation(small_run, tmp_path):
    summary, run = small_run
    assert summary["calibrated"], summary["failure_reason"]
    # The mount error is found: the calibrated rotation is within issue 11's 0.3 deg of the kinematic
    # camera rotation with the true mount, while the coarse alignment (camera = tcp) is off by it.
    assert summary["camera_mount_error_deg"] > 1.0
    assert summary["methods"]["coarse"]["camera_rotation_error_deg"] == pytest.approx(
        summary["camera_mount_error_deg"], abs=0.1)
    assert summary["camera_rotation_error_deg"] < 0.3
    assert summary["path_phase"] == "done"
    assert summary["vo_failures"] == 0 and summary["vo_frames"] > 40
    assert summary["vo_drift_mm"] < 2.0
    assert summary["vo_path_length_mm"] == pytest.approx(130.0, rel=0.1)
    assert summary["camera_rotation_error_deg"] < 0.5
    # The kinematic truth differs from the true camera by the boom's bending.
    assert summary["bending_rotation_at_start_deg"] > 0.1
    assert summary["camera_rotation_error_vs_true_X_BC_deg"] > 0.1
    assert np.all(np.array(summary["table2_mean_abs_mm"]) < 1.0)
    assert summary["matching_time_ms"] < 200.0
    assert set(summary["methods"]) == {"hybrid_mixture", "coarse", "kabsch", "icp", "hand_eye"}
    assert not summary["methods"]["hand_eye"]["success"]  # pure translations: no AX = XB
    json.dumps(summary)  # serialisable as it is
    plot_calibration(run, "hybrid_mixture", tmp_path / "calibration.png")
    assert (tmp_path / "calibration.png").stat().st_size > 10_000


def test_calibrates_under_realistic_sensing():
    """The realistic sensor (depth noise, quantization, lens, timing) on the default stream and path:
    calibrated to issue 11's 0.3 deg floor by the default odometry, ICP against the path start on
    noise-adaptively filtered depth (measured 0.12 deg on this development case; the dense OpenCV
    odometry it replaced: 1.25 deg, docs/sensing.md)."""
    summary, _ = run_calibration(load_scenario(data="sensing: {preset: realistic}"))
    assert summary["calibrated"], summary["failure_reason"]
    assert summary["vo_failures"] <= 0.05 * summary["vo_frames"]
    assert summary["vo_drift_mm"] < 5.0
    assert summary["camera_rotation_error_deg"] < 0.3


def test_too_short_a_path_publishes_nothing():
    summary, run = run_calibration(load_scenario(data=SMALL % (0.003, 0.004)))
    assert not summary["calibrated"]
    assert run.outcome.result is None
    assert "degenerate calibration path" in summary["failure_reason"]
    assert "motion" in summary["failure_reason"]


def test_cli_refuses_an_unknown_method(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["calibrate", "--out", str(tmp_path), "--method", "magic"])
    assert "invalid choice" in capsys.readouterr().err


def test_plugs_into_the_pipeline():
    from hdlr.diagrams.calibration_diagram import add_pipeline_calibrator
    from hdlr.diagrams.pipeline import make_pipeline

    diagram, pipeline = make_pipeline(load_scenario(), add_calibrator=add_pipeline_calibrator)
    assert pipeline.calibrator.get_name() == "motion_calibrator"
    assert diagram.HasSubsystemNamed("visual_odometry")


def test_failed_odometry_publishes_nothing():

    # Nothing beyond 0.15 m counts as depth: every odometry frame fails.
    scenario = load_scenario(data=[SMALL % (0.03, 0.1), "calibration: {odometry: {max_depth: 0.15}}"])
    summary, run = run_calibration(scenario)
    assert not summary["calibrated"] and run.outcome.result is None
    assert summary["vo_failures"] == summary["vo_frames"] > 0
    assert "visual odometry failed" in summary["failure_reason"]
    assert "valid depth pixels" in summary["failure_reason"]
