import json

import pytest

from hdlr.cli import main
from hdlr.experiments.move import run_move
from hdlr.kinematics import GoalRejected
from hdlr.scenario import load_scenario


def _short(scenario):
    # The default move, with a shorter hold afterwards.
    scenario.move.settle_time_s = 3.0
    return scenario


def test_default_move_tracks_and_the_rigid_model_is_wrong():
    summary, logs, replay = run_move(_short(load_scenario()))
    assert replay is None
    assert summary["tracking_error_mm"] <= 1.0
    assert summary["tracking_error_deg"] <= 0.1
    # The crane bends: the rigid kinematics miss the true TCP by centimetres.
    assert 10.0 <= summary["model_error_mm"] <= 60.0
    assert summary["max_flex_deflection_mm"] >= summary["model_error_mm"] - 1.0
    assert logs.X_BT_true.shape[1] == 7 and len(logs.t) > 100


def test_rigid_crane_has_no_model_error():
    scenario = _short(load_scenario())
    scenario.crane.flexible = False
    summary, _, _ = run_move(scenario)
    assert summary["model_error_mm"] < 0.5


def test_goal_outside_the_workspace_is_refused_before_motion():
    scenario = load_scenario()
    scenario.move.translation_B = [4.0, 0.0, 0.0]
    with pytest.raises(GoalRejected, match="outside the workspace"):
        run_move(scenario)


def test_cli_writes_outputs(tmp_path):
    scenario_file = tmp_path / "short.yaml"
    scenario_file.write_text("move:\n  settle_time_s: 1.0\n  translation_B: [0.05, 0.0, 0.0]\n"
                             "  rotation_about_tool_z_deg: 0.0\n")
    out = tmp_path / "out"
    assert main(["move", "--out", str(out), "--scenario", str(scenario_file), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("realtime_factor", "sim_time_s", "tracking_error_mm", "tracking_error_deg",
                "model_error_mm", "max_flex_deflection_mm"):
        assert key in summary
    assert (out / "move.png").stat().st_size > 10_000
    html = (out / "replay.html").read_text()
    assert "<html" in html.lower() and len(html) > 100_000


def test_cli_reports_a_bad_scenario_key(tmp_path, capsys):
    scenario_file = tmp_path / "bad.yaml"
    scenario_file.write_text("move:\n  settle_tme_s: 1.0\n")
    assert main(["move", "--out", str(tmp_path / "o"), "--scenario", str(scenario_file)]) == 2
    assert "settle_tme_s" in capsys.readouterr().err
