"""The campaign: cases vary and repeat with the seed, each finished case is written at once, a
case that fails twice is a row with its reason, a case whose worker is killed is retried and its
row says so, a campaign killed mid-case is resumed with nothing lost, an earlier campaign's cases
are not overwritten, a folder of another campaign is not resumed, cases.json holds every finished
case at any time, the table has the paper's format with the unsafe count and names what the
campaign ran with, and the --sensing / --rgb-only shorthands reach the scenario. The cases'
simulation is stubbed here: one real case runs in test_run_command.py, two on a Ray cluster in
test_ray_campaign.py; the table itself is tested in test_campaign_table.py."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hdlr.experiments import campaign as campaign_module
from hdlr.experiments.campaign import (
    MANIFEST,
    campaign,
    campaign_table,
    case_file,
    make_cases,
    run_campaign,
)
from hdlr.scenario import load_scenario

SMALL = "perception: {estimator: oracle}"
KILL_DIR = "HDLR_TEST_CAMPAIGN_KILL_DIR"


# Jobs of the pool (module level: worker processes import them by name).
def stub_job(case, scenario):
    """A case's row without simulating it; `pid` tells which process ran it."""
    return {"case": case, "success": True, "phase": "done", "estimator": "oracle", "unsafe": case % 2,
            "p_WO2": list(scenario.scene.objects.p_WO2), "table3_position_error_mm": [1.0, 2.0, 3.0],
            "pid": os.getpid()}


def killed_on_first_try_of_case_2(case, scenario):
    """stub_job, but the process running case 2 is killed (SIGKILL) on the first try; a marker
    file in $HDLR_TEST_CAMPAIGN_KILL_DIR remembers the try across processes."""
    marker = Path(os.environ[KILL_DIR]) / "case_2_killed"
    if case == 2 and not marker.exists():
        marker.write_text("killed")
        os.kill(os.getpid(), signal.SIGKILL)
    return stub_job(case, scenario)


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
    row["unsafe"] = 2
    failed = {"case": 2, "success": False, "phase": "error", "reason": "boom", "attempts": 2,
              "retried_after": "WorkerDied: gone"}
    table, result = campaign_table([row, failed])
    mean = result["mean"]
    assert "| **mean** |" in table and "| paper |" in table and "| max |" in table
    assert "| 2 | silent_failure | error | boom (try 2, after WorkerDied: gone) |  | ? |" in table
    assert mean["T3 X [mm]"] == pytest.approx(1.0) and mean["success"] == "1/2" and mean["unsafe"] == 2
    assert "| 2/0/0 | 2 | yes |" in table and "**2** (total)" in table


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
    seen_on_disk, reported = [], []
    calls = _stub_cases(monkeypatch, fail={broken})
    original = campaign_module._print_progress

    def progress(row, total):  # when a case is reported, its file and its row in cases.json are there
        seen_on_disk.append(case_file(tmp_path, row["case"]).is_file())
        reported.append(row["case"])
        assert [r["case"] for r in json.loads((tmp_path / "cases.json").read_text())] == sorted(reported)
        original(row, total)

    monkeypatch.setattr(campaign_module, "_print_progress", progress)
    rows = run_campaign(cases, tmp_path, workers=1, progress=True)
    assert [r["case"] for r in rows] == [1, 2, 3] and seen_on_disk == [True, True, True]
    error = f"RuntimeError: case at {list(broken)} broke"
    assert rows[1] == {"case": 2, "success": False, "phase": "error", "attempts": 2, "reason": error,
                       "retried_after": error}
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
    assert "sensing realistic, pose estimation oracle, estimator oracle" in (tmp_path / "table.md").read_text()
    summary = json.loads((tmp_path / "summary.json").read_text())
    header = summary["header"]
    assert summary["sensing"] == header["sensing"] == "realistic" and header["seed_role"] == "development"
    assert header["code"] == rows[0]["code"] and set(header["code"]) >= {"commit", "hdlr_modified"}
    table_json = json.loads((tmp_path / "table.json").read_text())
    assert table_json["mean"]["success"] == "2/2" and table_json["failures"] == [] and table_json["header"] == header
    with pytest.raises(ValueError, match="earlier campaign"):
        campaign(load_scenario(data=SMALL), 2, 0, tmp_path, workers=1, progress=False)
    argv = ["campaign", "--cases", "1", "--out", str(tmp_path), "--workers", "1", "--estimator", "oracle", "--quiet"]
    assert main(argv) == 2 and "--overwrite" in capsys.readouterr().err
    assert main(argv + ["--overwrite"]) == 0 and "1/1 succeeded" in capsys.readouterr().out
    assert sorted(p.name for p in (tmp_path / "cases").iterdir()) == ["case_001.json"]
    before = case_file(tmp_path, 1).read_bytes()
    assert main(argv + ["--resume"]) == 0  # finished: nothing runs again, the results are rebuilt
    assert "1/1 succeeded" in capsys.readouterr().out and case_file(tmp_path, 1).read_bytes() == before
    with pytest.raises(SystemExit):  # argparse: one or the other
        main(argv + ["--resume", "--overwrite"])
    assert "not allowed" in capsys.readouterr().err


def test_a_case_whose_worker_is_killed_is_retried_and_its_row_says_so(tmp_path, monkeypatch):
    monkeypatch.setenv(KILL_DIR, str(tmp_path))
    rows, table, mean = campaign(load_scenario(data=SMALL), 3, 1, tmp_path / "out", workers=2, progress=False,
                                 job=killed_on_first_try_of_case_2)
    assert [r["case"] for r in rows] == [1, 2, 3] and all(r["success"] for r in rows)
    assert rows[1]["attempts"] == 2 and "attempts" not in rows[0]
    assert rows[1]["retried_after"] == "WorkerDied: the worker process was killed by SIGKILL while running the job"
    assert "try 2, after WorkerDied" in table and mean["unsafe"] == 2  # cases 1 and 3: one each
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["retried_cases"] == [2] and summary["unsafe"] == 2 and summary["failed_cases"] == []


def test_a_campaign_killed_mid_case_resumes_with_nothing_lost(tmp_path, monkeypatch):
    out = tmp_path / "out"
    script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
              "from test_campaign import SMALL, killed_on_first_try_of_case_2\n"
              "from hdlr.experiments.campaign import campaign\n"
              "from hdlr.scenario import load_scenario\n"
              f"campaign(load_scenario(data=SMALL), 3, 7, {str(out)!r}, workers=1, progress=False,\n"
              "         job=killed_on_first_try_of_case_2)\n")
    killed = subprocess.run([sys.executable, "-c", script], env={**os.environ, KILL_DIR: str(tmp_path)},
                            capture_output=True, text=True, timeout=300)
    # The whole campaign (workers=1: the job runs in the campaign's own process) died in case 2.
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert sorted(p.name for p in (out / "cases").iterdir()) == ["case_001.json"]
    assert (out / MANIFEST).is_file() and not (out / "summary.json").exists()
    first = case_file(out, 1).read_bytes()
    first_row = json.loads(first)
    assert json.loads((out / "cases.json").read_text()) == [first_row]  # the finished case is listed
    base = load_scenario(data=SMALL)
    with pytest.raises(ValueError, match="--resume"):
        campaign(base, 3, 7, out, workers=1, progress=False, job=stub_job)
    for other, changed in (((base, 3, 8), "seed 7 -> 8"), ((base, 4, 7), "cases 3 -> 4"),
                           ((load_scenario(data=[SMALL, "sequencer: {hole_index: 1}"]), 3, 7),
                            "base_scenario_sha256")):
        with pytest.raises(ValueError, match=f"another campaign.*{changed}"):
            campaign(*other, out, workers=1, progress=False, resume=True, job=stub_job)
    (out / "cases" / "case_002.json.tmp").write_text('{"case": 2, "succ')  # a write cut short

    monkeypatch.setenv(KILL_DIR, str(tmp_path))
    rows, _, mean = campaign(base, 3, 7, out, workers=1, progress=False, resume=True,
                             job=killed_on_first_try_of_case_2)
    assert case_file(out, 1).read_bytes() == first  # the finished case was neither run nor rewritten
    assert [r["case"] for r in rows] == [1, 2, 3] and mean["success"] == "3/3"
    assert rows[0] == first_row and rows[0]["pid"] != os.getpid()
    assert rows[1]["pid"] == rows[2]["pid"] == os.getpid()
    assert json.loads((out / "cases.json").read_text()) == rows
    summary = json.loads((out / "summary.json").read_text())
    assert summary["resumed_cases"] == [1] and summary["campaign"]["seed"] == 7
    assert sorted(p.name for p in (out / "cases").iterdir()) == ["case_001.json", "case_002.json", "case_003.json"]
    assert [r["p_WO2"] for r in rows] == [c.scene.objects.p_WO2 for c in make_cases(base, 3, 7)]


def test_extend_grows_a_campaign_keeping_its_finished_cases(tmp_path, monkeypatch):
    """The first N cases of a seed are the same whatever the count, so a 2-case campaign grown to 4
    runs cases 3 and 4 only, and its rows equal a 4-case campaign run at once (ids included)."""
    base = load_scenario(data=SMALL)
    calls = _stub_cases(monkeypatch)
    small, _, _ = campaign(base, 2, 5, tmp_path / "grown", workers=1, progress=False)
    with pytest.raises(ValueError, match="cases 2 -> 4.*--extend"):
        campaign(base, 4, 5, tmp_path / "grown", workers=1, progress=False, resume=True)
    with pytest.raises(ValueError, match="another campaign.*seed 5 -> 6"):
        campaign(base, 4, 6, tmp_path / "grown", workers=1, progress=False, extend=True)
    with pytest.raises(ValueError, match="another campaign.*cases 2 -> 1"):  # never shrinks
        campaign(base, 1, 5, tmp_path / "grown", workers=1, progress=False, extend=True)
    first = case_file(tmp_path / "grown", 1).read_bytes()
    del calls[:]
    grown, _, mean = campaign(base, 4, 5, tmp_path / "grown", workers=1, progress=False, extend=True)
    assert case_file(tmp_path / "grown", 1).read_bytes() == first and mean["success"] == "4/4"
    cases = make_cases(base, 4, 5)
    assert calls == [c.scene.objects.p_WO2 for c in cases[2:]]  # only the new cases ran
    at_once, _, _ = campaign(base, 4, 5, tmp_path / "at_once", workers=1, progress=False)
    assert [r["p_WO2"] for r in grown] == [r["p_WO2"] for r in at_once] == [c.scene.objects.p_WO2 for c in cases]
    assert grown[:2] == small and grown[2]["campaign"] == at_once[2]["campaign"]
    manifest = json.loads((tmp_path / "grown" / MANIFEST).read_text())
    summary = json.loads((tmp_path / "grown" / "summary.json").read_text())
    assert manifest["extends"] == [small[0]["campaign"]] and summary["resumed_cases"] == [1, 2]
    assert json.loads((tmp_path / "grown" / "cases.json").read_text()) == grown
    # resumed again at its new size: nothing runs, the earlier rows still count
    del calls[:]
    again, _, _ = campaign(base, 4, 5, tmp_path / "grown", workers=1, progress=False, resume=True)
    assert calls == [] and again == grown


def test_resume_runs_error_rows_again_and_keeps_their_error(tmp_path, monkeypatch):
    base = load_scenario(data=SMALL)
    broken = tuple(make_cases(base, 3, 4)[1].scene.objects.p_WO2)
    _stub_cases(monkeypatch, fail={broken})
    rows, _, mean = campaign(base, 3, 4, tmp_path, workers=1, progress=False)
    assert mean["success"] == "2/3" and rows[1]["phase"] == "error"
    calls = _stub_cases(monkeypatch)
    rows, _, mean = campaign(base, 3, 4, tmp_path, workers=1, progress=False, resume=True)
    assert calls == [list(broken)] and mean["success"] == "3/3"  # only the error row ran again
    assert rows[1]["earlier_error"] == f"RuntimeError: case at {list(broken)} broke"


def test_resume_refuses_cases_of_a_folder_without_a_campaign(tmp_path):
    (tmp_path / "cases").mkdir()
    (tmp_path / "cases" / "case_001.json").write_text('{"case": 1, "success": true}')
    with pytest.raises(ValueError, match="cannot be resumed|can be resumed"):
        campaign(load_scenario(data=SMALL), 1, 0, tmp_path, workers=1, progress=False, resume=True, job=stub_job)
    assert (tmp_path / "cases" / "case_001.json").read_text() == '{"case": 1, "success": true}'


def test_sensing_and_rgb_only_shorthands_apply_after_the_scenario_text():
    import argparse

    from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args

    parser = argparse.ArgumentParser()
    add_scenario_arguments(parser, task=True)
    default = scenario_from_args(parser.parse_args([]))
    assert default.sensing.preset == "realistic" and default.perception.network.depth_refine
    text = "{sensing: {preset: ideal}, perception: {network: {depth_refine: true}}}"
    args = parser.parse_args(["--scenario-text", text, "--sensing", "harsh", "--rgb-only"])
    scenario = scenario_from_args(args)
    assert scenario.sensing.preset == "harsh" and scenario.sensing.camera_mount.max_angle_deg == 3.0
    assert not scenario.perception.network.depth_refine and scenario.perception.network.rgb_refine
    with pytest.raises(SystemExit):
        parser.parse_args(["--sensing", "perfect"])


def test_the_campaign_header_names_sensing_mode_seed_role_and_commits():
    from hdlr.experiments.campaign import FIRST_TEST_SEED, campaign_header

    base = load_scenario(data=["sensing: {preset: ideal}", "perception: {network: {depth_refine: false}}"])
    rows = [{"case": 1, "estimator": "network", "code": {"commit": "a", "hdlr_modified": False}},
            {"case": 2, "estimator": "network", "code": {"commit": "a", "hdlr_modified": False}}]
    header = campaign_header(base, rows, FIRST_TEST_SEED)
    assert header["sensing"] == "ideal" and header["pose_mode"] == "RGB-only" and header["seed_role"] == "test"
    assert header["code"] == {"commit": "a", "hdlr_modified": False}
    rows[1].update(sensing="harsh", code={"commit": "b", "hdlr_modified": True})  # resumed after a change
    header = campaign_header(base, rows, 1)
    assert header["sensing"] == "harsh" and header["seed_role"] == "development"
    assert header["code"] == {"commit": None, "hdlr_modified": None, "mixed": ["a", "b"]}
    from hdlr.experiments.campaign_table import _commit_cell

    cell = _commit_cell({"header": {"code": {"commit": None, "hdlr_modified": None,
                                             "mixed": ["6ca0a3e5e48a", "af96020bf401"]}}, "code_changed_since": None})
    assert cell.startswith("6ca0a3e + af96020")  # the side-by-side table names both commits
