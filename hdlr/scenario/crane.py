"""Scenario sections of the crane: model, hydraulics, joint and task-space control, trajectory
limits, encoders, the `hdlr move` case and the recorded replay."""

import dataclasses


def _list(*values):
    return dataclasses.field(default_factory=lambda: list(values))


@dataclasses.dataclass
class CraneConfig:
    # Crane SDFormat file; relative paths are resolved against hdlr/models/.
    model: str = "crane/hiab033.sdf"
    # Plant, hydraulics and joint control all step at this period (s).
    time_step: float = 0.001
    # Start configuration of the active joints: slew, lift, tilt, wrist roll, wrist pitch,
    # tool roll (deg). The default puts the camera about 4.5 m from the slew axis, looking
    # level-ish ahead with the wrist well away from its roll-roll singularity.
    initial_joint_angles_deg: list[float] = _list(0.0, 30.0, -65.0, 0.0, 35.0, 0.0)
    # When false the boom compliance joints are welded: a rigid crane, for ablations.
    flexible: bool = True
    # Overrides of the lumped boom compliance in the model (N m/rad, N m s/rad); a negative
    # value keeps the model's value.
    lift_flex_stiffness: float = -1.0
    lift_flex_damping: float = -1.0
    tilt_flex_stiffness: float = -1.0
    tilt_flex_damping: float = -1.0


@dataclasses.dataclass
class HydraulicsConfig:
    # First-order valve (spool) time constant per active joint (s).
    valve_time_constant_s: list[float] = _list(0.05, 0.05, 0.05, 0.03, 0.03, 0.03)
    # Joint speed at a fully open valve: the flow saturation (rad/s). Matches the model's
    # velocity limits.
    max_velocity_rad_s: list[float] = _list(0.30, 0.20, 0.25, 0.60, 0.60, 0.80)
    # Oil-column stiffness and damping of each cylinder about its joint, between the
    # integrated valve flow and the joint (N m/rad, N m s/rad). Applied explicitly at the
    # 1 ms step, so stiffness / inertia must stay well under (2 / time_step)^2.
    cylinder_stiffness: list[float] = _list(2e6, 1e7, 4e6, 2e5, 2e5, 5e4)
    cylinder_damping: list[float] = _list(1e5, 1e4, 5e3, 300.0, 400.0, 50.0)


@dataclasses.dataclass
class JointControlConfig:
    # u = G(s) (q_d - q) per joint with G = K / (tau s + 1) (eq:pt1); tau = 0 gives the
    # P controller of eq:kin5. Units: valve command per rad, seconds.
    gain: list[float] = _list(25.0, 50.0, 45.0, 15.0, 15.0, 12.0)
    time_constant_s: list[float] = _list(0.0, 0.05, 0.05, 0.0, 0.0, 0.0)


@dataclasses.dataclass
class ResolvedRateConfig:
    # Task-space feedback gains of eq:kin3 (1/s).
    position_gain: float = 2.0
    orientation_gain: float = 2.0
    # Damping of the damped-least-squares Jacobian inverse.
    damping: float = 0.01


@dataclasses.dataclass
class TrajectoryConfig:
    # Limits that set the duration of each point-to-point quintic move.
    max_linear_velocity: float = 0.10  # m/s
    max_linear_acceleration: float = 0.10  # m/s^2
    max_angular_velocity: float = 0.10  # rad/s
    max_angular_acceleration: float = 0.15  # rad/s^2
    min_duration_s: float = 1.0
    # Joint-limit margin enforced when a goal is checked (rad).
    joint_limit_margin: float = 0.02


@dataclasses.dataclass
class EncoderConfig:
    # Quantization step of the joint encoders (rad); 18-bit absolute encoders by default.
    resolution_rad: float = 2.3968e-05
    # White measurement noise (rad, standard deviation) before quantization.
    noise_std_rad: float = 5e-06


@dataclasses.dataclass
class MoveConfig:
    # The `hdlr move` case: relative goal from the initial TCP pose.
    translation_B: list[float] = _list(0.3, 0.0, -0.2)  # along base axes (m)
    rotation_about_tool_z_deg: float = 10.0
    # Time the goal is sent, and time simulated after the trajectory ends (s).
    goal_time_s: float = 0.5
    settle_time_s: float = 6.0


@dataclasses.dataclass
class VisualizationConfig:
    # Meshcat publish rate of the recorded replay (Hz).
    replay_rate_hz: float = 30.0
    # Logging period of the plotted signals (s).
    log_period_s: float = 0.01
