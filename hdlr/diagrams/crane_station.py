"""The crane station: flexible plant, hydraulic actuators and joint encoders.

This is the simulated machine. What leaves it for the control system is what a real crane
gives: encoder angles of the active joints (``q``). The true poses (``X_BT_true``, the boom
deflection) leave it for evaluation only.
"""

import dataclasses
import xml.etree.ElementTree as ElementTree

import numpy as np
from pydrake.common import RandomDistribution
from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import (
    ForceElementIndex,
    JointActuatorIndex,
    ModelInstanceIndex,
    RevoluteSpring,
)
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import MatrixGain, RandomSource

from hdlr.kinematics import JOINT_NAMES, CraneKinematics, hiab033_kinematics
from hdlr.models import MODELS_DIR
from hdlr.scenario import Scenario
from hdlr.systems.ground_truth import FramePoseProbe
from hdlr.systems.hydraulic_actuator import HydraulicActuator
from hdlr.systems.joint_encoders import JointEncoders

FLEX_JOINT_NAMES = ("lift_flex", "tilt_flex")
TCP_FRAME = "tcp"
FLANGE_BODY = "wrist_flange"
BASE_BODY = "base"


def crane_model_text(scenario: Scenario) -> str:
    """The crane SDFormat with the scenario's compliance overrides applied (or welded)."""
    path = MODELS_DIR / scenario.crane.model
    if not path.is_file():
        raise FileNotFoundError(f"crane model not found: {path}")
    tree = ElementTree.parse(path)
    overrides = {
        "lift_flex": (scenario.crane.lift_flex_stiffness, scenario.crane.lift_flex_damping),
        "tilt_flex": (scenario.crane.tilt_flex_stiffness, scenario.crane.tilt_flex_damping),
    }
    for joint in tree.getroot().iter("joint"):
        name = joint.get("name")
        if name not in overrides:
            continue
        if not scenario.crane.flexible:
            joint.set("type", "fixed")
            joint.remove(joint.find("axis"))
            continue
        stiffness, damping = overrides[name]
        dynamics = joint.find("axis/dynamics")
        if stiffness >= 0.0:
            dynamics.find("spring_stiffness").text = repr(stiffness)
        if damping >= 0.0:
            dynamics.find("damping").text = repr(damping)
    return ElementTree.tostring(tree.getroot(), encoding="unicode")


def add_crane_plant(builder: DiagramBuilder, scenario: Scenario):
    """Adds the MultibodyPlant + SceneGraph with the crane welded to the world at its base.

    Returns (plant, scene_graph, model_instance); the plant is not finalized, so a caller
    may add objects (the peg, the slab, the scene) before `plant.Finalize()`.
    """
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(
            time_step=scenario.crane.time_step,
            # PD-controlled actuators (the cylinders) need a SAP-based discrete solver.
            discrete_contact_approximation="sap",
        ),
        builder,
    )
    (model,) = Parser(plant).AddModelsFromString(crane_model_text(scenario), "sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(BASE_BODY, model))
    # The hydraulics assume the actuators in JOINT_NAMES order.
    actuators = [plant.get_joint_actuator(JointActuatorIndex(i)) for i in range(plant.num_actuators())]
    actuator_names = [a.name() for a in actuators if a.model_instance() == model]
    if tuple(actuator_names) != JOINT_NAMES:
        raise ValueError(f"crane model actuators {actuator_names} are not {list(JOINT_NAMES)}")
    return plant, scene_graph, model


@dataclasses.dataclass
class CraneStation:
    """What `add_crane_station` added, for wiring by name."""

    plant: MultibodyPlant
    scene_graph: SceneGraph
    model: ModelInstanceIndex
    kinematics: CraneKinematics
    actuator: HydraulicActuator
    encoders: JointEncoders
    tcp_probe: FramePoseProbe
    flex_selector: MatrixGain
    active_position_indices: np.ndarray
    flex_position_indices: np.ndarray
    visualizer: MeshcatVisualizer | None = None


def add_crane_station(
    builder: DiagramBuilder, scenario: Scenario, meshcat=None, plant_setup=None
) -> CraneStation:
    """Adds the simulated crane to `builder`.

    `plant_setup(plant, scene_graph, model)`, when given, runs before the plant is finalized
    (to add objects and the scene). With `meshcat`, the illustration geometry is visualized.
    """
    plant, scene_graph, model = add_crane_plant(builder, scenario)
    if plant_setup is not None:
        plant_setup(plant, scene_graph, model)
    plant.Finalize()
    kinematics = hiab033_kinematics()
    dt = scenario.crane.time_step

    active = np.array([plant.GetJointByName(n, model).position_start() for n in JOINT_NAMES])
    flex = np.array(
        [plant.GetJointByName(n, model).position_start() for n in FLEX_JOINT_NAMES]
        if scenario.crane.flexible
        else [],
        dtype=int,
    )
    num_states = plant.num_multibody_states()

    def selector(indices):
        D = np.zeros((len(indices), num_states))
        D[np.arange(len(indices)), indices] = 1.0
        return D

    true_q = builder.AddNamedSystem("true_active_q", MatrixGain(selector(active)))
    builder.Connect(plant.get_state_output_port(), true_q.get_input_port())
    true_v = builder.AddNamedSystem(
        "true_active_v", MatrixGain(selector(active + plant.num_positions()))
    )
    builder.Connect(plant.get_state_output_port(), true_v.get_input_port())
    # A rigid crane reports zero deflection of the (welded) compliance joints.
    flex_selector = builder.AddNamedSystem(
        "flex_deflection",
        MatrixGain(selector(flex) if len(flex) else np.zeros((len(FLEX_JOINT_NAMES), num_states))),
    )
    builder.Connect(plant.get_state_output_port(), flex_selector.get_input_port())

    actuator = builder.AddNamedSystem(
        "hydraulic_actuator",
        HydraulicActuator(
            dt,
            scenario.hydraulics.valve_time_constant_s,
            scenario.hydraulics.max_velocity_rad_s,
            kinematics.q_lower,
            kinematics.q_upper,
            scenario.hydraulics.cylinder_stiffness,
            scenario.hydraulics.cylinder_damping,
            [plant.GetJointActuatorByName(n, model).effort_limit() for n in JOINT_NAMES],
        ),
    )
    builder.Connect(actuator.tau_output, plant.get_actuation_input_port(model))
    builder.Connect(true_q.get_output_port(), actuator.q_input)
    builder.Connect(true_v.get_output_port(), actuator.v_input)

    noise = builder.AddNamedSystem(
        "encoder_noise", RandomSource(RandomDistribution.kGaussian, len(JOINT_NAMES), dt)
    )
    encoders = builder.AddNamedSystem(
        "joint_encoders",
        JointEncoders(
            num_states, active, scenario.encoder.resolution_rad, scenario.encoder.noise_std_rad
        ),
    )
    builder.Connect(plant.get_state_output_port(), encoders.plant_state_input)
    builder.Connect(noise.get_output_port(), encoders.noise_input)

    tcp_frame = plant.GetFrameByName(TCP_FRAME, model)
    tcp_probe = builder.AddNamedSystem(
        "tcp_ground_truth",
        FramePoseProbe(
            plant.GetBodyByName(BASE_BODY, model).index(),
            RigidTransform(),
            tcp_frame.body().index(),
            tcp_frame.GetFixedPoseInBodyFrame(),
        ),
    )
    builder.Connect(plant.get_body_poses_output_port(), tcp_probe.body_poses_input)

    visualizer = None
    if meshcat is not None:
        visualizer = MeshcatVisualizer.AddToBuilder(
            builder,
            scene_graph,
            meshcat,
            MeshcatVisualizerParams(
                role=Role.kIllustration,
                publish_period=1.0 / scenario.visualization.replay_rate_hz,
            ),
        )
    return CraneStation(
        plant, scene_graph, model, kinematics, actuator, encoders, tcp_probe, flex_selector,
        active, flex, visualizer,
    )


def make_crane_station(scenario: Scenario, meshcat=None) -> Diagram:
    """The crane station as its own Diagram.

    Input ``u`` (valve commands); outputs ``q`` (encoders), ``X_BT_true``,
    ``flex_deflection``, ``plant_state``, ``body_poses`` and ``query_object``.
    """
    builder = DiagramBuilder()
    station = add_crane_station(builder, scenario, meshcat)
    builder.ExportInput(station.actuator.u_input, "u")
    builder.ExportOutput(station.encoders.q_output, "q")
    builder.ExportOutput(station.tcp_probe.X_AF_output, "X_BT_true")
    builder.ExportOutput(station.flex_selector.get_output_port(), "flex_deflection")
    builder.ExportOutput(station.plant.get_state_output_port(), "plant_state")
    builder.ExportOutput(station.plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(station.scene_graph.get_query_output_port(), "query_object")
    diagram = builder.Build()
    diagram.set_name("crane_station")
    return diagram


def static_flex_deflection(plant: MultibodyPlant, plant_context, flex_position_indices,
                           iterations: int = 50) -> np.ndarray:
    """Boom deflection at rest under gravity for the configuration in `plant_context`.

    Fixed-point iteration of k * delta = tau_gravity(delta) + spring nominal (contraction,
    since the gravity stiffness is small against the boom stiffness); updates the context.
    """
    flex = np.asarray(flex_position_indices, dtype=int)
    if len(flex) == 0:
        return np.zeros(0)
    q = plant.GetPositions(plant_context).copy()
    springs = {s.joint().position_start(): s for s in revolute_springs(plant)}
    stiffness = np.array([springs[i].GetStiffness(plant_context) for i in flex])
    for _ in range(iterations):
        plant.SetPositions(plant_context, q)
        tau_gravity = plant.CalcGravityGeneralizedForces(plant_context)
        # Every joint of this crane is revolute: position and velocity indices coincide.
        delta = tau_gravity[flex] / stiffness
        if np.max(np.abs(q[flex] - delta)) < 1e-12:
            break
        q[flex] = delta
    plant.SetPositions(plant_context, q)
    return q[flex]


def revolute_springs(plant: MultibodyPlant) -> list[RevoluteSpring]:
    """The plant's RevoluteSpring force elements (the boom compliance)."""
    elements = (plant.get_force_element(ForceElementIndex(i)) for i in range(plant.num_force_elements()))
    return [element for element in elements if isinstance(element, RevoluteSpring)]


def set_crane_configuration(station: CraneStation, root_context, q_active: np.ndarray) -> None:
    """Puts the crane at rest at the active joint angles: booms sagged to static equilibrium
    and the cylinders preloaded against gravity, so the simulation starts without a jolt."""
    plant = station.plant
    plant_context = plant.GetMyMutableContextFromRoot(root_context)
    q = plant.GetPositions(plant_context).copy()
    q[station.active_position_indices] = q_active
    plant.SetPositions(plant_context, q)
    plant.SetVelocities(plant_context, np.zeros(plant.num_velocities()))
    static_flex_deflection(plant, plant_context, station.flex_position_indices)
    # PD cylinder at rest: K (q_cylinder - q) + tau_gravity = 0.
    tau_gravity = plant.CalcGravityGeneralizedForces(plant_context)
    active = station.active_position_indices
    stiffness = station.actuator.stiffness
    station.actuator.set_cylinder_preload(
        station.actuator.GetMyMutableContextFromRoot(root_context),
        -tau_gravity[active] / stiffness,
    )
