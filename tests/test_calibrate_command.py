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


@pytest.fixture(scope="module")
def small_run():
    return run_calibration(load_scenario(data=SMALL % (0.03, 0.1)))


def test_calibrates_in_simulation(small_run, tmp_path):
    summary, run = small_run
    assert summary["calibrated"], summary["failure_reason"]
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
