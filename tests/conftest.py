import numpy as np
import pytest

from hdlr.kinematics import hiab033_kinematics
from hdlr.scenario import load_scenario


@pytest.fixture
def scenario():
    return load_scenario()


@pytest.fixture(scope="session")
def kinematics():
    return hiab033_kinematics()


@pytest.fixture
def q_home(scenario):
    return np.radians(scenario.crane.initial_joint_angles_deg)
