"""The figures of the experiments: the paper's Figs. exp_roterror, exp_poserror, gma and the
camera-view montage of a positioning case, the TCP traces of a move and Fig. exp_calib of the
motion-based calibration. matplotlib is imported where a figure is drawn (Agg: files only)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from hdlr.alignment import true_tip_error_in_hole
from hdlr.experiments.loggers import RunLogs
from hdlr.experiments.metrics import error_series
from hdlr.models.objects import PegGeometry, SlabGeometry


def _save_time_plot(fig, ax, path: Path, ylabel: str, title: str) -> str:
    """Labels, legend (when something is plotted), grid; saves and closes; returns the file name."""
    import matplotlib.pyplot as plt

    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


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
    files.append(_save_time_plot(fig, ax, out / "exp_roterror.png", "absolute error (deg)",
                                 f"Orientation alignment (Fig. exp_roterror) {label}"))

    fig, ax = plt.subplots(figsize=(8, 4))
    if "position" in phases:
        sel = times >= phases["position"]["start_s"] - 1
        for i, name in enumerate(["X-axis", "Y-axis", "Z-axis (depth)"]):
            ax.plot(times[sel], 1e3 * np.abs(p_C[sel, i]), label=name)
        mark(ax, "position")
        ax.set_ylim(0, 30)
    files.append(_save_time_plot(fig, ax, out / "exp_poserror.png", "absolute error (mm)",
                                 f"Position alignment (Fig. exp_poserror) {label}"))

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
    if logs.servo:
        files.append(plot_servo(logs, summary, out / "servo.png"))
    return files


def plot_servo(logs: RunLogs, summary: dict, path: Path) -> str:
    """The servo mode (issue 13): the errors the servo drives to zero against time, the true tip
    error, the tracker's confidence per object and its re-initialisations; lost and paused
    stretches shaded. Returns the file name."""
    import matplotlib.pyplot as plt

    stamps = np.array(sorted(logs.servo))
    rows = [logs.servo[t] for t in stamps]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
    orientation = np.array([r[0] for r in rows])
    remaining = np.array([r[1] for r in rows])
    axes[0].plot(stamps, orientation, label="orientation error (deg)")
    axes[0].plot(stamps, 1e3 * np.hypot(remaining[:, 0], remaining[:, 1]), label="lateral still to go (mm)")
    axes[0].plot(stamps, 1e3 * np.abs(remaining[:, 2]), label="depth still to go (mm)")
    if len(logs.t) and len(logs.X_WO1_true) and len(logs.X_WO2_true):
        tip = [true_tip_error_in_hole(X1, X2, logs.X_O2Hk, logs.depth_offset)[0]
               for X1, X2 in zip(logs.X_WO1_true, logs.X_WO2_true)]
        axes[0].plot(logs.t, 1e3 * np.array(tip), "k--", lw=0.8, label="true lateral tip error (mm, CAD hole)")
    axes[0].set_yscale("symlog", linthresh=1.0)
    axes[0].set_ylabel("error")
    axes[0].legend(fontsize=8)
    names = {1: "peg", 2: "slab"}
    for k, obj_id in enumerate(sorted({e[0] for r in rows for e in r[2]})):
        per = [next((e for e in r[2] if e[0] == obj_id), None) for r in rows]
        confidence = np.array([e[2] if e else np.nan for e in per])
        reinit = np.array([e[3] if e else np.nan for e in per])
        axes[1].plot(stamps, confidence, label=names.get(obj_id, str(obj_id)))
        axes[2].step(stamps, reinit, where="post", label=names.get(obj_id, str(obj_id)))
        lost = np.array([e is not None and e[1] in ("lost", "uninitialised") for e in per])
        for ax in axes[1:]:
            ax.fill_between(stamps, 0, 1, where=lost, transform=ax.get_xaxis_transform(),
                            color=f"C{k}", alpha=0.12, step="post")
    axes[1].set_ylabel("tracker confidence")
    axes[1].legend(fontsize=8)
    axes[2].set_ylabel("re-initialisations")
    axes[2].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        for span in summary.get("phases", {}).values():
            ax.axvline(span["start_s"], color="0.5", ls=":", lw=1)
    axes[0].set_title(f"Visual servoing [{summary.get('estimator', '?')}]: task time "
                      f"{summary.get('task_time_s') or float('nan'):.1f} s (shaded: object lost or paused)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path.name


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


def plot_move(logs, path: Path) -> None:
    """TCP reference, rigid kinematics of the encoders and the true TCP of a move (MoveLogs)."""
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


def plot_calibration(run, method: str, path: Path) -> None:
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
