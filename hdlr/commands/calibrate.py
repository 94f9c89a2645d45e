"""`hdlr calibrate`: the motion-based calibration path in simulation, graded against the truth."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.common import RandomGenerator
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from hdlr.calibration.matching import METHODS, kinematic_camera_pose, rotation_error_deg
from hdlr.calibration.result import CalibrationResult
from hdlr.diagrams.calibration_diagram import make_calibration_diagram
from hdlr.diagrams.crane_station import set_crane_configuration
from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args
from hdlr.scenario import Scenario
from hdlr.systems.motion_calibrator import MotionCalibration, calibrate_recording
from hdlr.systems.visual_odometry import VisualOdometryStatus


@dataclasses.dataclass
class CalibrationRun:
    """What one simulated calibration produced, for the summary and the plot."""

    outcome: MotionCalibration  # the MotionCalibrator's latched output
    results: dict[str, CalibrationResult | None]  # every method on the same recording
    failures: dict[str, str]  # method -> reason ("" when it succeeded)
    log_times: np.ndarray
    X_BT_true: np.ndarray  # N×7 [p; wxyz] at the odometry rate
    X_BT_measured: np.ndarray
    waypoints: list[RigidTransform]


def _pose(row: np.ndarray) -> RigidTransform:
    quat = np.asarray(row[3:], dtype=float)
    return RigidTransform(Quaternion(quat / np.linalg.norm(quat)), row[:3])


def _advance(simulator, station, context, end_time: float, progress: bool) -> None:
    """Advances until the path is over and the calibrator has answered (or end_time)."""
    sequencer, calibrator = station.sequencer, station.calibrator
    sequencer_context = sequencer.GetMyContextFromRoot(context)
    calibrator_context = calibrator.GetMyContextFromRoot(context)

    def finished():
        return (sequencer.status_output.Eval(sequencer_context).finished
                and calibrator.calibration_output.Eval(calibrator_context).phase
                in ("calibrated", "failed", "idle"))

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=round(end_time, 1), desc="calibrate",
                   bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]")
    while not finished() and context.get_time() < end_time - 1e-9:
        before = context.get_time()
        simulator.AdvanceTo(min(end_time, before + 0.1))
        if bar is not None:
            bar.update(round(context.get_time() - before, 3))
    # One more odometry period so the calibrator's falling edge is processed.
    simulator.AdvanceTo(context.get_time() + 0.05)
    if bar is not None:
        bar.close()


def path_time_budget(scenario: Scenario) -> float:
    """A generous end time [s] of the simulation: the slots, or the motion at the limits."""
    path = scenario.calibration.path
    limits = scenario.trajectory
    motion = sum(max(duration, 2.0 * math.sqrt(6.0 * length / limits.max_linear_acceleration),
                     2.0 * length / limits.max_linear_velocity, limits.min_duration_s)
                 for length, duration in zip(path.segment_lengths, path.segment_durations))
    sequencer = scenario.calibration.execution
    return (sequencer.start_time_s + sequencer.lead_time_s + motion
            + (len(path.segment_lengths) + 1) * (sequencer.settle_time_s + 2.0) + 2.0)


def run_calibration(scenario: Scenario, method: str | None = None, progress: bool = False,
                    use_tool_mask: bool = True) -> tuple[dict, CalibrationRun]:
    """Simulates the calibration path; returns (summary dict, CalibrationRun).

    `method` replaces the scenario's calibration.method for the system; every other method is
    run afterwards on the same recording as a baseline."""
    if method is not None:
        if method not in METHODS:
            raise ValueError(f"unknown calibration method {method!r}; choose from {sorted(METHODS)}")
        scenario = dataclasses.replace(
            scenario, calibration=dataclasses.replace(scenario.calibration, method=method))
    diagram, station = make_calibration_diagram(scenario, use_tool_mask=use_tool_mask)
    context = diagram.CreateDefaultContext()
    diagram.SetRandomContext(context, RandomGenerator(scenario.random_seed))
    crane = station.vision.control.station
    q0 = np.radians(scenario.crane.initial_joint_angles_deg)
    if not crane.kinematics.within_limits(q0):
        raise ValueError("crane.initial_joint_angles_deg is outside the joint limits")
    set_crane_configuration(crane, context, q0)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    wall_start = time.perf_counter()
    _advance(simulator, station, context, path_time_budget(scenario), progress)
    wall = time.perf_counter() - wall_start

    path_status = station.sequencer.status_output.Eval(
        station.sequencer.GetMyContextFromRoot(context))
    outcome = station.calibrator.calibration_output.Eval(
        station.calibrator.GetMyContextFromRoot(context))
    vo_status = station.odometry.status_output.Eval(
        station.odometry.GetMyContextFromRoot(context))
    logs = {name: logger.FindLog(context) for name, logger in station.loggers.items()}
    run = CalibrationRun(
        outcome=outcome, results={}, failures={}, log_times=logs["X_BT_true"].sample_times(),
        X_BT_true=logs["X_BT_true"].data().T, X_BT_measured=logs["X_BT_measured"].data().T,
        waypoints=list(path_status.waypoints))
    system_method = scenario.calibration.method
    if outcome.vo is not None and len(outcome.vo) and len(outcome.tcp):
        for name in [system_method] + [m for m in METHODS if m != system_method]:
            if name == system_method:
                result = outcome.result or outcome.rejected_result
                reason = outcome.failure_reason
            else:
                result, reason = calibrate_recording(
                    outcome.vo, outcome.tcp, vo_status, scenario.calibration,
                    scenario.calibration.max_vo_failure_fraction, name)
            run.results[name], run.failures[name] = result, reason
    elif path_status.phase == "failed":
        run.failures[system_method] = path_status.failure_reason
    summary = summarize(scenario, run, path_status, vo_status, context.get_time(), wall)
    return summary, run


def _truth_at(run: CalibrationRun, t: float) -> tuple[RigidTransform, RigidTransform]:
    """(X_BT_true, X_BT_measured) logged nearest to time t."""
    k = int(np.argmin(np.abs(run.log_times - t)))
    return _pose(run.X_BT_true[k]), _pose(run.X_BT_measured[k])


def _vo_drift(run: CalibrationRun) -> dict:
    """VO X_C0C against the true camera motion X_C0C_true = X_BC(t0)⁻¹ X_BC(t)."""
    vo = run.outcome.vo
    X_BC0_true, _ = _truth_at(run, vo.times[0])
    X_C0B = X_BC0_true.inverse()
    position, rotation = [], []
    for k in range(len(vo)):
        X_BC_true, _ = _truth_at(run, vo.times[k])
        X_true = X_C0B @ X_BC_true
        position.append(np.linalg.norm(vo.p[k] - X_true.translation()))
        rotation.append(rotation_error_deg(X_true.rotation(), vo.pose(k).rotation()))
    travelled = np.sum(np.linalg.norm(np.diff(vo.p, axis=0), axis=1))
    return {"vo_drift_mm": 1e3 * float(position[-1]), "vo_drift_max_mm": 1e3 * float(max(position)),
            "vo_drift_deg": float(rotation[-1]), "vo_drift_max_deg": float(max(rotation)),
            "vo_path_length_mm": 1e3 * float(travelled)}


def method_summary(result: CalibrationResult | None, reason: str,
                   X_BC0_true: RigidTransform, X_BC0_kinematic: RigidTransform) -> dict:
    """The paper's Table 2 and the true camera rotation error of one method."""
    if result is None:
        return {"success": False, "failure_reason": reason}
    return {
        "success": not reason,
        "failure_reason": reason,
        # Table 2: |mapped VO position - nearest point of the encoder TCP path| per base axis.
        "table2_mean_abs_mm": (1e3 * result.residual_mean_abs).tolist(),
        "table2_max_abs_mm": (1e3 * result.residual_max_abs).tolist(),
        "camera_rotation_error_deg": rotation_error_deg(X_BC0_kinematic.rotation(), result.R_BC),
        "camera_rotation_error_vs_true_X_BC_deg": rotation_error_deg(X_BC0_true.rotation(),
                                                                     result.R_BC),
        "matching_time_ms": result.matching_time_ms,
        "iterations": result.iterations,
    }


def summarize(scenario: Scenario, run: CalibrationRun, path_status, vo_status:
              VisualOdometryStatus, sim_time: float, wall: float) -> dict:
    outcome = run.outcome
    summary = {
        "scenario_seed": scenario.random_seed,
        "method": scenario.calibration.method,
        "calibrated": outcome.calibrated,
        "failure_reason": outcome.failure_reason or path_status.failure_reason,
        "path_phase": path_status.phase,
        "path_segment_lengths_m": list(scenario.calibration.path.segment_lengths),
        "path_segment_durations_s": list(scenario.calibration.path.segment_durations),
        "path_duration_s": (path_status.end_time - outcome.tcp.times[0]
                            if outcome.tcp is not None and len(outcome.tcp) else math.nan),
        "vo_frames": vo_status.num_frames,
        "vo_failures": vo_status.num_failures,
        "tcp_frames": len(outcome.tcp) if outcome.tcp is not None else 0,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
    }
    if outcome.vo is None or len(outcome.vo) < 2:
        return summary
    summary.update(_vo_drift(run))
    X_BC0_true, X_BT0_measured = _truth_at(run, outcome.vo.times[0])
    # The camera is the tcp frame of the bending crane: X_BC_true = X_BT_true.
    X_BC0_kinematic = kinematic_camera_pose(X_BT0_measured, X_BC0_true, X_BC0_true)
    summary["bending_rotation_at_start_deg"] = rotation_error_deg(X_BC0_true.rotation(),
                                                                  X_BT0_measured.rotation())
    methods = {name: method_summary(run.results.get(name), run.failures.get(name, ""),
                                    X_BC0_true, X_BC0_kinematic) for name in run.results}
    summary["methods"] = methods
    main = methods.get(scenario.calibration.method, {})
    for key in ("table2_mean_abs_mm", "table2_max_abs_mm", "camera_rotation_error_deg",
                "camera_rotation_error_vs_true_X_BC_deg", "matching_time_ms"):
        if key in main:
            summary[key] = main[key]
    return summary


def plot_calibration(run: CalibrationRun, method: str, path: Path) -> None:
    """The paper's Fig. exp_calib: encoder TCP points and the VO points after coarse and fine
    alignment, in the base frame, plus the residual per axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outcome = run.outcome
    result = run.results.get(method)
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    tcp = 1e3 * outcome.tcp.p
    ax.plot(tcp[:, 0], tcp[:, 1], tcp[:, 2], "k-", lw=2, label="encoder-based TCP")
    if result is not None:
        for X, style, label in ((result.X_cfa, "C1.", "VO after coarse alignment"),
                                (result.X_BC0, "C0.", f"VO after {method}")):
            p = 1e3 * (outcome.vo.p @ X.rotation().matrix().T + X.translation())
            ax.plot(p[:, 0], p[:, 1], p[:, 2], style, ms=2, label=label)
    extent = np.ptp(tcp, axis=0)
    ax.set_box_aspect(np.maximum(extent, 0.3 * extent.max() + 1e-9))
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("trajectory matching in the base frame")
    ax2 = fig.add_subplot(1, 2, 2)
    if result is not None:
        p = outcome.vo.p @ result.X_BC0.rotation().matrix().T + result.X_BC0.translation()
        p_tcp = np.stack([np.interp(outcome.vo.times, outcome.tcp.times, outcome.tcp.p[:, i])
                          for i in range(3)], axis=1)
        for i, axis in enumerate("xyz"):
            ax2.plot(outcome.vo.times, 1e3 * (p[:, i] - p_tcp[:, i]), label=f"{axis}")
        ax2.legend(fontsize=8)
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("mapped VO - encoder TCP at the same time [mm]")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _print_table(summary: dict) -> None:
    print(f"  calibrated: {summary['calibrated']}"
          + (f" ({summary['failure_reason']})" if summary["failure_reason"] else ""))
    if "vo_drift_mm" in summary:
        print(f"  VO: {summary['vo_frames']} frames, {summary['vo_failures']} failed, drift "
              f"{summary['vo_drift_mm']:.2f} mm / {summary['vo_drift_deg']:.3f} deg over "
              f"{summary['vo_path_length_mm']:.0f} mm")
    print(f"  {'method':<15} {'ok':<3} {'mean |e| x/y/z mm':<20} {'max |e| x/y/z mm':<20} "
          f"{'rot deg':>8} {'vs X_BC':>8} {'ms':>7}")
    for name, m in summary.get("methods", {}).items():
        if "table2_mean_abs_mm" not in m:
            print(f"  {name:<15} no   {m['failure_reason']}")
            continue
        mean = "/".join(f"{v:.2f}" for v in m["table2_mean_abs_mm"])
        peak = "/".join(f"{v:.2f}" for v in m["table2_max_abs_mm"])
        print(f"  {name:<15} {'yes' if m['success'] else 'no':<3} {mean:<20} {peak:<20} "
              f"{m['camera_rotation_error_deg']:8.3f} "
              f"{m['camera_rotation_error_vs_true_X_BC_deg']:8.3f} {m['matching_time_ms']:7.1f}")
    print(f"  simulated / wall time: {summary['sim_time_s']:.1f} s / {summary['wall_time_s']:.1f} s")


def calibrate_command(args) -> int:
    scenario = scenario_from_args(args)
    if args.segment_durations is not None:
        path = dataclasses.replace(scenario.calibration.path,
                                   segment_durations=list(args.segment_durations))
        scenario = dataclasses.replace(scenario, calibration=dataclasses.replace(
            scenario.calibration, path=path))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary, run = run_calibration(scenario, method=args.method, progress=not args.quiet)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    written = [out / "summary.json"]
    if run.outcome.vo is not None and len(run.outcome.vo):
        plot_calibration(run, summary["method"], out / "calibration.png")
        written.append(out / "calibration.png")
    _print_table(summary)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0 if summary["calibrated"] else 1


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "calibrate", help="simulate the motion-based camera-to-robot calibration path")
    parser.add_argument("--out", required=True, help="output folder")
    add_scenario_arguments(parser)
    parser.add_argument("--method", default=None, choices=sorted(METHODS),
                        help="matching method of the calibrator (default: the scenario's)")
    parser.add_argument("--segment-durations", type=float, nargs="+", default=None,
                        metavar="S", help="least time [s] per path segment (default: the "
                        "scenario's calibration.path.segment_durations)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=calibrate_command)
