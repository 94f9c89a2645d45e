"""The campaign: cases vary and repeat with the seed, each finished case is written at once, a
case that fails twice is a row with its reason, an earlier campaign's cases are not overwritten,
and the table has the paper's format. The cases' simulation is stubbed here: one real case runs
in test_run_command.py."""

import json

import numpy as np
import pytest

from hdlr.experiments import campaign as campaign_module
from hdlr.experiments.campaign import campaign, campaign_table, case_file, make_cases, run_campaign
from hdlr.scenario import load_scenario

SMALL = "perception: {estimator: oracle}"


def test_campaign_cases_vary_and_repeat():
    base = load_scenario(data=SMALL)
    a = make_cases(base, 3, seed=5)
    b = make_cases(base, 3, seed=5)
    assert [c.scene.objects.p_WO2 for c in a] == [c.scene.objects.p_WO2 for c in b]
    assert len({tuple(c.scene.objects.p_WO2) for c in a}) == 3
    x, y, z = np.array([c.scene.objects.p_WO2 for c in a]).T
    assert np.all((base.case.slab_x_range[0] <= x) & (x <= base.case.slab_x_range[1]))


def test_campaign_table_format():
    row = {"case": 1, "success": True, "table1_orientation_error_deg": [0.5, 0.4, 3.0],
           "table2_calibration": {"residual_mean_abs_mm": [0.2, 0.3, 0.4]},
           "table3_position_error_mm": [1.0, 1.2, 4.0], "true_lateral_error_mm": 0.8,
           "true_depth_error_mm": 1.0, "true_orientation_error_deg": 0.2,
           "phases": {"orientation": {"commands": 2}}}
    failed = {"case": 2, "success": False, "phase": "error", "reason": "boom"}
    table, mean = campaign_table([row, failed])
    assert "| **mean** |" in table and "| paper |" in table and "NO: boom" in table
    assert mean["T3 X [mm]"] == pytest.approx(1.0) and mean["success"] == "1/2"


def _stub_cases(monkeypatch, fail=(), calls=None):
    """run_case stubbed: a summary naming the case's slab position; cases in `fail` raise."""
    calls = [] if calls is None else calls

    def run_case(scenario, meshcat=None, progress=False, montage=True):
        p = scenario.scene.objects.p_WO2
        calls.append(p)
        if tuple(p) in fail:
            raise RuntimeError(f"case at {p} broke")
        return {"success": True, "phase": "done", "estimator": "oracle", "odometry": "visual",
                "p_WO2": p, "table3_position_error_mm": [1.0, 2.0, 3.0]}, None, None

    monkeypatch.setattr(campaign_module, "run_case", run_case)
    return calls


def test_each_finished_case_is_written_at_once_and_failures_keep_their_reason(tmp_path, monkeypatch):
    cases = make_cases(load_scenario(data=SMALL), 3, seed=2)
    broken = tuple(cases[1].scene.objects.p_WO2)
    seen_on_disk = []
    calls = _stub_cases(monkeypatch, fail={broken})
    original = campaign_module._print_progress

    def progress(row, total):  # when a case is reported, its file is already there
        seen_on_disk.append(case_file(tmp_path, row["case"]).is_file())
        original(row, total)

    monkeypatch.setattr(campaign_module, "_print_progress", progress)
    rows = run_campaign(cases, tmp_path, workers=1, progress=True)
    assert [r["case"] for r in rows] == [1, 2, 3] and seen_on_disk == [True, True, True]
    assert rows[1] == {"case": 2, "success": False, "phase": "error", "attempts": 2,
                       "reason": f"RuntimeError: case at {list(broken)} broke"}
    assert len(calls) == 4  # the broken case was tried twice
    for row in rows:
        assert json.loads(case_file(tmp_path, row["case"]).read_text())["case"] == row["case"]
    assert rows[0]["p_WO2"] == cases[0].scene.objects.p_WO2 and "worker_wall_s" in rows[0]


def test_campaign_writes_its_files_and_never_overwrites_an_earlier_one(tmp_path, monkeypatch, capsys):
    from hdlr.cli import main

    _stub_cases(monkeypatch)
    rows, table, mean = campaign(load_scenario(data=SMALL), 2, 0, tmp_path, workers=1, progress=False)
    assert mean["success"] == "2/2" and mean["T3 Z [mm]"] == pytest.approx(3.0)
    assert [r["case"] for r in json.loads((tmp_path / "cases.json").read_text())] == [1, 2]
    assert json.loads((tmp_path / "summary.json").read_text())["estimator"] == ["oracle"]
    assert "| **mean** |" in (tmp_path / "table.md").read_text()
    with pytest.raises(ValueError, match="earlier campaign"):
        campaign(load_scenario(data=SMALL), 2, 0, tmp_path, workers=1, progress=False)
    argv = ["campaign", "--cases", "1", "--out", str(tmp_path), "--workers", "1", "--estimator", "oracle", "--quiet"]
    assert main(argv) == 2 and "--overwrite" in capsys.readouterr().err
    assert main(argv + ["--overwrite"]) == 0 and "1/1 succeeded" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "cases").iterdir()) == ["case_001.json"]
