"""One point-to-point TCP move of the flexible crane, simulated through the `simulate` harness
and graded against the truth: the controller's tracking error, and the model error the rigid
kinematics of the encoders make against the bending crane."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from hdlr.diagrams.crane_control import add_crane_control, export_control_ports
from hdlr.experiments.loggers import add_pose_loggers, read_vector_logs
from hdlr.experiments.plots import plot_move
from hdlr.experiments.report import print_move_summary
from hdlr.experiments.simulate import initial_configuration, loopback_meshcat, simulate
from hdlr.kinematics import check_goal, rotation_angle
from hdlr.scenario import Scenario

# Steps of the simulation between progress updates (s); the loggers sample on their own.
STEP_S = 0.25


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
    loggers = add_pose_loggers(builder, {"X_BT_d": control.trajectory.X_BT_d_output,
                                         "X_BT_measured": control.forward_kinematics.X_BT_output,
                                         "X_BT_true": control.station.tcp_probe.X_AF_output},
                               period)
    loggers["flex_deflection"] = LogVectorOutput(
        control.station.flex_selector.get_output_port(), builder, period)
    loggers["q"] = LogVectorOutput(control.station.encoders.q_output, builder, period)
    loggers["q_d"] = LogVectorOutput(control.resolved_rate.q_d_output, builder, period)
    diagram = builder.Build()

    station = control.station
    q0 = initial_configuration(scenario, station)
    X_BT_start = station.kinematics.X_BT(q0)
    X_BT_goal = move_goal(scenario, X_BT_start)
    # Refused here, before the simulator has moved anything.
    check_goal(station.kinematics, X_BT_start, X_BT_goal, q0,
               limit_margin=scenario.trajectory.joint_limit_margin)
    goal_port = diagram.GetInputPort("X_BT_ref")
    goal_time = scenario.move.goal_time_s

    def end_time(context):  # the arrival at the goal plus the settling time, once it is known
        if context.get_time() <= goal_time + 1e-9:
            return math.inf
        status = diagram.GetOutputPort("goal_status").Eval(context)
        if status.rejected:
            raise ValueError(f"goal rejected: {status.last_rejection}")
        return status.arrival_time + scenario.move.settle_time_s

    run = simulate(diagram, scenario, station, end_time=end_time, step_s=STEP_S,
                   events=[(goal_time, lambda context: goal_port.FixValue(context, X_BT_goal))],
                   prepare=lambda context: goal_port.FixValue(context, X_BT_start),
                   meshcat=meshcat, progress=progress, label="move")
    data = read_vector_logs(loggers, run.context)
    logs = MoveLogs(**data)
    status = diagram.GetOutputPort("goal_status").Eval(run.context)
    summary = summarize_move(scenario, diagram, run.context, logs, X_BT_start, X_BT_goal, status,
                             run.wall_time_s)
    return summary, logs, run.replay


def summarize_move(scenario: Scenario, diagram, context, logs: MoveLogs, X_start, X_goal,
                   status, wall) -> dict:
    """The summary.json of a move simulated to the time in `context`."""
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


def run_move_and_report(scenario: Scenario, out: Path, replay: bool = True,
                        progress: bool = True) -> dict:
    """`hdlr move`: simulates the move and writes summary.json, move.png and (with `replay`)
    the Meshcat replay.html into `out`; prints the results table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    meshcat = None
    if replay:
        meshcat = loopback_meshcat()
    summary, logs, html = run_move(scenario, meshcat=meshcat, progress=progress)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_move(logs, out / "move.png")
    if html is not None:
        (out / "replay.html").write_text(html)
    print_move_summary(summary)
    print(f"wrote {out / 'summary.json'}, {out / 'move.png'}"
          + (f", {out / 'replay.html'}" if html is not None else ""))
    return summary
