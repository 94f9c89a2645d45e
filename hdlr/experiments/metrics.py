"""How a positioning case is graded: the paper's image-based errors (its Tables 1–3) and the
errors only a simulation can measure against the true poses.

The truth is the world as rendered: the peg tip against the manufactured hole
(`SceneObjects.X_O2Hk_true`, which the perception never sees: it works with the CAD), the
clearance of the real peg, the contact test of the real solids, and the camera where it is
really mounted, X_BC_true = X_BT_true · X_TC_true (`VisionStation.X_TC_true`)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform

from hdlr import alignment, gma
from hdlr.diagrams.crane_control import motion_limits
from hdlr.diagrams.pipeline import Pipeline
from hdlr.experiments.loggers import RunLogs
from hdlr.experiments.outcomes import case_fault, case_outcome
from hdlr.experiments.safety import rendered_geometry, unsafe_events, unsafe_summary
from hdlr.kinematics import rotation_angle
from hdlr.models.objects import SlabGeometry
from hdlr.scenario import Scenario

LAST_S = 5.0  # the paper averages its tables over the last 5 s


def error_series(logs: RunLogs, which: str = "filtered"):
    """Per image stamp: times, |Euler XYZ| of R_Δ (deg), eq:psm4 error in C (m)."""
    series = logs.filtered if which == "filtered" else logs.raw
    times, euler, p_C = [], [], []
    for stamp in sorted(series):
        X1, X2 = series[stamp][:2]
        if X1 is None or X2 is None:
            continue
        times.append(stamp)
        euler.append(alignment.euler_xyz_abs_deg(alignment.rotation_difference(X1.rotation(), X2.rotation())))
        p_C.append(alignment.position_error_C(X1, X2, logs.X_O2Hk, logs.depth_offset))
    return np.array(times), np.array(euler).reshape(-1, 3), np.array(p_C).reshape(-1, 3)


def true_poses(pipeline: Pipeline, context):
    """(X_WO1, X_WO2): the true poses of the peg and the slab (evaluation only)."""
    plant = pipeline.vision.control.station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    return (plant.EvalBodyPoseInWorld(plant_context, pipeline.vision.scene.peg_body),
            plant.EvalBodyPoseInWorld(plant_context, pipeline.vision.scene.slab_body))


def true_camera_mount(vision) -> RigidTransform:
    """X_TC_true: the camera's real pose in the kinematic tcp frame (identity for a station
    built without a mounting error)."""
    return getattr(vision, "X_TC_true", RigidTransform())


def frame_jitter(p: np.ndarray) -> list:
    """Per-axis standard deviation over frames (rows) of N×3 values; NaN under two frames."""
    p = np.asarray(p, float).reshape(-1, 3)
    return [float(v) for v in p.std(axis=0, ddof=1)] if len(p) > 1 else [math.nan] * 3


def world_tolerance_summary(scene, hole_index: int) -> dict:
    """The drawn manufacturing deviation of the case (mm): the chosen hole's centre offset in
    the face plane and the peg's radius and length deltas (all 0: the exact CAD rendered)."""
    deviation = scene.manufacturing
    dx, dy = deviation.offsets(SlabGeometry())[hole_index]
    return {"exact_cad": bool(deviation.is_exact),
            "hole_offset_mm": [1e3 * float(dx), 1e3 * float(dy)],
            "hole_offset_norm_mm": 1e3 * float(math.hypot(dx, dy)),
            "peg_radius_delta_mm": 1e3 * deviation.peg_radius_delta,
            "peg_length_delta_mm": 1e3 * deviation.peg_length_delta}


def tool_sway_mm(logs: RunLogs, since, X_WO2, X_O2Hk) -> float | None:
    """Largest peak-to-peak (mm) of the true tip in the hole frame from `since` (s) on; None without."""
    if since is None:
        return None
    X_WHk_inv = (X_WO2 @ X_O2Hk).inverse()
    tips = np.array([X_WHk_inv @ X.translation() for t, X in zip(logs.t, logs.X_WO1_true) if t >= since])
    return float(1e3 * np.ptp(tips, axis=0).max()) if len(tips) > 1 else None


def rejected_estimates(logs: RunLogs) -> int:
    """How many per-object estimates the consistency checker rejected."""
    return sum(1 for _, _, reasons in logs.raw.values() for r in reasons
               if r.startswith("rejected"))


def summarize(scenario: Scenario, pipeline: Pipeline, context, logs: RunLogs, wall: float
              ) -> dict:
    """The summary.json of a case simulated to the time in `context` (`wall` s of wall time)."""
    sim_time = context.get_time()
    sequencer, trajectory = pipeline.sequencer, pipeline.vision.control.trajectory
    status = sequencer.status_output.Eval(sequencer.GetMyContextFromRoot(context))
    goal_status = trajectory.goal_status_output.Eval(trajectory.GetMyContextFromRoot(context))
    last = logs.t >= sim_time - LAST_S - 1e-9
    times, euler, p_C = error_series(logs)
    recent = times >= times[-1] - LAST_S if len(times) else np.zeros(0, bool)
    X_WO1_final, X_WO2 = true_poses(pipeline, context)
    depth_offset = scenario.sequencer.depth_offset
    scene, k = pipeline.vision.scene, scenario.sequencer.hole_index
    X_O2Hk_true = scene.X_O2Hk_true[k]  # the hole as manufactured, not the CAD the sequencer aims at

    def tip_error(X_WO1):  # (lateral, depth) of the peg tip in the rendered hole's frame
        return alignment.true_tip_error_in_hole(X_WO1, X_WO2, X_O2Hk_true, depth_offset)[:2]

    true_tip = np.array([tip_error(X) for X in logs.X_WO1_true]).reshape(-1, 2)
    lateral, depth = true_tip[:, 0], true_tip[:, 1]
    axis_true = np.array([alignment.axis_angle_deg(X.rotation(), X_WO2.rotation())
                          for X in logs.X_WO1_true])
    final_lateral, final_depth = tip_error(X_WO1_final)
    final_axis = alignment.axis_angle_deg(X_WO1_final.rotation(), X_WO2.rotation())
    # The real peg in the real hole.
    clearance = (scene.slab_geometry_true.hole_diameters[k] - scene.peg_geometry_true.diameter) / 2

    phases = {}
    starts, ends = dict(status.phase_start), dict(status.phase_end)
    for phase in ("orientation", "calibration", "position"):
        if phase in starts:
            end = ends.get(phase, sim_time)
            phases[phase] = {"commands": status.count(phase), "start_s": starts[phase],
                             "end_s": end, "duration_s": end - starts[phase],
                             "command_times_s": [c[1] for c in status.command_times
                                                 if c[0] == phase]}
    if "position" in phases:  # of its commands, those that also turned the tool (docs/pipeline.md)
        phases["position"]["near_orientation_commands"] = status.count("near_orientation")

    vision = pipeline.vision
    calibration = calibration_summary(status.calibration, logs, starts.get("calibration"),
                                      true_camera_mount(vision))
    unsafe = status.unsafe_refused + goal_status.rejected
    # Unsafe motions from the logged references and the true geometry (hdlr.experiments.safety).
    safety = unsafe_summary(unsafe_events(
        logs, pipeline.vision.control.station.kinematics, motion_limits(scenario),
        np.radians(scenario.crane.initial_joint_angles_deg), rendered_geometry(scene)))
    success = (status.phase == "done" and final_lateral < clearance
               and abs(final_depth) <= scenario.case.max_depth_error and unsafe == 0
               and safety["unsafe"] == 0)
    source = pipeline.estimator.label
    raw_times, _, raw_p = error_series(logs, "raw")
    raw_recent = raw_times >= times[-1] - LAST_S if len(times) else np.zeros(len(raw_times), bool)
    gma_delay = gma.gma_delay(scenario.gma.weight, scenario.perception.period_s)
    common = np.intersect1d(raw_times, times)
    if len(common) > 8:
        raw_z = raw_p[np.searchsorted(raw_times, common), 2]
        filt_z = p_C[np.searchsorted(times, common), 2]
        gma_delay["measured_lag_s"] = gma.measured_lag_s(common, raw_z, filt_z)
    odometry = scenario.perception.odometry
    sensing = getattr(scenario, "sensing", None)
    summary = {
        "estimator": source,
        "estimator_note": ("ORACLE: ground truth + configured noise, not a perception result"
                           if source == "oracle" else "trained networks"),
        "odometry": odometry,
        "odometry_note": ("ORACLE: true camera pose + noise, not visual odometry"
                          if odometry == "oracle" else "visual odometry"),
        "scenario_seed": scenario.random_seed,
        "sensing": sensing.preset if sensing is not None else "ideal",
        # What rendered the camera's images and in which appearance family (docs/appearance.md).
        "renderer": scenario.scene.renderer,
        "appearance": scenario.scene.appearance,
        "appearance_lighting": scene.appearance.lighting if getattr(scene, "appearance", None) else "train",
        # The seeded camera mounting error (the true camera against the kinematic tcp).
        "camera_mount_error_deg": float(getattr(vision, "camera_mount_error_deg", 0.0)),
        "camera_mount_error_mm": float(getattr(vision, "camera_mount_error_mm", 0.0)),
        "world_tolerance": world_tolerance_summary(scene, k),
        "hole_index": k,
        "hole_radial_clearance_mm": 1e3 * clearance,
        "max_depth_error_mm": 1e3 * scenario.case.max_depth_error,
        "depth_offset_mm": 1e3 * depth_offset,
        "slab_p_WO2": list(scenario.scene.objects.p_WO2),
        "initial_joint_angles_deg": list(scenario.crane.initial_joint_angles_deg),
        # The task sequencer's mode, and the simulated time from the start until the task
        # converged (the position phase's end; None when it did not converge).
        "mode": scenario.sequencer.mode,
        "task_time_s": float(ends["position"]) if status.converged and "position" in ends else None,
        # The tool's sway once the task converged and its last commanded motion ended (the
        # trajectory's arrival; a servo's last streamed goal arrives up to a quintic later): the
        # largest peak-to-peak of the true peg tip in the hole frame (x, y, normal) over the rest
        # of the final hold (mm).
        "tool_oscillation_after_convergence_mm": tool_sway_mm(
            logs, max(ends["position"], goal_status.arrival_time) if status.converged and "position" in ends
            else None, X_WO2, X_O2Hk_true),
        "phase": status.phase,
        "reason": status.reason,
        "converged": status.converged,
        "success": bool(success),
        "unsafe_commands": int(unsafe),
        **safety,
        "goals_accepted": goal_status.accepted,
        "goals_rejected": goal_status.rejected,
        "rejected_estimates": int(rejected_estimates(logs)),
        "phases": phases,
        # Table 1: |Euler XYZ| of R_Δ (eq:rotdiff), the reference against the current TCP
        # orientation, mean over the last 5 s; Z is the peg's symmetry axis.
        "table1_orientation_error_deg": _mean(euler[recent]) if len(times) else [math.nan] * 3,
        "true_orientation_error_deg": float(axis_true[last].mean()),
        "true_orientation_error_final_deg": float(final_axis),
        "table2_calibration": calibration,
        # Table 3: |eq:psm4 error| in the camera frame, mean over the last 5 s.
        "table3_position_error_mm": _mean(1e3 * np.abs(p_C[recent])) if len(times)
        else [math.nan] * 3,
        # Its frame-to-frame jitter: the std of the signed eq:psm4 error over the same frames
        # (the filtered stream T3 averages), and over the raw, unfiltered estimates.
        "t3_jitter_mm": frame_jitter(1e3 * p_C[recent]) if len(times) else [math.nan] * 3,
        "t3_raw_jitter_mm": frame_jitter(1e3 * raw_p[raw_recent]),
        "true_lateral_error_mm": float(1e3 * lateral[last].mean()),
        "true_depth_error_mm": float(1e3 * depth[last].mean()),
        "true_lateral_error_final_mm": 1e3 * float(final_lateral),
        "true_depth_error_final_mm": 1e3 * float(final_depth),
        "gma": gma_delay,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "fault": case_fault(scenario),
    }
    summary["outcome"] = case_outcome(summary)
    return summary


def calibration_summary(result, logs: RunLogs, start_time, X_TC_true: RigidTransform = RigidTransform()
                        ) -> dict:
    """Table 2 of the case's calibration and its camera rotation errors at the start of the
    calibration path: against the kinematic camera rotation with the true mount,
    R_BT(q_enc) · R_TC_true (what eq:psm5 needs), and against the true R_BC (bending included)."""
    if result is None:
        return {"success": False, "failure_reason": "no calibration"}
    out = {
        "method": result.method,
        "success": bool(result.success),
        "failure_reason": result.failure_reason,
        "residual_mean_abs_mm": list(1e3 * np.asarray(result.residual_mean_abs, float)),
        "residual_max_abs_mm": list(1e3 * np.asarray(result.residual_max_abs, float)),
        "matching_time_ms": float(result.matching_time_ms),
        "iterations": int(result.iterations),
    }
    if start_time is not None:
        i = min(int(np.searchsorted(logs.t, start_time)), len(logs.t) - 1)
        R_TC = X_TC_true.rotation()
        R_true = logs.X_BT_true[i].rotation() @ R_TC  # the camera really sits at X_BT_true X_TC_true
        # Against the kinematic camera pose with the true mount (what the matching recovers:
        # the rotation eq:psm5 needs, hdlr.calibration.matching.kinematic_camera_pose) and
        # against the true camera pose, which differs by the boom's bending rotation.
        out["camera_rotation_error_deg"] = math.degrees(rotation_angle(
            result.R_BC, logs.X_BT_measured[i].rotation() @ R_TC))
        out["true_camera_rotation_error_deg"] = math.degrees(rotation_angle(result.R_BC, R_true))
        out["bending_rotation_deg"] = math.degrees(rotation_angle(
            logs.X_BT_measured[i].rotation(), logs.X_BT_true[i].rotation()))
    return out


def _mean(rows: np.ndarray) -> list:
    return [float(v) for v in np.asarray(rows).mean(axis=0)] if len(rows) else [math.nan] * 3
