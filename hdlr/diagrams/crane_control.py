"""The crane's control system on top of the station: trajectory, resolved rate, joint control."""

import dataclasses

from pydrake.systems.framework import Diagram, DiagramBuilder

from hdlr.diagrams.crane_station import CraneStation, add_crane_station
from hdlr.scenario import Scenario
from hdlr.systems.joint_controllers import JointControllers
from hdlr.systems.quintic_trajectory import QuinticTrajectory
from hdlr.systems.resolved_rate_controller import ResolvedRateController
from hdlr.systems.rigid_forward_kinematics import RigidForwardKinematics
from hdlr.trajectories import MotionLimits


@dataclasses.dataclass
class CraneControl:
    """The named systems of the control loop, for wiring and logging."""

    station: CraneStation
    forward_kinematics: RigidForwardKinematics
    trajectory: QuinticTrajectory
    resolved_rate: ResolvedRateController
    joint_controllers: JointControllers


def motion_limits(scenario: Scenario) -> MotionLimits:
    t = scenario.trajectory
    return MotionLimits(
        t.max_linear_velocity,
        t.max_linear_acceleration,
        t.max_angular_velocity,
        t.max_angular_acceleration,
        t.min_duration_s,
    )


def add_crane_control(
    builder: DiagramBuilder, scenario: Scenario, meshcat=None, plant_setup=None
) -> CraneControl:
    """Adds the station and its control loop; the trajectory's ``X_BT_ref`` is left open."""
    station = add_crane_station(builder, scenario, meshcat, plant_setup)
    kinematics = station.kinematics
    dt = scenario.crane.time_step
    q = station.encoders.q_output

    forward_kinematics = builder.AddNamedSystem(
        "rigid_forward_kinematics", RigidForwardKinematics(kinematics)
    )
    builder.Connect(q, forward_kinematics.q_input)

    trajectory = builder.AddNamedSystem(
        "quintic_trajectory",
        QuinticTrajectory(
            kinematics, dt, motion_limits(scenario), scenario.trajectory.joint_limit_margin
        ),
    )
    builder.Connect(forward_kinematics.X_BT_output, trajectory.X_BT_measured_input)
    builder.Connect(q, trajectory.q_input)

    rr = scenario.resolved_rate
    resolved_rate = builder.AddNamedSystem(
        "resolved_rate_controller",
        ResolvedRateController(kinematics, dt, rr.position_gain, rr.orientation_gain, rr.damping),
    )
    builder.Connect(trajectory.X_BT_d_output, resolved_rate.X_BT_d_input)
    builder.Connect(trajectory.V_BT_d_output, resolved_rate.V_BT_d_input)
    builder.Connect(q, resolved_rate.q_input)

    joint_controllers = builder.AddNamedSystem(
        "joint_controllers",
        JointControllers(dt, scenario.joint_control.gain, scenario.joint_control.time_constant_s),
    )
    builder.Connect(resolved_rate.q_d_output, joint_controllers.q_d_input)
    builder.Connect(q, joint_controllers.q_input)
    builder.Connect(joint_controllers.u_output, station.actuator.u_input)
    return CraneControl(station, forward_kinematics, trajectory, resolved_rate, joint_controllers)


def export_control_ports(builder: DiagramBuilder, control: CraneControl) -> None:
    """Exports the loop's main signals by name on the diagram being built."""
    builder.ExportInput(control.trajectory.X_BT_ref_input, "X_BT_ref")
    builder.ExportOutput(control.trajectory.X_BT_d_output, "X_BT_d")
    builder.ExportOutput(control.trajectory.V_BT_d_output, "V_BT_d")
    builder.ExportOutput(control.trajectory.goal_status_output, "goal_status")
    builder.ExportOutput(control.forward_kinematics.X_BT_output, "X_BT_measured")
    builder.ExportOutput(control.station.tcp_probe.X_AF_output, "X_BT_true")
    builder.ExportOutput(control.station.encoders.q_output, "q")
    builder.ExportOutput(control.resolved_rate.q_d_output, "q_d")
    builder.ExportOutput(control.joint_controllers.u_output, "u")
    builder.ExportOutput(control.station.flex_selector.get_output_port(), "flex_deflection")


def make_control_diagram(scenario: Scenario, meshcat=None) -> tuple[Diagram, CraneControl]:
    """The station with its control loop, ``X_BT_ref`` exported as the goal input."""
    builder = DiagramBuilder()
    control = add_crane_control(builder, scenario, meshcat)
    export_control_ports(builder, control)
    diagram = builder.Build()
    diagram.set_name("crane_control")
    return diagram, control
