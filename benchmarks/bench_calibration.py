"""Accuracy and time of each calibration method over 20 seeds.

Synthetic recordings (default): writes benchmarks/results/bench_calibration.json. Run:
    .venv/bin/python benchmarks/bench_calibration.py [--seeds 20]
Simulated (`--simulated`): the whole `hdlr calibrate` case per seed (flexible crane, rendered
640x480 odometry at 30 Hz, every method on the same recording), each seed with its own start
configuration, peg mount and encoder noise; writes bench_calibration_simulated.json after every
seed, so a partial run keeps what it has. About 1.5–3 min per seed on 2 CPU cores:
    .venv/bin/python benchmarks/bench_calibration.py --simulated [--seeds 20] \
        [--segment-durations 2 4]
"""

import argparse
import dataclasses
import json
import math
import pathlib
import platform
import time

import numpy as np

from hdlr.calibration.config import CalibrationConfig
from hdlr.calibration.matching import METHODS, calibrate
from hdlr.calibration.synthetic import SyntheticCalibrationConfig, make_synthetic_case
from hdlr.kinematics import rotation_angle

SCENARIOS = {
    # Realistic VO noise (0.3 mm, 0.05°), 2° mounting error, 0.5° bending.
    "nominal": SyntheticCalibrationConfig(),
    # The robustness floor: 30 ms clock offset, 5 % dropped, 2 % outlier VO frames.
    "robust": SyntheticCalibrationConfig(time_offset=0.03, dropped_fraction=0.05,
                                         outlier_fraction=0.02),
    # Harder: 0.3 s VO latency (the paper's perception latency), 10 % dropped, 5 % outliers,
    # 5° mounting error.
    "hard": SyntheticCalibrationConfig(time_offset=0.3, dropped_fraction=0.10,
                                       outlier_fraction=0.05, mount_rotation=math.radians(5.0)),
    # A 15° mounting error: the coarse alignment leaves ~2.6 cm at the path's far end.
    "large_mount": SyntheticCalibrationConfig(mount_rotation=math.radians(15.0),
                                              time_offset=0.03, dropped_fraction=0.05,
                                              outlier_fraction=0.02),
    # Reach-dependent bending 0.1°/m on a 3 m lever: a shear no rigid transform can absorb.
    "bending_gradient": SyntheticCalibrationConfig(bending_rate=math.radians(0.1)),
}


def run(seeds: int) -> dict:
    config = CalibrationConfig()
    rows = {}
    for scenario_name, scenario in SCENARIOS.items():
        for method in METHODS:
            rotation, rotation_true, position, residual, times, successes = [], [], [], [], [], 0
            for seed in range(seeds):
                case = make_synthetic_case(np.random.default_rng(seed), scenario)
                result = calibrate(case.vo, case.tcp, config, method)
                successes += result.success
                rotation.append(math.degrees(rotation_angle(result.R_BC, case.X_BC0_kinematic.rotation())))
                rotation_true.append(math.degrees(rotation_angle(result.R_BC, case.X_BC0_true.rotation())))
                position.append(1e3 * np.linalg.norm(
                    result.X_BC0.translation() - case.X_BC0_kinematic.translation()))
                residual.append(1e3 * result.residual_mean_abs)
                times.append(result.matching_time_ms)
            rows[f"{scenario_name}/{method}"] = {
                "scenario": scenario_name, "method": method, "seeds": seeds,
                "success_rate": successes / seeds,
                "camera_rotation_error_deg_mean": float(np.mean(rotation)),
                "camera_rotation_error_deg_max": float(np.max(rotation)),
                "rotation_error_vs_true_R_BC_deg_mean": float(np.mean(rotation_true)),
                "position_error_mm_mean": float(np.mean(position)),
                "residual_mean_abs_mm_xyz": np.mean(residual, axis=0).tolist(),
                "matching_time_ms_median": float(np.median(times)),
                "matching_time_ms_max": float(np.max(times)),
            }
    return {"scenarios": {k: dataclasses.asdict(v) for k, v in SCENARIOS.items()},
            "machine": platform.processor() or platform.machine(),
            "date": time.strftime("%Y-%m-%d"), "results": rows}


# Per-seed spread of the simulated start configuration around the scenario's (deg): slew, lift,
# tilt, wrist roll, wrist pitch, tool roll. Small: the path runs after the orientation
# alignment, with the camera facing the slab.
START_SPREAD_DEG = [5.0, 2.0, 2.0, 3.0, 3.0, 5.0]


def simulated_scenario(seed: int, segment_durations: list[float]):
    """The default scenario with this seed's start configuration, mount offset and noise."""
    from hdlr.scenario import load_scenario

    scenario = load_scenario()
    rng = np.random.default_rng([seed, 5])
    q = np.asarray(scenario.crane.initial_joint_angles_deg) + rng.uniform(-1, 1, 6) * np.asarray(
        START_SPREAD_DEG)
    path = dataclasses.replace(scenario.calibration.path, segment_durations=segment_durations)
    return dataclasses.replace(
        scenario, random_seed=seed,
        crane=dataclasses.replace(scenario.crane, initial_joint_angles_deg=q.tolist()),
        calibration=dataclasses.replace(scenario.calibration, path=path))


def run_simulated(seeds: int, segment_durations: list[float], out: pathlib.Path) -> dict:
    from hdlr.experiments.calibration import run_calibration

    report = {"mode": "simulated", "segment_durations_s": segment_durations,
              "start_spread_deg": START_SPREAD_DEG,
              "machine": platform.processor() or platform.machine(),
              "date": time.strftime("%Y-%m-%d"), "seeds": [], "results": {}}
    for seed in range(seeds):
        start = time.perf_counter()
        summary, _ = run_calibration(simulated_scenario(seed, segment_durations))
        summary["seed"] = seed
        report["seeds"].append(summary)
        report["results"] = aggregate_simulated(report["seeds"])
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2))
        main_method = summary.get("methods", {}).get("hybrid_mixture", {})
        print(f"seed {seed}: calibrated={summary['calibrated']} "
              f"rot={main_method.get('camera_rotation_error_deg', float('nan')):.3f} deg "
              f"vo drift={summary.get('vo_drift_mm', float('nan')):.2f} mm "
              f"({time.perf_counter() - start:.0f} s)", flush=True)
    return report


def aggregate_simulated(seeds: list[dict]) -> dict:
    rows = {}
    methods = sorted({m for s in seeds for m in s.get("methods", {})})
    for method in methods:
        runs = [s["methods"][method] for s in seeds if method in s.get("methods", {})]
        done = [r for r in runs if "camera_rotation_error_deg" in r]
        if not done:
            rows[method] = {"seeds": len(runs), "success_rate": 0.0}
            continue
        rotation = [r["camera_rotation_error_deg"] for r in done]
        rows[method] = {
            "seeds": len(runs),
            "success_rate": sum(r["success"] for r in runs) / len(runs),
            "camera_rotation_error_deg_mean": float(np.mean(rotation)),
            "camera_rotation_error_deg_max": float(np.max(rotation)),
            "rotation_error_vs_true_X_BC_deg_mean": float(np.mean(
                [r["camera_rotation_error_vs_true_X_BC_deg"] for r in done])),
            "table2_mean_abs_mm_xyz": np.mean([r["table2_mean_abs_mm"] for r in done],
                                              axis=0).tolist(),
            "table2_max_abs_mm_xyz": np.max([r["table2_max_abs_mm"] for r in done],
                                            axis=0).tolist(),
            "matching_time_ms_median": float(np.median([r["matching_time_ms"] for r in done])),
            "matching_time_ms_max": float(np.max([r["matching_time_ms"] for r in done])),
        }
    drift = [s["vo_drift_mm"] for s in seeds if "vo_drift_mm" in s]
    rows["visual_odometry"] = {
        "seeds": len(seeds),
        "vo_drift_mm_mean": float(np.mean(drift)) if drift else float("nan"),
        "vo_drift_mm_max": float(np.max(drift)) if drift else float("nan"),
        "vo_failures_total": int(sum(s.get("vo_failures", 0) for s in seeds)),
        "wall_time_s_median": float(np.median([s["wall_time_s"] for s in seeds])),
    }
    return rows


def print_simulated(report: dict) -> None:
    header = (f"{'method':15s} {'ok':>5s} {'rot° mean':>9s} {'rot° max':>9s} {'vs X_BC°':>8s} "
              f"{'mean |e| x/y/z mm':>19s} {'max |e| x/y/z mm':>19s} {'ms med':>7s}")
    print(header)
    print("-" * len(header))
    for method, row in report["results"].items():
        if method == "visual_odometry" or "camera_rotation_error_deg_mean" not in row:
            continue
        mean = "/".join(f"{v:.2f}" for v in row["table2_mean_abs_mm_xyz"])
        peak = "/".join(f"{v:.2f}" for v in row["table2_max_abs_mm_xyz"])
        print(f"{method:15s} {row['success_rate']:5.2f} {row['camera_rotation_error_deg_mean']:9.3f}"
              f" {row['camera_rotation_error_deg_max']:9.3f} "
              f"{row['rotation_error_vs_true_X_BC_deg_mean']:8.3f} {mean:>19s} {peak:>19s} "
              f"{row['matching_time_ms_median']:7.1f}")
    vo = report["results"]["visual_odometry"]
    print(f"visual odometry: drift {vo['vo_drift_mm_mean']:.2f} mm mean, "
          f"{vo['vo_drift_mm_max']:.2f} mm max, {vo['vo_failures_total']} failed frames; "
          f"{vo['wall_time_s_median']:.0f} s wall per seed")


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--simulated", action="store_true",
                        help="run the simulated calibration case per seed instead")
    parser.add_argument("--segment-durations", type=float, nargs="+", default=[2.0, 4.0],
                        help="least time [s] per path segment in --simulated mode")
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args()
    results = pathlib.Path(__file__).parent / "results"
    if args.simulated:
        out = args.out or results / "bench_calibration_simulated.json"
        report = run_simulated(args.seeds, args.segment_durations, out)
        print_simulated(report)
        print(f"wrote {out}")
        return
    args.out = args.out or results / "bench_calibration.json"
    report = run(args.seeds)
    report = run(args.seeds)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    header = (f"{'scenario':17s} {'method':15s} {'ok':>5s} {'rot° mean':>9s} {'rot° max':>9s} "
              f"{'vs R_BC°':>8s} {'pos mm':>7s} {'residual x/y/z mm':>19s} {'ms med':>7s} "
              f"{'ms max':>7s}")
    print(header)
    print("-" * len(header))
    for row in report["results"].values():
        residual = "/".join(f"{v:.2f}" for v in row["residual_mean_abs_mm_xyz"])
        print(f"{row['scenario']:17s} {row['method']:15s} {row['success_rate']:5.2f} "
              f"{row['camera_rotation_error_deg_mean']:9.3f} "
              f"{row['camera_rotation_error_deg_max']:9.3f} "
              f"{row['rotation_error_vs_true_R_BC_deg_mean']:8.3f} "
              f"{row['position_error_mm_mean']:7.2f} {residual:>19s} "
              f"{row['matching_time_ms_median']:7.1f} {row['matching_time_ms_max']:7.1f}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
