import pytest

from hdlr.scenario import DEFAULT_SCENARIO, Scenario, load_scenario


def test_default_yaml_loads():
    scenario = load_scenario(DEFAULT_SCENARIO)
    assert isinstance(scenario, Scenario)
    assert len(scenario.crane.initial_joint_angles_deg) == 6


def test_unknown_key_is_named():
    with pytest.raises(ValueError, match="flexibel"):
        load_scenario(data="crane:\n  flexibel: false\n")


def test_wrong_type_and_size_are_errors():
    with pytest.raises(ValueError, match="flexible"):
        load_scenario(data="crane:\n  flexible: 3.5\n")
    with pytest.raises(ValueError, match="joint_control.gain"):
        load_scenario(data="joint_control:\n  gain: [1.0, 2.0]\n")
    with pytest.raises(ValueError, match="must be positive"):
        load_scenario(data="trajectory:\n  max_linear_velocity: 0.0\n")


def test_missing_file_is_clear(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.yaml"):
        load_scenario(tmp_path / "nothing.yaml")


def test_yaml_overrides_defaults():
    scenario = load_scenario(data="random_seed: 7\nencoder:\n  noise_std_rad: 0.0\n")
    assert scenario.random_seed == 7
    assert scenario.encoder.noise_std_rad == 0.0
    assert scenario.crane.flexible  # untouched default


def test_overrides_apply_in_order_on_top_of_the_file(tmp_path):
    path = tmp_path / "case.yaml"
    path.write_text("random_seed: 3\nsequencer: {hole_index: 1, samples_per_look: 7}\n")
    scenario = load_scenario(path, data=["sequencer: {hole_index: 2}", "sequencer: {hole_index: 0}"])
    assert scenario.random_seed == 3 and scenario.sequencer.samples_per_look == 7
    assert scenario.sequencer.hole_index == 0
    with pytest.raises(ValueError, match="override.*holes"):
        load_scenario(data="sequencer: {holes: 2}")


def test_default_yaml_is_the_dataclass_defaults_where_it_says_nothing_else():
    # Building from Scenario() and from default.yaml must not differ silently: default.yaml only
    # restates defaults (a value there that differs from the dataclasses would make
    # load_scenario() and Scenario() two different cases).
    assert load_scenario() == Scenario()


def test_command_line_scenario_options(tmp_path):
    import argparse

    from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args

    parser = argparse.ArgumentParser()
    add_scenario_arguments(parser, task=True)
    args = parser.parse_args(["--scenario-text", "{sequencer: {hole_index: 1}, random_seed: 4}",
                              "--hole", "2", "--estimator", "oracle", "--odometry", "oracle"])
    scenario = scenario_from_args(args)
    assert scenario.random_seed == 4 and scenario.sequencer.hole_index == 2  # shorthands last
    assert scenario.perception.estimator == "oracle" and scenario.perception.odometry == "oracle"


def test_every_field_round_trips_through_yaml():
    # scenario_text dumps every field; loading it back must give the same scenario, so every
    # nested section (the calibration's tool mask, the network's depth refinement, ...) has a
    # YAML-typed schema and can be set from a file.
    from hdlr.scenario import scenario_text

    scenario = load_scenario(data="random_seed: 9\ncalibration: {tool_mask: {margin_px: 4}}")
    text = scenario_text(scenario)
    assert "margin_px: 4" in text and "auto_methods" in text
    assert load_scenario(data=text) == scenario
