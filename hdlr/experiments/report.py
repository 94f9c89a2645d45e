"""What a user reads of an experiment: report.md of a positioning case and the results tables
printed to the terminal by `hdlr run`, `hdlr move` and `hdlr calibrate`."""

from __future__ import annotations

import math
from pathlib import Path


def _triple(values, digits: int = 2) -> str:
    return " / ".join(f"{v:.{digits}f}" for v in values)


def world_line(summary: dict) -> str:
    """The case's world: renderer and appearance (where not the defaults), sensing preset, camera
    mounting error and manufacturing deviation."""
    world = summary.get("world_tolerance", {})
    tolerance = ("exact CAD" if world.get("exact_cad", True) else
                 f"hole centre {_triple(world['hole_offset_mm'])} mm off CAD, peg radius "
                 f"{world['peg_radius_delta_mm']:+.2f} mm, length {world['peg_length_delta_mm']:+.2f} mm")
    looks = []
    if summary.get("renderer", "vtk") != "vtk":
        looks.append(f"renderer {summary['renderer']}")
    if summary.get("appearance", "train") != "train":
        looks.append(f"appearance {summary['appearance']} ({summary.get('appearance_lighting', '?')} light)")
    return (", ".join(looks + [""]) + f"sensing {summary.get('sensing', 'ideal')}, camera mount error "
            f"{summary.get('camera_mount_error_deg', 0.0):.2f} deg / "
            f"{summary.get('camera_mount_error_mm', 0.0):.1f} mm, objects: {tolerance}")


def write_report(summary: dict, files: list[str], out: Path) -> None:
    t1 = summary["table1_orientation_error_deg"]
    t3 = summary["table3_position_error_mm"]
    jitter = summary.get("t3_jitter_mm", [math.nan] * 3)
    raw_jitter = summary.get("t3_raw_jitter_mm", [math.nan] * 3)
    cal = summary["table2_calibration"]
    lines = [
        "# hdlr run: one vision-based positioning case", "",
        f"Estimator: **{summary['estimator']}** ({summary['estimator_note']}).", "",
        f"World: {world_line(summary)}.", "",
        f"Result: **{'success' if summary['success'] else 'FAILURE'}** — phase {summary['phase']}"
        + (f", reason: {summary['reason']}" if summary["reason"] else "")
        + f"; hole {summary['hole_index']} (radial clearance "
          f"{summary['hole_radial_clearance_mm']:.1f} mm), depth offset z_o "
          f"{summary['depth_offset_mm']:.0f} mm.", "",
        f"Mode: {summary.get('mode', 'look_then_move')}; task time "
        + (f"{summary['task_time_s']:.1f} s simulated" if summary.get("task_time_s") is not None
           else "— (not converged)")
        + (f"; tool sway after convergence {summary['tool_oscillation_after_convergence_mm']:.2f} mm peak to peak"
           if summary.get("tool_oscillation_after_convergence_mm") is not None else "") + ".", "",
        "| phase | commands | duration (s) |", "|---|---|---|",
    ]
    for name, phase in summary["phases"].items():
        lines.append(f"| {name} | {phase['commands']} | {phase['duration_s']:.1f} |")
    lines += ["", "| metric | X | Y | Z |", "|---|---|---|---|",
              f"| Table 1: orientation error (deg, last 5 s) | {t1[0]:.2f} | {t1[1]:.2f} | "
              f"{t1[2]:.2f} |",
              f"| Table 3: position error (mm, last 5 s) | {t3[0]:.2f} | {t3[1]:.2f} | "
              f"{t3[2]:.2f} |",
              f"| Table 3 jitter: frame-to-frame std (mm, filtered) | {jitter[0]:.2f} | "
              f"{jitter[1]:.2f} | {jitter[2]:.2f} |",
              f"| Table 3 jitter: frame-to-frame std (mm, raw estimates) | {raw_jitter[0]:.2f} | "
              f"{raw_jitter[1]:.2f} | {raw_jitter[2]:.2f} |"]
    if cal.get("success"):
        m, x = cal["residual_mean_abs_mm"], cal["residual_max_abs_mm"]
        lines += [f"| Table 2: calibration residual mean (mm) | {m[0]:.2f} | {m[1]:.2f} | "
                  f"{m[2]:.2f} |",
                  f"| Table 2: calibration residual max (mm) | {x[0]:.2f} | {x[1]:.2f} | "
                  f"{x[2]:.2f} |"]
    lines += ["", "Ground truth against the objects as rendered (the paper could not measure these):", "",
              f"- peg tip to hole centre, lateral: {summary['true_lateral_error_mm']:.2f} mm "
              f"(final {summary['true_lateral_error_final_mm']:.2f} mm)",
              f"- depth error against z_o: {summary['true_depth_error_mm']:.2f} mm",
              f"- peg axis to hole normal: {summary['true_orientation_error_deg']:.3f} deg",
              f"- camera rotation error of the calibration: "
              f"{cal.get('camera_rotation_error_deg', math.nan):.3f} deg against the kinematic "
              f"camera pose with the true mount R_BT(q_enc) R_TC_true, "
              f"{cal.get('true_camera_rotation_error_deg', math.nan):.3f} deg against "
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
        ("mode / task time", f"{summary.get('mode', 'look_then_move')} / " + (
            f"{summary['task_time_s']:.1f} s" if summary.get("task_time_s") is not None else "not converged")),
        ("result", f"{'success' if summary['success'] else 'FAILURE'} ({summary['phase']}"
                   + (f": {summary['reason']}" if summary["reason"] else "") + ")"),
        ("commands (orient / calib / pos)", " / ".join(
            str(summary["phases"].get(p, {}).get("commands", 0))
            for p in ("orientation", "calibration", "position"))),
        ("Table 1 orientation |XYZ| (deg)", " ".join(f"{v:.2f}" for v in t1)),
        ("Table 3 position |XYZ| (mm)", " ".join(f"{v:.2f}" for v in t3)),
        ("Table 3 jitter std XYZ (mm)", " ".join(f"{v:.2f}" for v in summary.get(
            "t3_jitter_mm", [math.nan] * 3))),
        ("true lateral / depth (mm)", f"{summary['true_lateral_error_mm']:.2f} / "
                                      f"{summary['true_depth_error_mm']:.2f}"),
        ("world", world_line(summary)),
        ("simulated / wall time", f"{summary['sim_time_s']:.1f} s / {summary['wall_time_s']:.1f} s"),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")


def print_move_summary(summary: dict) -> None:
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


def print_calibration_summary(summary: dict) -> None:
    print(f"  calibrated: {summary['calibrated']}"
          + (f" ({summary['failure_reason']})" if summary["failure_reason"] else ""))
    print(f"  sensing {summary.get('sensing', 'ideal')}, camera mount error "
          f"{summary.get('camera_mount_error_deg', 0.0):.2f} deg / "
          f"{summary.get('camera_mount_error_mm', 0.0):.1f} mm; rot deg: against "
          "R_BT(q_enc) R_TC_true; vs X_BC: against the true camera")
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
