import numpy as np
import pytest

from hdlr.scenario import load_scenario
from hdlr.kinematics import hiab033_kinematics


@pytest.fixture
def scenario():
    return load_scenario()


@pytest.fixture(scope="session")
def kinematics():
    return hiab033_kinematics()


@pytest.fixture
def q_home(scenario):
    return np.radians(scenario.crane.initial_joint_angles_deg)
