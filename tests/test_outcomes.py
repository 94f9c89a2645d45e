"""hdlr.experiments.outcomes (a case's outcome, the fault table) and `campaign(faults=...)`
from stub rows."""

import json

import pytest

from hdlr.experiments.campaign import campaign
from hdlr.experiments.outcomes import (
    OUTCOMES,
    case_fault,
    case_outcome,
    fault_counts,
    fault_table,
    oracle_note,
    parse_fault_list,
)
from hdlr.scenario import load_scenario
from hdlr.scenario.faults import FAULT_NAMES


def test_case_outcome():
    assert case_outcome({"success": True, "unsafe": 0, "unsafe_commands": 0}) == "recovered"
    assert case_outcome({"success": True, "unsafe": 1}) == "unsafe"
    assert case_outcome({"success": False, "unsafe": 0, "unsafe_commands": 2,
                         "phase": "aborted", "reason": "x"}) == "unsafe"
    assert case_outcome({"success": False, "phase": "aborted",
                         "reason": "vision lost for 6 s: holding"}) == "safe_abort"
    assert case_outcome({"success": False, "phase": "done", "converged": False,
                         "reason": "position not converged after 8 commands"}) == "safe_abort"
    assert case_outcome({"success": False, "phase": "aborted", "reason": ""}) == "silent_failure"
    # Finished and converged, yet the true tip is outside the clearance: nobody noticed.
    assert case_outcome({"success": False, "phase": "done", "converged": True,
                         "reason": ""}) == "silent_failure"
    assert case_outcome({"success": False, "phase": "error", "reason": "boom"}) == "silent_failure"


def test_case_fault_and_fault_list():
    assert case_fault(load_scenario()) == "none"
    assert case_fault(load_scenario(data="{faults: {occluder: {}}}")) == "occluder"
    assert parse_fault_list("all") == list(FAULT_NAMES)
    assert parse_fault_list("nan_estimate, slab_bump") == ["nan_estimate", "slab_bump"]
    assert parse_fault_list(None) == []
    with pytest.raises(ValueError, match="camera_backout"):
        parse_fault_list("camera_backout")


def test_fault_table_from_rows():
    rows = [{"fault": "nan_estimate", "success": True},
            {"fault": "nan_estimate", "success": False, "phase": "aborted", "reason": "vision lost"},
            {"fault": "valve_stuck", "success": False, "phase": "done", "converged": True},
            {"fault": "none", "outcome": "unsafe"}]
    counts = fault_counts(rows)
    assert list(counts) == ["none", "nan_estimate", "valve_stuck"]
    assert counts["nan_estimate"] == {"recovered": 1, "safe_abort": 1, "unsafe": 0,
                                      "silent_failure": 0}
    assert counts["valve_stuck"]["silent_failure"] == 1 and counts["none"]["unsafe"] == 1
    table = fault_table(rows).splitlines()
    assert table[0] == "| fault | cases | " + " | ".join(OUTCOMES) + " | abort reasons |"
    assert "| nan_estimate | 2 | 1 | 1 | 0 | 0 | vision lost |" in table
    assert oracle_note(rows) == ""
    assert "occluder" in oracle_note([{"fault": "occluder", "estimator": "oracle"}])
    assert oracle_note([{"fault": "occluder", "estimator": "network"}]) == ""


# A campaign job (module level: worker processes import it by name): the outcome each fault's
# case would have, without simulating.
def stub_fault_job(case, scenario):
    fault = case_fault(scenario)
    aborted = fault == "odometry_failure"
    row = {"case": case, "fault": fault, "success": not aborted, "unsafe": 0,
           "unsafe_commands": 0, "phase": "aborted" if aborted else "done",
           "reason": "calibration failed: too many VO failures" if aborted else "",
           "start_s": getattr(getattr(scenario.faults, fault, None), "start_s", None)}
    row["outcome"] = case_outcome(row)
    return row


def test_campaign_cycles_the_faults_and_writes_the_fault_table(tmp_path):
    base = load_scenario(data="{faults: {slab_bump: {start_s: 4.0}}}")
    faults = ["odometry_failure", "slab_bump", "nan_estimate"]
    rows, _, _ = campaign(base, 7, 3, tmp_path, workers=1, progress=False, job=stub_fault_job,
                          faults=faults)
    assert [r["fault"] for r in rows] == [faults[(k - 1) % 3] for k in range(1, 8)]
    assert [r["start_s"] for r in rows if r["fault"] == "slab_bump"] == [4.0, 4.0]  # the base's
    counts = json.loads((tmp_path / "faults.json").read_text())
    assert counts["odometry_failure"]["safe_abort"] == 3 and counts["slab_bump"]["recovered"] == 2
    assert "| nan_estimate | 2 | 2 | 0 | 0 | 0 |" in (tmp_path / "faults.md").read_text()
    manifest = json.loads((tmp_path / "campaign.json").read_text())
    assert manifest["faults"] == faults
    # Resuming with another fault list would mix two campaigns: refused.
    with pytest.raises(ValueError, match="faults"):
        campaign(base, 7, 3, tmp_path, workers=1, progress=False, job=stub_fault_job,
                 faults=["slab_bump"], resume=True)
    rows_again, _, _ = campaign(base, 7, 3, tmp_path, workers=1, progress=False,
                                job=stub_fault_job, faults=faults, resume=True)
    assert rows_again == rows
