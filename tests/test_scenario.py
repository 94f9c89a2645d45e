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
