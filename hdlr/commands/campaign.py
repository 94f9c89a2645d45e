"""`hdlr campaign`: N cases with the slab moved around the workspace and varied initial TCP
poses; per-case rows and the mean in the format of the paper's Tables 1–3, plus the truth."""

from __future__ import annotations

import copy
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from hdlr.commands.scenario_args import add_scenario_arguments, scenario_from_args
from hdlr.scenario import Scenario


def _initial_view_ok(scenario: Scenario, margin_px: float) -> bool:
    """The slab centre is in the initial view (rigid kinematics; the paper's assumption)."""
    from hdlr.diagrams.scene import transform_from
    from hdlr.kinematics import hiab033_kinematics

    kinematics = hiab033_kinematics()
    if not kinematics.within_limits(np.radians(scenario.crane.initial_joint_angles_deg)):
        return False
    X_BT = kinematics.X_BT(np.radians(scenario.crane.initial_joint_angles_deg))
    objects = scenario.scene.objects
    p_C = X_BT.inverse() @ transform_from(objects.p_WO2, objects.rpy_WO2_deg).translation()
    if p_C[2] <= 0.3:
        return False
    u, v = (scenario.camera.K() @ (p_C / p_C[2]))[:2]
    c = scenario.camera
    return margin_px <= u <= c.width - margin_px and margin_px <= v <= c.height - margin_px


def make_cases(base: Scenario, n: int, seed: int) -> list[Scenario]:
    """N scenarios: the slab placed uniformly within the case ranges (upright, turned about
    world z) and the initial joints perturbed, redrawn until the slab is in the first view."""
    rng = np.random.default_rng(seed)
    c = base.case
    cases = []
    for i in range(n):
        for _ in range(100):
            s = copy.deepcopy(base)
            s.random_seed = int(seed * 1000 + i)
            o = s.scene.objects
            o.p_WO2 = [float(rng.uniform(*c.slab_x_range)), float(rng.uniform(*c.slab_y_range)),
                       float(rng.uniform(*c.slab_z_range))]
            o.rpy_WO2_deg = [o.rpy_WO2_deg[0], o.rpy_WO2_deg[1],
                             o.rpy_WO2_deg[2] + float(rng.uniform(*c.slab_yaw_range_deg))]
            q = np.asarray(base.crane.initial_joint_angles_deg, float)
            q = q + rng.uniform(-1, 1, 6) * np.asarray(c.joint_perturbation_deg, float)
            s.crane.initial_joint_angles_deg = [float(v) for v in q]
            if _initial_view_ok(s, c.view_margin_px):
                break
        else:
            raise ValueError("campaign: could not place the slab in view; widen case ranges")
        cases.append(s)
    return cases


def run_one(args) -> dict:
    """One case in a worker (process or Ray task): its summary, or its error."""
    index, scenario = args
    from hdlr.experiments.positioning import run_case

    start = time.perf_counter()
    try:
        summary, _, _ = run_case(scenario, meshcat=None, progress=False, montage=False)
    except Exception as error:  # one broken case must not sink the campaign
        summary = {"success": False, "phase": "error", "reason": f"{type(error).__name__}: "
                   f"{error}"}
    summary["case"] = index + 1
    summary["worker_wall_s"] = time.perf_counter() - start
    return summary


def run_campaign(cases: list[Scenario], workers: int = 1,
                 ray_address: str | None = None, progress: bool = False) -> list[dict]:
    jobs = list(enumerate(cases))
    if ray_address:
        import ray

        ray.init(address=ray_address, ignore_reinit_error=True)
        remote = ray.remote(run_one)
        rows = ray.get([remote.remote(job) for job in jobs])
    elif workers <= 1:
        rows = []
        for job in jobs:
            rows.append(run_one(job))
            if progress:
                _print_progress(rows, len(jobs))
    else:
        rows = []
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for row in pool.map(run_one, jobs):
                rows.append(row)
                if progress:
                    _print_progress(rows, len(jobs))
    return sorted(rows, key=lambda r: r["case"])


def _print_progress(rows, total):
    r = rows[-1]
    print(f"  case {r['case']}/{total}: {'ok' if r.get('success') else 'FAIL'} "
          f"({r.get('phase')}{': ' + r['reason'] if r.get('reason') else ''}) "
          f"{r.get('worker_wall_s', 0):.0f} s", flush=True)


def _get(row, key, i=None):
    value = row.get(key, math.nan)
    if isinstance(value, dict):
        value = value.get("residual_mean_abs_mm", [math.nan] * 3)
    if i is not None:
        try:
            return float(value[i])
        except (TypeError, IndexError):
            return math.nan
    return float(value) if value is not None else math.nan


COLUMNS = [
    ("T1 X [deg]", "table1_orientation_error_deg", 0),
    ("T1 Y [deg]", "table1_orientation_error_deg", 1),
    ("T1 Z [deg]", "table1_orientation_error_deg", 2),
    ("T2 X [mm]", "table2_calibration", 0),
    ("T2 Y [mm]", "table2_calibration", 1),
    ("T2 Z [mm]", "table2_calibration", 2),
    ("T3 X [mm]", "table3_position_error_mm", 0),
    ("T3 Y [mm]", "table3_position_error_mm", 1),
    ("T3 Z [mm]", "table3_position_error_mm", 2),
    ("true lat [mm]", "true_lateral_error_mm", None),
    ("true depth [mm]", "true_depth_error_mm", None),
    ("true axis [deg]", "true_orientation_error_deg", None),
]
PAPER_MEAN = [1.09, 0.52, 6.02, 0.99, 0.33, 2.05, 1.69, 1.38, 5.87, math.nan, math.nan, math.nan]


def campaign_table(rows: list[dict]) -> tuple[str, dict]:
    """The Markdown table (per case, mean, the paper's mean) and the mean row as a dict."""
    header = "| case | " + " | ".join(c[0] for c in COLUMNS) + " | cmds o/c/p | success |"
    lines = [header, "|" + "---|" * (len(COLUMNS) + 3)]
    values = []
    for r in rows:
        v = [_get(r, key, i) for _, key, i in COLUMNS]
        values.append(v)
        phases = r.get("phases", {})
        cmds = "/".join(str(phases.get(p, {}).get("commands", 0))
                        for p in ("orientation", "calibration", "position"))
        lines.append(f"| {r['case']} | " + " | ".join(f"{x:.2f}" for x in v)
                     + f" | {cmds} | {'yes' if r.get('success') else 'NO: ' + str(r.get('reason') or r.get('phase'))} |")
    mean = np.nanmean(np.array(values), axis=0) if values else np.full(len(COLUMNS), math.nan)
    successes = sum(bool(r.get("success")) for r in rows)
    lines.append("| **mean** | " + " | ".join(f"**{x:.2f}**" for x in mean)
                 + f" | | **{successes}/{len(rows)}** |")
    lines.append("| paper | " + " | ".join("" if math.isnan(x) else f"{x:.2f}"
                                           for x in PAPER_MEAN) + " | | 10/10 |")
    mean_row = {c[0]: float(x) for c, x in zip(COLUMNS, mean)}
    mean_row["success"] = f"{successes}/{len(rows)}"
    return "\n".join(lines), mean_row


def campaign_command(args) -> int:
    base = scenario_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cases = make_cases(base, args.cases, args.seed)
    start = time.perf_counter()
    rows = run_campaign(cases, args.workers, args.ray_address, progress=not args.quiet)
    wall = time.perf_counter() - start
    table, mean = campaign_table(rows)
    estimators = sorted({str(r.get("estimator", "?")) for r in rows})
    odometry = base.perception.odometry
    (out / "cases.json").write_text(json.dumps(rows, indent=2, default=float) + "\n")
    (out / "summary.json").write_text(json.dumps(
        {"cases": len(rows), "seed": args.seed, "estimator": estimators, "odometry": odometry,
         "mean": mean,
         "wall_time_s": wall}, indent=2) + "\n")
    note = ("ORACLE estimator: ground truth + configured noise, not a perception result. "
            if "oracle" in estimators else "")
    if odometry == "oracle":
        note += "ORACLE odometry: true camera pose + noise, not visual odometry. "

    (out / "table.md").write_text(
        f"# hdlr campaign: {len(rows)} cases, seed {args.seed}, estimator "
        f"{', '.join(estimators)}, odometry {odometry}\n\n{note}T1 = the paper's Table 1 (|Euler XYZ| orientation "
        "error, last 5 s), T2 = Table 2 (calibration matching residual, mean), T3 = Table 3 "
        "(|position error| in the camera frame, last 5 s); true = peg tip to hole centre in the "
        "hole frame and peg axis to hole normal, from the simulator.\n\n" + table + "\n")
    print(table)
    print(f"{mean['success']} succeeded, estimator {', '.join(estimators)}, odometry {odometry}; wrote "
          f"{out / 'table.md'}, {out / 'cases.json'} ({wall:.0f} s)")
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser("campaign", help="N vision-based positioning cases: tables")
    parser.add_argument("--cases", type=int, default=10, help="number of cases (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="campaign seed")
    parser.add_argument("--out", required=True, help="output folder")
    add_scenario_arguments(parser, task=True)
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    parser.add_argument("--ray-address", default=None, help="run the cases as Ray tasks there")
    parser.add_argument("--quiet", action="store_true")
    parser.set_defaults(func=campaign_command)
