"""`hdlr move`: one point-to-point TCP move of the flexible crane, graded against the truth."""

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from hdlr.diagrams.crane_control import CraneControl, add_crane_control, export_control_ports
from hdlr.diagrams.crane_station import set_crane_configuration
from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args
from hdlr.scenario import Scenario
from hdlr.kinematics import check_goal, rotation_angle
from hdlr.systems.pose_vector import PoseVector


@dataclasses.dataclass
class MoveLogs:
    """Signals of one move sampled at the scenario's log period; poses as [p; quat wxyz]."""

    t: np.ndarray
    X_BT_d: np.ndarray
    X_BT_measured: np.ndarray
    X_BT_true: np.ndarray
    flex_deflection: np.ndarray
    q: np.ndarray
    q_d: np.ndarray


def move_goal(scenario: Scenario, X_BT_start: RigidTransform) -> RigidTransform:
    """The scenario's relative goal: a translation in B and a turn about the tool's own z."""
    turn = RotationMatrix.MakeZRotation(math.radians(scenario.move.rotation_about_tool_z_deg))
    return RigidTransform(
        X_BT_start.rotation() @ turn,
        X_BT_start.translation() + np.asarray(scenario.move.translation_B, dtype=float),
    )


def run_move(scenario: Scenario, meshcat=None, progress: bool = False):
    """Simulates the move; returns (summary dict, MoveLogs, replay html or None).

    The goal is checked before any motion: a goal outside the workspace or the joint limits
    raises `GoalRejected` with the reason.
    """
    builder = DiagramBuilder()
    control = add_crane_control(builder, scenario, meshcat)
    export_control_ports(builder, control)
    period = scenario.visualization.log_period_s
    loggers = _add_loggers(builder, control, period)
    diagram = builder.Build()

    context = diagram.CreateDefaultContext()
    diagram.SetRandomContext(context, RandomGenerator(scenario.random_seed))
    station = control.station
    q0 = np.radians(scenario.crane.initial_joint_angles_deg)
    if not station.kinematics.within_limits(q0):
        raise ValueError("crane.initial_joint_angles_deg is outside the joint limits")
    set_crane_configuration(station, context, q0)

    X_BT_start = station.kinematics.X_BT(q0)
    X_BT_goal = move_goal(scenario, X_BT_start)
    # Refused here, before the simulator has moved anything.
    check_goal(
        station.kinematics, X_BT_start, X_BT_goal, q0,
        limit_margin=scenario.trajectory.joint_limit_margin,
    )
    goal_port = diagram.GetInputPort("X_BT_ref")
    goal_port.FixValue(context, X_BT_start)

    simulator = Simulator(diagram, context)
    simulator.Initialize()
    visualizer = station.visualizer
    if visualizer is not None:
        visualizer.StartRecording(False)

    wall_start = time.perf_counter()
    simulator.AdvanceTo(scenario.move.goal_time_s)
    goal_port.FixValue(context, X_BT_goal)
    simulator.AdvanceTo(scenario.move.goal_time_s + scenario.crane.time_step)
    status = diagram.GetOutputPort("goal_status").Eval(context)
    if status.rejected:
        raise ValueError(f"goal rejected: {status.last_rejection}")
    end_time = status.arrival_time + scenario.move.settle_time_s
    _advance(simulator, end_time, progress)
    wall = time.perf_counter() - wall_start

    replay = None
    if visualizer is not None:
        visualizer.StopRecording()
        visualizer.PublishRecording()
        replay = meshcat.StaticHtml()

    logs = _read_logs(loggers, context)
    summary = _summarize(scenario, diagram, context, logs, X_BT_start, X_BT_goal, status, wall)
    return summary, logs, replay


def _advance(simulator, end_time, progress):
    if not progress:
        simulator.AdvanceTo(end_time)
        return
    from tqdm import tqdm

    start = simulator.get_context().get_time()
    with tqdm(total=round(end_time - start, 3), unit="sim s", desc="move") as bar:
        while simulator.get_context().get_time() < end_time - 1e-9:
            before = simulator.get_context().get_time()
            simulator.AdvanceTo(min(end_time, before + 0.25))
            bar.update(round(simulator.get_context().get_time() - before, 3))


def _add_loggers(builder, control: CraneControl, period):
    loggers = {}
    for name, port in (
        ("X_BT_d", control.trajectory.X_BT_d_output),
        ("X_BT_measured", control.forward_kinematics.X_BT_output),
        ("X_BT_true", control.station.tcp_probe.X_AF_output),
    ):
        vector = builder.AddNamedSystem(f"{name}_vector", PoseVector())
        builder.Connect(port, vector.X_input)
        loggers[name] = LogVectorOutput(vector.pose_output, builder, period)
    loggers["flex_deflection"] = LogVectorOutput(
        control.station.flex_selector.get_output_port(), builder, period
    )
    loggers["q"] = LogVectorOutput(control.station.encoders.q_output, builder, period)
    loggers["q_d"] = LogVectorOutput(control.resolved_rate.q_d_output, builder, period)
    return loggers


def _read_logs(loggers, context) -> MoveLogs:
    data = {name: logger.FindLog(context) for name, logger in loggers.items()}
    t = data["X_BT_d"].sample_times()
    return MoveLogs(t=t, **{name: log.data().T for name, log in data.items()})


def _pose(vector) -> RigidTransform:
    from pydrake.common.eigen_geometry import Quaternion

    quat = np.asarray(vector[3:], dtype=float)
    return RigidTransform(Quaternion(quat / np.linalg.norm(quat)), vector[:3])


def _summarize(scenario, diagram, context, logs: MoveLogs, X_start, X_goal, status, wall):
    X_d = diagram.GetOutputPort("X_BT_d").Eval(context)
    X_enc = diagram.GetOutputPort("X_BT_measured").Eval(context)
    X_true = diagram.GetOutputPort("X_BT_true").Eval(context)
    sim_time = context.get_time()
    flex_offsets = np.linalg.norm(logs.X_BT_true[:, :3] - logs.X_BT_measured[:, :3], axis=1)
    radius = math.hypot(*X_start.translation()[:2])
    return {
        "scenario_seed": scenario.random_seed,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "realtime_factor": sim_time / wall,
        "move_duration_s": status.arrival_time - status.goal_time,
        "start_reach_m": radius,
        "goal_translation_B_m": list(scenario.move.translation_B),
        "goal_rotation_about_tool_z_deg": scenario.move.rotation_about_tool_z_deg,
        # The controller's own view: desired against rigid kinematics of the encoders.
        "tracking_error_mm": 1e3 * float(np.linalg.norm(X_d.translation() - X_enc.translation())),
        "tracking_error_deg": math.degrees(
            rotation_angle(X_d.rotation().matrix(), X_enc.rotation().matrix())
        ),
        # What the rigid model does not know: the true TCP against the same kinematics.
        "model_error_mm": 1e3 * float(np.linalg.norm(X_true.translation() - X_enc.translation())),
        "model_error_deg": math.degrees(
            rotation_angle(X_true.rotation().matrix(), X_enc.rotation().matrix())
        ),
        "true_goal_error_mm": 1e3
        * float(np.linalg.norm(X_true.translation() - X_goal.translation())),
        "max_flex_deflection_mm": 1e3 * float(flex_offsets.max()),
        "max_flex_joint_deflection_mrad": 1e3 * float(np.abs(logs.flex_deflection).max())
        if logs.flex_deflection.size
        else 0.0,
        "goals_accepted": status.accepted,
        "goals_rejected": status.rejected,
    }


def plot_move(logs: MoveLogs, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for i, axis_name in enumerate("xyz"):
        ax = axes[i]
        ax.plot(logs.t, logs.X_BT_d[:, i], "k--", label="reference X_BT_d")
        ax.plot(logs.t, logs.X_BT_measured[:, i], "C0", label="rigid FK of encoders")
        ax.plot(logs.t, logs.X_BT_true[:, i], "C3", label="true TCP")
        ax.set_ylabel(f"p_BT {axis_name} (m)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    error = 1e3 * np.linalg.norm(logs.X_BT_true[:, :3] - logs.X_BT_measured[:, :3], axis=1)
    tracking = 1e3 * np.linalg.norm(logs.X_BT_d[:, :3] - logs.X_BT_measured[:, :3], axis=1)
    axes[3].plot(logs.t, error, "C3", label="|true - rigid FK| (model error)")
    axes[3].plot(logs.t, tracking, "C0", label="|reference - rigid FK| (tracking)")
    axes[3].set_ylabel("mm")
    axes[3].set_xlabel("time (s)")
    axes[3].legend(loc="best", fontsize=8)
    axes[3].grid(True, alpha=0.3)
    fig.suptitle("hdlr move: TCP reference, rigid kinematics and truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def move_command(args) -> int:
    scenario = scenario_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meshcat = None
    if not args.no_replay:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    summary, logs, replay = run_move(scenario, meshcat=meshcat, progress=not args.quiet)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_move(logs, out / "move.png")
    if replay is not None:
        (out / "replay.html").write_text(replay)
    _print_table(summary)
    print(f"wrote {out / 'summary.json'}, {out / 'move.png'}"
          + (f", {out / 'replay.html'}" if replay is not None else ""))
    return 0


def _print_table(summary: dict) -> None:
    rows = [
        ("tracking error (controller's view)", f"{summary['tracking_error_mm']:.3f} mm, "
         f"{summary['tracking_error_deg']:.4f} deg"),
        ("model error (true TCP vs rigid FK)", f"{summary['model_error_mm']:.1f} mm, "
         f"{summary['model_error_deg']:.3f} deg"),
        ("max flex deflection at the TCP", f"{summary['max_flex_deflection_mm']:.1f} mm"),
        ("simulated / wall time", f"{summary['sim_time_s']:.2f} s / {summary['wall_time_s']:.2f} s"
         f" = {summary['realtime_factor']:.2f}x realtime"),
    ]
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "move", help="simulate one point-to-point TCP move of the flexible crane"
    )
    parser.add_argument("--out", required=True, help="output folder")
    add_scenario_arguments(parser)
    parser.add_argument("--no-replay", action="store_true", help="skip the Meshcat replay")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=move_command)
