"""hdlr.experiments.campaign_table from synthetic summaries (nothing simulated): means and maxima over
the successful cases only, failures apart with outcome and reason, a not-converged success marked,
the jitter and calibration columns, and several campaign folders side by side."""

import json
import math

import pytest

from hdlr.experiments.campaign_table import (
    ablation_table,
    campaign_table,
    column_value,
    json_ready,
    read_campaign,
)


def summary(case, lateral=0.5, **keys):
    """A successful case's summary with the keys `hdlr run` writes."""
    row = {"case": case, "success": True, "phase": "done", "converged": True, "reason": "", "unsafe": 0,
           "sensing": "realistic", "estimator": "network", "odometry": "visual",
           "table1_orientation_error_deg": [0.1 * case, 0.2, 1.0],
           "table2_calibration": {"residual_mean_abs_mm": [0.1, 0.2, 0.3], "camera_rotation_error_deg": 0.05 * case},
           "table3_position_error_mm": [0.5 * case, 0.4, 1.0], "t3_jitter_mm": [0.01 * case, 0.02, 0.05],
           "true_lateral_error_mm": lateral, "true_depth_error_mm": 0.3, "true_orientation_error_deg": 0.2,
           "camera_mount_error_deg": 1.0 + case,
           "phases": {"orientation": {"commands": 2}, "position": {"commands": 3}}}
    row.update(keys)
    return row


ABORTED = {"case": 3, "success": False, "phase": "aborted", "converged": False, "unsafe": 0,
           "reason": "orientation not converged after 4 commands: 9.04 deg > 1.5 deg",
           "table3_position_error_mm": [9.9, 133.0, 687.0], "true_lateral_error_mm": 473.0}
# Done and inside the clearance, but the sequencer itself said it had not converged.
UNCONVERGED = summary(4, lateral=1.5, converged=False, reason="position not converged after 8 commands: 2.1 mm")


def test_means_and_maxima_are_over_the_successful_cases_and_failures_are_apart():
    rows = [summary(1, 0.4), summary(2, 0.8), ABORTED, UNCONVERGED]
    markdown, table = campaign_table(rows, {"sensing": "realistic"})
    mean, largest = table["mean"], table["max"]
    # The aborted case's 473 mm enters neither the mean nor the max.
    assert mean["true lat [mm]"] == pytest.approx((0.4 + 0.8 + 1.5) / 3)
    assert largest["true lat [mm]"] == pytest.approx(1.5)
    assert mean["T3 X [mm]"] == pytest.approx((0.5 + 1.0 + 2.0) / 3) and largest["T3 Y [mm]"] == pytest.approx(0.4)
    assert mean["T3 jitter X [mm]"] == pytest.approx(0.07 / 3)
    assert mean["cal rot [deg]"] == pytest.approx(0.35 / 3) and largest["cal rot [deg]"] == pytest.approx(0.2)
    assert mean["success"] == "3/4" and mean["failed"] == 1 and mean["unsafe"] == 0
    assert table["failures"] == [{"case": 3, "outcome": "safe_abort", "phase": "aborted", "reason": ABORTED["reason"],
                                  "unsafe": 0, "true_lateral_error_mm": 473.0}]
    assert table["not_converged"] == [{"case": 4, "reason": UNCONVERGED["reason"]}]
    lines = markdown.splitlines()
    assert any(line.startswith("| 4 |") and line.endswith(f"yes, NOT CONVERGED: {UNCONVERGED['reason']} |")
               for line in lines)
    assert not any(line.startswith("| 3 | 0.") for line in lines)  # not a row of the successes' table
    assert f"| 3 | safe_abort | aborted | {ABORTED['reason']} | 473.00 | 0 |" in lines
    assert "Failures: 1 of 4 (not in the mean or max)." in lines
    header = lines[0].split(" | ")
    assert header.index("T3 jitter X [mm]") == header.index("T3 Z [mm]") + 1 and "cal rot [deg]" in header
    assert [line.split(" | ")[0] for line in lines if line.startswith("| **mean**") or line.startswith("| max")
            or line.startswith("| paper")] == ["| **mean**", "| max", "| paper"]


def test_a_table_without_jitter_or_successes():
    rows = [{"case": 1, "success": False, "phase": "error", "reason": "RuntimeError: boom", "attempts": 2,
             "retried_after": "WorkerDied: gone"},
            {"case": 2, "success": False, "phase": "done", "converged": True, "reason": "", "unsafe": 1,
             "true_lateral_error_mm": 9.0}]
    markdown, table = campaign_table(rows)
    assert "T3 jitter X [mm]" not in table["columns"] and math.isnan(table["mean"]["T3 X [mm]"])
    assert table["mean"]["success"] == "0/2" and table["mean"]["unsafe"] == 1
    assert [f["outcome"] for f in table["failures"]] == ["silent_failure", "unsafe"]
    assert table["failures"][0]["attempts"] == 2
    assert "| 1 | silent_failure | error | RuntimeError: boom (try 2, after WorkerDied: gone) |  | ? |" in markdown
    assert "| 2 | unsafe | done | (none stated) | 9.00 | 1 |" in markdown
    assert json.loads(json.dumps(json_ready(table)))["mean"]["T3 X [mm]"] is None  # NaN: null, valid JSON


def test_a_silent_failure_is_listed_with_what_the_truth_graded():
    """A case that finished converged states no reason of its own: its failure row says what the
    grading against the simulator's truth found, labelled as such; a stated reason is kept as it is."""
    far = summary(5, lateral=1.2, success=False, hole_radial_clearance_mm=8.0, max_depth_error_mm=15.0,
                  true_lateral_error_final_mm=1.1, true_depth_error_final_mm=-42.9)
    wide = summary(6, lateral=8.3, success=False, hole_radial_clearance_mm=8.0,  # older summary: no max depth
                   true_lateral_error_final_mm=8.3, true_depth_error_final_mm=-32.0)
    _, table = campaign_table([summary(1), far, wide, ABORTED])
    reasons = {f["case"]: f["reason"] for f in table["failures"]}
    assert [f["outcome"] for f in table["failures"]] == ["silent_failure", "silent_failure", "safe_abort"]
    assert reasons[5] == ("(none stated by the loop) graded from the truth: converged, the tip -42.9 mm "
                          "in depth (allowed 15 mm)")
    assert reasons[6] == ("(none stated by the loop) graded from the truth: converged, the tip 8.3 mm off "
                          "the hole's axis (clearance 8.0 mm); the tip -32.0 mm in depth (allowed 15 mm)")
    assert reasons[3] == ABORTED["reason"]
    # Inside the goal but unsafe: the unsafe events are what grading found.
    touched = summary(7, success=False, unsafe=2, hole_radial_clearance_mm=8.0, max_depth_error_mm=15.0,
                      true_lateral_error_final_mm=1.0, true_depth_error_final_mm=0.5)
    assert campaign_table([touched])[1]["failures"][0]["reason"] == (
        "(none stated by the loop) graded from the truth: converged, 2 unsafe event(s) from the geometry")


def test_column_value_reads_nested_keys_and_missing_ones_are_nan():
    row = summary(1)
    assert column_value(row, "table2_calibration.residual_mean_abs_mm", 2) == pytest.approx(0.3)
    assert column_value(row, "table2_calibration.camera_rotation_error_deg") == pytest.approx(0.05)
    no_calibration = {"table2_calibration": {"success": False}}
    assert math.isnan(column_value(no_calibration, "table2_calibration.residual_mean_abs_mm", 0))
    assert math.isnan(column_value({"t3_jitter_mm": 0.3}, "t3_jitter_mm", 1))
    assert math.isnan(column_value({"true_lateral_error_mm": None}, "true_lateral_error_mm"))


def _write_campaign(folder, rows, header=None, base=None):
    (folder / "cases").mkdir(parents=True)
    for row in rows:
        (folder / "cases" / f"case_{row['case']:03d}.json").write_text(json.dumps(row))
    (folder / "cases.json").write_text(json.dumps(rows))
    if header is not None:
        (folder / "summary.json").write_text(json.dumps({"seed": header["seed"], "header": header}))
    if base is not None:
        (folder / "base_scenario.json").write_text(json.dumps(base))
    return folder


def test_campaigns_side_by_side(tmp_path):
    head = {"pose_mode": "RGB-D", "estimator": ["network"], "odometry": "visual", "seed": 100, "seed_role": "test",
            "code": {"commit": None, "hdlr_modified": None}}
    realistic = _write_campaign(tmp_path / "realistic", [summary(1, 0.4), summary(2, 0.8), ABORTED],
                                {**head, "sensing": "realistic"})
    harsh = _write_campaign(tmp_path / "harsh", [summary(1, 2.0, sensing="harsh"), UNCONVERGED],
                            {**head, "sensing": "harsh", "pose_mode": "RGB-only"})
    # A campaign from before the header: sensing legacy, the mode from its base scenario.
    legacy_rows = [{k: v for k, v in summary(1).items() if k not in ("sensing", "t3_jitter_mm")}]
    legacy = _write_campaign(tmp_path / "legacy", legacy_rows,
                             base={"perception": {"network": {"depth_refine": False}}})
    markdown, table = ablation_table([realistic, harsh, legacy], ["realistic RGB-D", "harsh RGB-only", "legacy"])
    first, second, third = table["campaigns"]
    assert first["success"] == "2/3" and second["success"] == "2/2"
    assert first["values"]["true lateral mean [mm]"] == pytest.approx(0.6)
    assert first["values"]["true lateral max [mm]"] == pytest.approx(0.8)
    assert second["values"]["T3 jitter X mean [mm]"] == pytest.approx(0.025)
    assert first["values"]["calibration rotation max [deg]"] == pytest.approx(0.1)
    assert first["camera_mount_error_mean_deg"] == pytest.approx(2.5)
    assert third["header"]["sensing"] == "legacy" and third["header"]["pose_mode"] == "RGB-only"
    assert math.isnan(third["values"]["T3 jitter X mean [mm]"])
    lines = markdown.splitlines()
    assert lines[0] == "| | realistic RGB-D | harsh RGB-only | legacy | paper |"
    assert "| sensing | realistic | harsh | legacy |  |" in lines
    assert "| pose mode | RGB-D | RGB-only | RGB-only |  |" in lines
    assert "| seed | 100 (test) | 100 (test) | None |  |" in lines
    assert "| **success** | **2/3** | **2/2** | **1/1** | 10/10 |" in lines
    assert "| T3 X mean [mm] | 0.75 | 1.25 | 0.50 | 1.69 |" in lines
    assert f"| realistic RGB-D | 3 | safe_abort | aborted | {ABORTED['reason']} |" in lines
    assert f"| harsh RGB-only | 4 | success, NOT CONVERGED | done | {UNCONVERGED['reason']} |" in lines
    assert json.loads(json.dumps(json_ready(table)))["campaigns"][2]["values"]["T3 jitter X mean [mm]"] is None


def test_read_campaign_takes_the_case_files_when_cases_json_is_missing(tmp_path):
    folder = _write_campaign(tmp_path / "c", [summary(2), summary(1)])
    (folder / "cases.json").unlink()
    rows, header = read_campaign(folder)
    assert [r["case"] for r in rows] == [1, 2] and header["sensing"] == "realistic"
    assert header["estimator"] == ["network"] and header["pose_mode"] == "?"
    with pytest.raises(ValueError, match="no cases"):
        read_campaign(tmp_path / "empty")


def test_the_ablation_benchmark_writes_json_and_markdown(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    head = {"pose_mode": "RGB-D", "estimator": ["network"], "odometry": "visual", "seed": 100}
    a = _write_campaign(tmp_path / "a", [summary(1), ABORTED], {**head, "sensing": "ideal"})
    b = _write_campaign(tmp_path / "b", [summary(1)], {**head, "sensing": "harsh"})
    out = tmp_path / "results" / "campaign_ablation.json"
    script = Path(__file__).parents[1] / "benchmarks" / "bench_campaign.py"
    done = subprocess.run([sys.executable, str(script), "--ablation", str(a), str(b), "--names", "ideal", "harsh",
                           "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    table = json.loads(out.read_text())
    assert [c["name"] for c in table["campaigns"]] == ["ideal", "harsh"]
    assert table["campaigns"][0]["failures"][0]["reason"] == ABORTED["reason"]
    assert "| sensing | ideal | harsh |  |" in out.with_suffix(".md").read_text()


def test_the_campaign_benchmark_grades_the_means_over_successes_against_issue_11():
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "bench_campaign", Path(__file__).parents[1] / "benchmarks" / "bench_campaign.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = [summary(k, 0.5) for k in range(1, 20)] + [ABORTED]
    _, table = campaign_table(rows, {"pose_mode": "RGB-D"})
    floors = bench.floors_met(rows, table)
    assert floors["success"]["met"] and floors["success"]["measured"] == "19/20"  # >= 19/20 with RGB-D
    assert floors["true lat [mm]"]["met"] and floors["unsafe"]["met"] and floors["failures_with_a_reason"]["met"]
    # T3 X over the successes is 0.5 * (1 + ... + 19) / 19 = 5 mm: over the paper's 1.69 mm.
    assert not floors["T3 X [mm]"]["met"] and floors["T3 X [mm]"]["measured"] == pytest.approx(5.0)
    assert not floors["cal rot max [deg]"]["met"]  # 0.05 * 19 = 0.95 deg over 0.3
    _, rgb_only = campaign_table(rows[:18] + [ABORTED, ABORTED], {"pose_mode": "RGB-only"})
    assert bench.floors_met(rows, rgb_only)["success"]["met"]  # >= 18/20 RGB-only
