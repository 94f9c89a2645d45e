"""Static and modal analysis of the crane model: the numbers the model README quotes."""

import dataclasses

import numpy as np
import scipy.linalg
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from hdlr.diagrams.crane_station import (
    BASE_BODY,
    FLEX_JOINT_NAMES,
    TCP_FRAME,
    crane_model_text,
    revolute_springs,
    static_flex_deflection,
)
from hdlr.kinematics import JOINT_NAMES, hiab033_kinematics
from hdlr.scenario import Scenario


@dataclasses.dataclass(frozen=True)
class CraneAnalysis:
    q_active: np.ndarray
    flex_deflection_rad: np.ndarray  # static deflection of lift_flex, tilt_flex
    tcp_droop_m: float  # |p_BT_true - p_BT_rigid| at rest under gravity
    natural_frequencies_hz: np.ndarray  # ascending, cylinders as their PD stiffness
    first_bending_mode_hz: float  # lowest mode whose motion is mostly boom bending
    boom_masses_kg: dict


def _plant(scenario: Scenario):
    plant = MultibodyPlant(0.0)
    (model,) = Parser(plant).AddModelsFromString(crane_model_text(scenario), "sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(BASE_BODY, model))
    plant.Finalize()
    return plant, model


def analyze_crane(scenario: Scenario, q_active) -> CraneAnalysis:
    """Static droop and natural frequencies of the flexible crane at `q_active`."""
    plant, model = _plant(scenario)
    context = plant.CreateDefaultContext()
    active = [plant.GetJointByName(n, model).position_start() for n in JOINT_NAMES]
    flex = [plant.GetJointByName(n, model).position_start() for n in FLEX_JOINT_NAMES]
    q = plant.GetPositions(context)
    q[active] = q_active
    plant.SetPositions(context, q)
    deflection = static_flex_deflection(plant, context, flex)
    p_true = plant.GetFrameByName(TCP_FRAME, model).CalcPoseInWorld(context).translation()
    p_rigid = hiab033_kinematics().X_BT(np.asarray(q_active)).translation()

    # Linear modes about the sagged rest state: M x'' + K x = 0 with K the cylinders' PD
    # stiffness on the active joints, the boom springs, and the gravity stiffness.
    M = plant.CalcMassMatrix(context)
    K = np.zeros_like(M)
    for i, index in enumerate(active):
        K[index, index] = scenario.hydraulics.cylinder_stiffness[i]
    springs = {
        "lift_flex": _spring_stiffness(plant, context, "lift_flex"),
        "tilt_flex": _spring_stiffness(plant, context, "tilt_flex"),
    }
    for index, name in zip(flex, FLEX_JOINT_NAMES):
        K[index, index] = springs[name]
    K -= _gravity_stiffness(plant, context)
    eigenvalues, modes = scipy.linalg.eigh(0.5 * (K + K.T), M)
    frequencies = np.sqrt(np.maximum(eigenvalues, 0.0)) / (2 * np.pi)
    # Share of each mode's kinetic energy in the boom compliance coordinates.
    flex_share = [
        (modes[flex, k] @ M[np.ix_(flex, flex)] @ modes[flex, k]) / (modes[:, k] @ M @ modes[:, k])
        for k in range(len(eigenvalues))
    ]
    bending = next(k for k in np.argsort(frequencies) if flex_share[k] > 0.5)
    masses = {
        name: plant.GetBodyByName(name, model).default_mass()
        for name in ("pillar", "main_boom", "outer_boom")
    }
    return CraneAnalysis(np.asarray(q_active), deflection, float(np.linalg.norm(p_true - p_rigid)),
                         np.sort(frequencies), float(frequencies[bending]), masses)


def _spring_stiffness(plant, context, joint_name):
    for spring in revolute_springs(plant):
        if spring.joint().name() == joint_name:
            return spring.GetStiffness(context)
    raise ValueError(f"no spring on {joint_name}")


def _gravity_stiffness(plant, context, step=1e-6):
    """d tau_gravity / d q by central differences."""
    q0 = plant.GetPositions(context).copy()
    n = len(q0)
    G = np.zeros((n, n))
    for j in range(n):
        for sign in (1.0, -1.0):
            q = q0.copy()
            q[j] += sign * step
            plant.SetPositions(context, q)
            G[:, j] += sign * plant.CalcGravityGeneralizedForces(context) / (2 * step)
    plant.SetPositions(context, q0)
    return G
