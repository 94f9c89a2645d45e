import numpy as np

from hdlr.diagrams.crane_analysis import analyze_crane
from hdlr.scenario import Scenario


def test_full_reach_droop_and_first_bending_mode():
    analysis = analyze_crane(Scenario(), np.zeros(6))  # both booms horizontal: full reach
    assert 0.020 <= analysis.tcp_droop_m <= 0.060, analysis.tcp_droop_m
    assert 1.0 <= analysis.first_bending_mode_hz <= 5.0, analysis.first_bending_mode_hz
    assert np.all(analysis.flex_deflection_rad < 0.0)  # the booms sag, they do not rise


def test_booms_weigh_hundreds_of_kg():
    masses = analyze_crane(Scenario(), np.zeros(6)).boom_masses_kg
    assert all(100.0 <= mass <= 1000.0 for mass in masses.values()), masses


def test_stiffer_booms_droop_less():
    soft = analyze_crane(Scenario(), np.zeros(6)).tcp_droop_m
    scenario = Scenario()
    scenario.crane.lift_flex_stiffness = 4.0e6
    scenario.crane.tilt_flex_stiffness = 1.5e6
    stiff = analyze_crane(scenario, np.zeros(6)).tcp_droop_m
    np.testing.assert_allclose(stiff, soft / 2, rtol=0.05)


def test_model_limits_match_kinematics(kinematics):
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    from hdlr.models import CRANE_SDF

    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(str(CRANE_SDF))
    plant.Finalize()
    for i, name in enumerate(kinematics.joint_names):
        joint = plant.GetJointByName(name)
        assert joint.position_lower_limits()[0] == kinematics.q_lower[i]
        assert joint.position_upper_limits()[0] == kinematics.q_upper[i]
        assert joint.velocity_upper_limits()[0] == kinematics.v_max[i]
