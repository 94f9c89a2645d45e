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
    observed = []  # (time, phase, finished) at the start and after every step
    summary, logs, _ = run_case(
        load_scenario(data=SMALL), montage=False,
        observer=lambda context, status: observed.append(
            (context.get_time(), status.phase, status.finished)))
    return summary, logs, observed


def test_end_to_end_oracle_case_succeeds(case):
    summary, logs, _ = case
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
    # Issue 13's keys: the mode, the time until converged (the position phase's end), the sway.
    assert summary["mode"] == "look_then_move"
    assert summary["task_time_s"] == pytest.approx(summary["phases"]["position"]["end_s"])
    assert 0.0 <= summary["tool_oscillation_after_convergence_mm"] < 5.0
    json.dumps(summary)  # serialisable as summary.json


def test_plots_and_report(case, tmp_path):
    from hdlr.experiments.plots import plot_case
    from hdlr.experiments.report import write_report

    summary, logs, _ = case
    files = plot_case(logs, summary, tmp_path)
    write_report(summary, files, tmp_path)
    assert {"exp_roterror.png", "exp_poserror.png", "gma.png"} <= set(files)
    assert "oracle" in (tmp_path / "report.md").read_text()


def test_observer_sees_every_step_and_phase(case):
    """run_case's observer (what benchmarks/bench_closed_loop.py times phases with) runs at the
    start and after every step of at most CASE_LOG_PERIOD_S, through the phases in order."""
    from hdlr.experiments.loggers import CASE_LOG_PERIOD_S

    summary, _, observed = case
    times = [t for t, _, _ in observed]
    assert times[0] == 0.0 and times[-1] == pytest.approx(summary["sim_time_s"])
    assert max(b - a for a, b in zip(times, times[1:])) <= CASE_LOG_PERIOD_S + 1e-9
    phases = [phase for _, phase, finished in observed if not finished]
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == ["orientation", "calibration", "position"]
    assert observed[-1][2]  # the final hold runs after the task finished


def test_an_unknown_sequencer_mode_is_refused():
    from hdlr.diagrams.pipeline import make_pipeline

    with pytest.raises(ValueError, match="look_then_move or servo"):
        make_pipeline(load_scenario(data=[SMALL, "sequencer: {mode: visual}"]))


def test_oracle_odometry_is_labelled_and_unknown_odometry_refused():
    from hdlr.diagrams.pipeline import make_pipeline

    scenario = load_scenario(data=[SMALL, "perception: {odometry: oracle}"])
    diagram, pipeline = make_pipeline(scenario)
    assert pipeline.calibrator.get_name() == "oracle_odometry_calibrator"
    assert not diagram.HasSubsystemNamed("visual_odometry")
    scenario.perception.odometry = "magic"
    with pytest.raises(ValueError, match="visual or oracle"):
        make_pipeline(scenario)


NETWORK = """
sensing: {preset: realistic}
perception: {estimator: network}
sequencer:
  samples_per_look: 6
  settle_time_s: 0.6
  final_hold_s: 1.0
"""


@pytest.fixture(scope="module")
def network_case():
    from hdlr.systems.pose_estimator import NetworkEstimator

    if not NetworkEstimator.available():
        pytest.skip("hdlr.perception.estimator is not importable")
    summary, _, _ = run_case(load_scenario(data=NETWORK), montage=False)
    return summary


def test_a_realistic_case_with_the_networks_and_the_visual_odometry_succeeds(network_case):
    """The default world (realistic sensing, a seeded camera mount error, manufactured objects) with
    the shipped networks and the real visual odometry: the paper's whole method, asserted."""
    summary = network_case
    assert summary["estimator"] == "network" and summary["odometry"] == "visual"
    assert summary["sensing"] == "realistic" and summary["camera_mount_error_deg"] > 0.5
    assert summary["success"], summary["reason"]
    assert summary["unsafe_commands"] == 0
    assert summary["table2_calibration"]["success"]


# Was a known defect (issue 11, session 7: 3.8 mm, the orientation phase unconverged after 4
# commands). Fixed in session 8 by the depth refinement under realistic sensing (the peg keeps its
# RGB pose, the slab takes its normal from depth, also for a pose from the prior start).
def test_the_realistic_network_case_ends_within_2_mm_of_the_hole_axis(network_case):
    assert network_case["true_lateral_error_final_mm"] < 2.0
    assert network_case["true_orientation_error_final_deg"] < 1.0
