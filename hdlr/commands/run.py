"""`hdlr run`: one full vision-based positioning case (orientation → calibration → position),
graded by the paper's image-based metrics (Tables 1–3) and by the truth."""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from hdlr import vision_control as vc
from hdlr.diagrams.crane_station import set_crane_configuration
from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args
from hdlr.diagrams.pipeline import Pipeline, make_pipeline
from hdlr.scenario import Scenario
from hdlr.models.objects import PEG_OBJ_ID, SLAB_OBJ_ID, PegGeometry, SlabGeometry, hole_diameters

LOG_PERIOD_S = 0.1  # sampling of the logged signals (the estimates are logged per image)
LAST_S = 5.0  # the paper averages its tables over the last 5 s


@dataclasses.dataclass
class RunLogs:
    """Signals of one case. Estimates per image stamp: X_CO1, X_CO2 of the checked raw stream and
    of the filtered stream (None where absent)."""

    t: list = dataclasses.field(default_factory=list)
    phase: list = dataclasses.field(default_factory=list)
    X_BT_true: list = dataclasses.field(default_factory=list)
    X_BT_measured: list = dataclasses.field(default_factory=list)
    X_WO1_true: list = dataclasses.field(default_factory=list)
    raw: dict = dataclasses.field(default_factory=dict)  # stamp -> (X_CO1, X_CO2, reasons)
    filtered: dict = dataclasses.field(default_factory=dict)  # stamp -> (X_CO1, X_CO2)
    images: dict = dataclasses.field(default_factory=dict)  # label -> (rgb, X_CO1, X_CO2)
    X_O2Hk: RigidTransform = dataclasses.field(default_factory=RigidTransform)  # hole k
    depth_offset: float = 0.0  # z_o (m)
    K: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(3))  # pose camera intrinsics


def _ctx(system, root):
    return system.GetMyContextFromRoot(root)


def run_case(scenario: Scenario, meshcat=None,
             progress: bool = False, montage: bool = True, estimator=None,
             add_calibrator=None) -> tuple[dict, RunLogs, str | None]:
    """Simulates one case to the end of the task (+ final hold); returns (summary, logs, replay)."""
    diagram, pipeline = make_pipeline(scenario, meshcat, estimator, add_calibrator)
    context = diagram.CreateDefaultContext()
    station = pipeline.vision.control.station
    q0 = np.radians(scenario.crane.initial_joint_angles_deg)
    if not station.kinematics.within_limits(q0):
        raise ValueError("crane.initial_joint_angles_deg is outside the joint limits")
    set_crane_configuration(station, context, q0)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    if station.visualizer is not None:
        station.visualizer.StartRecording(False)

    logs = RunLogs(X_O2Hk=pipeline.X_O2Hk, depth_offset=scenario.sequencer.depth_offset,
                   K=scenario.camera.K())
    sequencer = pipeline.sequencer
    seq_context = _ctx(sequencer, context)
    end_time = math.inf
    wall_start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(unit="sim s", desc="run", bar_format="{desc}: {n:.1f} sim s [{elapsed}, "
                   "{rate_fmt}] {postfix}")
    last_phase = None
    while True:
        t = context.get_time()
        status = sequencer.status_output.Eval(seq_context)
        _log(pipeline, context, logs, status.phase)
        if montage and "initial" not in logs.images and (
                status.count("orientation") > 0 or status.phase != "orientation"):
            _capture(pipeline, context, logs, "initial")  # the first look, before it moves
        if montage and status.phase != last_phase and last_phase is not None:
            label = {"calibration": "after orientation", "position": "after calibration"}.get(
                status.phase)
            if label:
                _capture(pipeline, context, logs, label)
        last_phase = status.phase
        if status.finished and end_time == math.inf:
            end_time = t + (scenario.sequencer.final_hold_s if status.phase == "done" else 1.0)
        if t >= end_time - 1e-9:
            break
        simulator.AdvanceTo(t + LOG_PERIOD_S)
        if bar is not None:
            bar.n = round(context.get_time(), 1)
            bar.set_postfix_str(f"{status.phase}: {status.step} {status.note[:50]}")
            bar.refresh()
    if bar is not None:
        bar.close()
    if montage:
        _capture(pipeline, context, logs, "final")
    wall = time.perf_counter() - wall_start
    replay = None
    if station.visualizer is not None:
        station.visualizer.StopRecording()
        station.visualizer.PublishRecording()
        replay = meshcat.StaticHtml()
    status = sequencer.status_output.Eval(seq_context)
    goal_status = pipeline.vision.control.trajectory.goal_status_output.Eval(
        _ctx(pipeline.vision.control.trajectory, context))
    summary = summarize(scenario, pipeline, context, logs, status, goal_status, context.get_time(), wall)
    return summary, logs, replay


def _true_poses(pipeline: Pipeline, context):
    plant = pipeline.vision.control.station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    return (plant.EvalBodyPoseInWorld(plant_context, pipeline.vision.scene.peg_body),
            plant.EvalBodyPoseInWorld(plant_context, pipeline.vision.scene.slab_body))


def _log(pipeline: Pipeline, context, logs: RunLogs, phase: str):
    control = pipeline.vision.control
    logs.t.append(context.get_time())
    logs.phase.append(phase)
    logs.X_BT_true.append(control.station.tcp_probe.X_AF_output.Eval(
        _ctx(control.station.tcp_probe, context)))
    logs.X_BT_measured.append(control.forward_kinematics.X_BT_output.Eval(
        _ctx(control.forward_kinematics, context)))
    logs.X_WO1_true.append(_true_poses(pipeline, context)[0])
    raw = pipeline.checker.estimates_output.Eval(_ctx(pipeline.checker, context))
    if raw.stamp == raw.stamp and raw.stamp not in logs.raw:
        e1, e2 = raw.get(PEG_OBJ_ID), raw.get(SLAB_OBJ_ID)
        logs.raw[raw.stamp] = (e1.X_CO if e1.valid else None, e2.X_CO if e2.valid else None,
                               (e1.reason, e2.reason))
    filtered = pipeline.gma.estimates_output.Eval(_ctx(pipeline.gma, context))
    if filtered.stamp == filtered.stamp and filtered.stamp not in logs.filtered:
        e1, e2 = filtered.get(PEG_OBJ_ID), filtered.get(SLAB_OBJ_ID)
        logs.filtered[filtered.stamp] = (e1.X_CO, e2.X_CO)


def _capture(pipeline: Pipeline, context, logs: RunLogs, label: str):
    camera = pipeline.vision.camera
    rgb = camera.color_image_output_port().Eval(_ctx(camera, context)).data[:, :, :3].copy()
    # The latest accepted raw estimates: the filtered ones lag a moving camera.
    raw = pipeline.checker.estimates_output.Eval(_ctx(pipeline.checker, context))
    e1, e2 = raw.get(PEG_OBJ_ID), raw.get(SLAB_OBJ_ID)
    logs.images[label] = (rgb, e1.X_CO if e1.valid else None, e2.X_CO if e2.valid else None)


# ---------------------------------------------------------------------------- metrics

def error_series(logs: RunLogs, which: str = "filtered"):
    """Per image stamp: times, |Euler XYZ| of R_Δ (deg), eq:psm4 error in C (m)."""
    series = logs.filtered if which == "filtered" else logs.raw
    depth_offset = logs.depth_offset
    times, euler, p_C = [], [], []
    for stamp in sorted(series):
        X1, X2 = series[stamp][:2]
        if X1 is None or X2 is None:
            continue
        times.append(stamp)
        euler.append(vc.euler_xyz_abs_deg(vc.rotation_difference(X1.rotation(), X2.rotation())))
        p_C.append(vc.position_error_C(X1, X2, logs.X_O2Hk, depth_offset))
    return np.array(times), np.array(euler).reshape(-1, 3), np.array(p_C).reshape(-1, 3)


def summarize(scenario, pipeline: Pipeline, pipeline_context, logs: RunLogs, status, goal_status,
              sim_time, wall) -> dict:
    config = pipeline.scenario
    t = np.array(logs.t)
    last = t >= t[-1] - LAST_S
    times, euler, p_C = error_series(logs)
    recent = times >= times[-1] - LAST_S if len(times) else np.zeros(0, bool)
    X_WO2 = _true_poses(pipeline, pipeline_context)[1]
    depth_offset = config.sequencer.depth_offset
    true_tip = [vc.true_tip_error_in_hole(X, X_WO2, pipeline.X_O2Hk, depth_offset)
                for X in logs.X_WO1_true]
    lateral = np.array([e[0] for e in true_tip])
    depth = np.array([e[1] for e in true_tip])
    axis_true = np.array([math.degrees(math.acos(np.clip(
        X.rotation().matrix()[:, 2] @ X_WO2.rotation().matrix()[:, 2], -1, 1)))
        for X in logs.X_WO1_true])
    k = config.sequencer.hole_index
    clearance = (hole_diameters()[k] - PegGeometry().diameter) / 2

    phases = {}
    starts, ends = dict(status.phase_start), dict(status.phase_end)
    for phase in ("orientation", "calibration", "position"):
        if phase in starts:
            end = ends.get(phase, sim_time)
            phases[phase] = {"commands": status.count(phase), "start_s": starts[phase],
                             "end_s": end, "duration_s": end - starts[phase],
                             "command_times_s": [c[1] for c in status.command_times
                                                 if c[0] == phase]}

    calibration = _calibration_summary(status.calibration, logs, starts.get("calibration"))
    unsafe = status.unsafe_refused + goal_status.rejected
    final_lateral, final_depth = float(lateral[-1]), float(depth[-1])
    success = (status.phase == "done" and final_lateral < clearance
               and abs(final_depth) <= config.case.max_depth_error and unsafe == 0)
    source = pipeline.estimator.label
    raw_times, _, raw_p = error_series(logs, "raw")
    gma_delay = vc.gma_delay(config.gma.weight, config.perception.period_s)
    common = np.intersect1d(raw_times, times)
    if len(common) > 8:
        raw_z = raw_p[np.searchsorted(raw_times, common), 2]
        filt_z = p_C[np.searchsorted(times, common), 2]
        gma_delay["measured_lag_s"] = vc.measured_lag_s(common, raw_z, filt_z)
    return {
        "estimator": source,
        "estimator_note": ("ORACLE: ground truth + configured noise, not a perception result"
                           if source == "oracle" else "trained networks"),
        "odometry": config.perception.odometry,
        "odometry_note": ("ORACLE: true camera pose + noise, not visual odometry"
                          if config.perception.odometry == "oracle" else "visual odometry"),
        "scenario_seed": scenario.random_seed,
        "hole_index": k,
        "hole_radial_clearance_mm": 1e3 * clearance,
        "depth_offset_mm": 1e3 * depth_offset,
        "slab_p_WO2": list(scenario.scene.objects.p_WO2),
        "initial_joint_angles_deg": list(scenario.crane.initial_joint_angles_deg),
        "phase": status.phase,
        "reason": status.reason,
        "converged": status.converged,
        "success": bool(success),
        "unsafe_commands": int(unsafe),
        "goals_accepted": goal_status.accepted,
        "goals_rejected": goal_status.rejected,
        "rejected_estimates": int(pipeline_rejections(logs)),
        "phases": phases,
        # Table 1: |Euler XYZ| of R_Δ (eq:rotdiff), the reference against the current TCP
        # orientation, mean over the last 5 s; Z is the peg's symmetry axis.
        "table1_orientation_error_deg": _mean(euler[recent]) if len(times) else [math.nan] * 3,
        "true_orientation_error_deg": float(axis_true[last].mean()),
        "true_orientation_error_final_deg": float(axis_true[-1]),
        "table2_calibration": calibration,
        # Table 3: |eq:psm4 error| in the camera frame, mean over the last 5 s.
        "table3_position_error_mm": _mean(1e3 * np.abs(p_C[recent])) if len(times)
        else [math.nan] * 3,
        "true_lateral_error_mm": float(1e3 * lateral[last].mean()),
        "true_depth_error_mm": float(1e3 * depth[last].mean()),
        "true_lateral_error_final_mm": 1e3 * final_lateral,
        "true_depth_error_final_mm": 1e3 * final_depth,
        "gma": gma_delay,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
    }


def pipeline_rejections(logs: RunLogs) -> int:
    return sum(1 for _, _, reasons in logs.raw.values() for r in reasons
               if r.startswith("rejected"))


def _calibration_summary(result, logs: RunLogs, start_time) -> dict:
    if result is None:
        return {"success": False, "failure_reason": "no calibration"}
    out = {
        "method": result.method,
        "success": bool(result.success),
        "failure_reason": result.failure_reason,
        "residual_mean_abs_mm": list(1e3 * np.asarray(result.residual_mean_abs, float)),
        "residual_max_abs_mm": list(1e3 * np.asarray(result.residual_max_abs, float)),
        "matching_time_ms": float(result.matching_time_ms),
    }
    if start_time is not None:
        i = int(np.searchsorted(np.array(logs.t), start_time))
        i = min(i, len(logs.t) - 1)
        R_true = logs.X_BT_true[i].rotation()  # the camera is the tcp frame: R_BC = R_BT_true
        # Against the kinematic camera pose (what the matching recovers: the rotation eq:psm5
        # needs, hdlr.calibration.matching.kinematic_camera_pose) and against the true camera
        # pose, which differs by the boom's bending rotation.
        out["camera_rotation_error_deg"] = vc.rotation_angle_deg(
            result.R_BC, logs.X_BT_measured[i].rotation())
        out["true_camera_rotation_error_deg"] = vc.rotation_angle_deg(result.R_BC, R_true)
        out["bending_rotation_deg"] = vc.rotation_angle_deg(
            logs.X_BT_measured[i].rotation(), R_true)
    return out


def _mean(rows: np.ndarray) -> list:
    return [float(v) for v in np.asarray(rows).mean(axis=0)] if len(rows) else [math.nan] * 3


# ---------------------------------------------------------------------------- outputs

def plot_case(logs: RunLogs, summary: dict, out: Path) -> list[str]:
    """Figs. exp_roterror, exp_poserror, gma and the camera-view montage; returns file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    times, euler, p_C = error_series(logs)
    raw_times, raw_euler, raw_p = error_series(logs, "raw")
    phases = summary["phases"]
    label = f"[{summary['estimator']}]"
    files = []

    def mark(ax, phase):
        for tc in phases.get(phase, {}).get("command_times_s", []):
            ax.axvline(tc, color="0.6", ls=":", lw=1)

    fig, ax = plt.subplots(figsize=(8, 4))
    if "orientation" in phases:
        sel = times <= phases.get("calibration", {}).get("start_s", times.max() if len(times)
                                                          else 0) + 2
        for i, name in enumerate("XYZ"):
            ax.plot(times[sel], euler[sel, i], label=f"{name}-angle")
        mark(ax, "orientation")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("absolute error (deg)")
    ax.set_title(f"Orientation alignment (Fig. exp_roterror) {label}")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "exp_roterror.png", dpi=110)
    plt.close(fig)
    files.append("exp_roterror.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    if "position" in phases:
        sel = times >= phases["position"]["start_s"] - 1
        for i, name in enumerate(["X-axis", "Y-axis", "Z-axis (depth)"]):
            ax.plot(times[sel], 1e3 * np.abs(p_C[sel, i]), label=name)
        mark(ax, "position")
        ax.set_ylim(0, 30)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("absolute error (mm)")
    ax.set_title(f"Position alignment (Fig. exp_poserror) {label}")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "exp_poserror.png", dpi=110)
    plt.close(fig)
    files.append("exp_poserror.png")

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    axes[0].plot(raw_times, 1e3 * raw_p[:, 2], "k-", lw=0.8, label="raw")
    axes[0].plot(times, 1e3 * p_C[:, 2], "r-", lw=1.2, label="GMA")
    axes[0].set_ylabel("depth error (mm)")
    axes[0].legend()
    axes[1].plot(raw_times, raw_euler[:, 0], "k-", lw=0.8, label="raw")
    axes[1].plot(times, euler[:, 0], "r-", lw=1.2, label="GMA")
    axes[1].set_ylabel("X-angle (deg)")
    axes[1].set_xlabel("time (s)")
    gma = summary["gma"]
    axes[0].set_title(f"GMA filtering (Fig. gma), weight {gma['weight']:g}: mean lag "
                      f"{gma['mean_lag_s']:.2f} s, measured {gma.get('measured_lag_s', math.nan):.2f}"
                      f" s {label}")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "gma.png", dpi=110)
    plt.close(fig)
    files.append("gma.png")

    if logs.images:
        fig, axes = plt.subplots(2, 2, figsize=(12, 7.2))
        for ax, (name, (rgb, X1, X2)) in zip(axes.ravel(), logs.images.items()):
            ax.imshow(rgb)
            for X, outline, color in ((X1, peg_outline(), "lime"), (X2, slab_outline(), "cyan")):
                if X is None:
                    continue
                for line in outline:
                    uv = project(logs.K, X, line)
                    if uv is not None:
                        ax.plot(uv[:, 0], uv[:, 1], color=color, lw=0.8)
            ax.set_title(name)
            ax.set_xlim(0, rgb.shape[1])
            ax.set_ylim(rgb.shape[0], 0)
            ax.axis("off")
        fig.suptitle(f"Camera views with the estimated model outlines (Fig. expmontage) {label}")
        fig.tight_layout()
        fig.savefig(out / "montage.png", dpi=90)
        plt.close(fig)
        files.append("montage.png")
    return files


def peg_outline(n: int = 24) -> list[np.ndarray]:
    g = PegGeometry()
    a = np.linspace(0, 2 * np.pi, n)
    r = g.diameter / 2
    ring = lambda z: np.stack([r * np.cos(a), r * np.sin(a), np.full(n, z)], 1)  # noqa: E731
    return [ring(0.0), ring(-g.length),
            np.array([[r, 0, 0], [r, 0, -g.length]]), np.array([[-r, 0, 0], [-r, 0, -g.length]]),
            np.array([[0, r, 0], [0, r, -g.length]]), np.array([[0, -r, 0], [0, -r, -g.length]])]


def slab_outline(n: int = 24) -> list[np.ndarray]:
    g = SlabGeometry()
    w, h = g.width / 2, g.height / 2
    lines = [np.array([[-w, -h, 0], [w, -h, 0], [w, h, 0], [-w, h, 0], [-w, -h, 0]])]
    a = np.linspace(0, 2 * np.pi, n)
    for (x, y), d in zip(g.hole_centres_xy, g.hole_diameters):
        lines.append(np.stack([x + d / 2 * np.cos(a), y + d / 2 * np.sin(a), np.zeros(n)], 1))
    return lines


def project(K: np.ndarray, X_CO: RigidTransform, p_O: np.ndarray) -> np.ndarray | None:
    p_C = (X_CO.rotation().matrix() @ p_O.T).T + X_CO.translation()
    if np.any(p_C[:, 2] <= 0.01):
        return None
    uv = (K @ (p_C / p_C[:, 2:3]).T).T
    return uv[:, :2]


def write_report(summary: dict, files: list[str], out: Path) -> None:
    t1 = summary["table1_orientation_error_deg"]
    t3 = summary["table3_position_error_mm"]
    cal = summary["table2_calibration"]
    lines = [
        "# hdlr run: one vision-based positioning case", "",
        f"Estimator: **{summary['estimator']}** ({summary['estimator_note']}).", "",
        f"Result: **{'success' if summary['success'] else 'FAILURE'}** — phase {summary['phase']}"
        + (f", reason: {summary['reason']}" if summary["reason"] else "")
        + f"; hole {summary['hole_index']} (radial clearance "
          f"{summary['hole_radial_clearance_mm']:.1f} mm), depth offset z_o "
          f"{summary['depth_offset_mm']:.0f} mm.", "",
        "| phase | commands | duration (s) |", "|---|---|---|",
    ]
    for name, phase in summary["phases"].items():
        lines.append(f"| {name} | {phase['commands']} | {phase['duration_s']:.1f} |")
    lines += ["", "| metric | X | Y | Z |", "|---|---|---|---|",
              f"| Table 1: orientation error (deg, last 5 s) | {t1[0]:.2f} | {t1[1]:.2f} | "
              f"{t1[2]:.2f} |",
              f"| Table 3: position error (mm, last 5 s) | {t3[0]:.2f} | {t3[1]:.2f} | "
              f"{t3[2]:.2f} |"]
    if cal.get("success"):
        m, x = cal["residual_mean_abs_mm"], cal["residual_max_abs_mm"]
        lines += [f"| Table 2: calibration residual mean (mm) | {m[0]:.2f} | {m[1]:.2f} | "
                  f"{m[2]:.2f} |",
                  f"| Table 2: calibration residual max (mm) | {x[0]:.2f} | {x[1]:.2f} | "
                  f"{x[2]:.2f} |"]
    lines += ["", "Ground truth (the paper could not measure these):", "",
              f"- peg tip to hole centre, lateral: {summary['true_lateral_error_mm']:.2f} mm "
              f"(final {summary['true_lateral_error_final_mm']:.2f} mm)",
              f"- depth error against z_o: {summary['true_depth_error_mm']:.2f} mm",
              f"- peg axis to hole normal: {summary['true_orientation_error_deg']:.3f} deg",
              f"- camera rotation error of the calibration: "
              f"{cal.get('camera_rotation_error_deg', math.nan):.3f} deg against the kinematic "
              f"camera pose, {cal.get('true_camera_rotation_error_deg', math.nan):.3f} deg against "
              f"the true one (the boom bends by {cal.get('bending_rotation_deg', math.nan):.3f} deg)",
              f"- odometry: {summary.get('odometry_note', '?')}",
              f"- GMA: weight {summary['gma']['weight']:g}, mean lag "
              f"{summary['gma']['mean_lag_s']:.2f} s, measured lag "
              f"{summary['gma'].get('measured_lag_s', math.nan):.2f} s", ""]
    lines += [f"![{f}]({f})" for f in files]
    if (out / "replay.html").exists():
        lines += ["", "Meshcat replay: [replay.html](replay.html)"]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def print_summary(summary: dict) -> None:
    t1, t3 = summary["table1_orientation_error_deg"], summary["table3_position_error_mm"]
    rows = [
        ("estimator", summary["estimator"]),
        ("result", f"{'success' if summary['success'] else 'FAILURE'} ({summary['phase']}"
                   + (f": {summary['reason']}" if summary["reason"] else "") + ")"),
        ("commands (orient / calib / pos)", " / ".join(
            str(summary["phases"].get(p, {}).get("commands", 0))
            for p in ("orientation", "calibration", "position"))),
        ("Table 1 orientation |XYZ| (deg)", " ".join(f"{v:.2f}" for v in t1)),
        ("Table 3 position |XYZ| (mm)", " ".join(f"{v:.2f}" for v in t3)),
        ("true lateral / depth (mm)", f"{summary['true_lateral_error_mm']:.2f} / "
                                      f"{summary['true_depth_error_mm']:.2f}"),
        ("simulated / wall time", f"{summary['sim_time_s']:.1f} s / {summary['wall_time_s']:.1f} s"),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")


def run_command(args) -> int:
    scenario = scenario_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    meshcat = None
    if not args.no_replay:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
    summary, logs, replay = run_case(scenario, meshcat, progress=not args.quiet)
    if replay is not None:
        (out / "replay.html").write_text(replay)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    files = plot_case(logs, summary, out)
    write_report(summary, files, out)
    print_summary(summary)
    print(f"wrote {out / 'summary.json'}, {out / 'report.md'} and {len(files)} plots"
          + (f", {out / 'replay.html'}" if replay is not None else ""))
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "run", help="one full vision-based positioning case (orientation, calibration, position)")
    parser.add_argument("--out", required=True, help="output folder")
    add_scenario_arguments(parser, task=True)
    parser.add_argument("--no-replay", action="store_true", help="skip the Meshcat replay")
    parser.add_argument("--quiet", action="store_true", help="no progress display")
    parser.set_defaults(func=run_command)
