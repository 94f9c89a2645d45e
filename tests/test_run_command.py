"""One short end-to-end case with the oracle estimator and the real visual odometry (the
campaign's cases and table: test_campaign.py).

Faults (lost vision, rejected estimates and goals, failed calibration, NaN) are injected into the
systems alone in test_task_sequencer.py, test_consistency_checker.py and
test_pose_estimator_system.py, where they take milliseconds rather than a simulated case."""

import json

import pytest

from hdlr.experiments.positioning import run_case
from hdlr.scenario import load_scenario

SMALL = """
perception:
  estimator: oracle
sequencer:
  samples_per_look: 6
  settle_time_s: 0.6
  lateral_tolerance: 0.002
  depth_tolerance: 0.008
  final_hold_s: 1.0
"""


@pytest.fixture(scope="module")
def case():
    summary, logs, _ = run_case(load_scenario(data=SMALL), montage=False)
    return summary, logs


def test_end_to_end_oracle_case_succeeds(case):
    summary, logs = case
    assert summary["estimator"] == "oracle" and "ORACLE" in summary["estimator_note"]
    assert summary["success"], summary["reason"]
    assert summary["phase"] == "done" and summary["unsafe_commands"] == 0
    assert set(summary["phases"]) == {"orientation", "calibration", "position"}
    assert summary["phases"]["calibration"]["commands"] == 2
    assert summary["table2_calibration"]["success"]
    # The real VisualOdometry + MotionCalibrator (the default), not the oracle odometry.
    assert summary["odometry"] == "visual"
    assert summary["table2_calibration"]["method"] == "hybrid_mixture"
    assert max(summary["table2_calibration"]["residual_mean_abs_mm"]) < 1.0
    assert summary["true_lateral_error_final_mm"] < summary["hole_radial_clearance_mm"]
    assert max(summary["table1_orientation_error_deg"][:2]) < 1.5
    assert summary["true_orientation_error_deg"] < 1.0
    json.dumps(summary)  # serialisable as summary.json


def test_plots_and_report(case, tmp_path):
    from hdlr.experiments.plots import plot_case
    from hdlr.experiments.report import write_report

    summary, logs = case
    files = plot_case(logs, summary, tmp_path)
    write_report(summary, files, tmp_path)
    assert {"exp_roterror.png", "exp_poserror.png", "gma.png"} <= set(files)
    assert "oracle" in (tmp_path / "report.md").read_text()


def test_oracle_odometry_is_labelled_and_unknown_odometry_refused():
    from hdlr.diagrams.pipeline import make_pipeline

    scenario = load_scenario(data=[SMALL, "perception: {odometry: oracle}"])
    diagram, pipeline = make_pipeline(scenario)
    assert pipeline.calibrator.get_name() == "oracle_odometry_calibrator"
    assert not diagram.HasSubsystemNamed("visual_odometry")
    scenario.perception.odometry = "magic"
    with pytest.raises(ValueError, match="visual or oracle"):
        make_pipeline(scenario)
