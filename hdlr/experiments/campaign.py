"""A campaign (`hdlr campaign`): N vision-based positioning cases with the slab moved around the
workspace and varied initial joint angles; per-case rows and the mean in the format of the
paper's Tables 1-3, plus the truth from the simulator.

The cases run through the job pool (hdlr.experiments.job_pool: here, in local processes or on a
Ray cluster); each case's summary is written to `out/cases/case_NNN.json` the moment it finishes,
so a campaign that stops midway keeps every case it finished. `cases.json`, `summary.json` and
`table.md` follow at the end.
"""

from __future__ import annotations

import copy
import json
import math
import time
import warnings
from pathlib import Path

import numpy as np

from hdlr.experiments.job_pool import run_jobs
from hdlr.experiments.positioning import run_case
from hdlr.scenario import Scenario

CASES_DIR = "cases"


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


def run_one(case: int, scenario: Scenario) -> dict:
    """One case (a job of the pool, in any worker): its summary."""
    start = time.perf_counter()
    summary, _, _ = run_case(scenario, meshcat=None, progress=False, montage=False)
    summary["case"] = case
    summary["worker_wall_s"] = time.perf_counter() - start
    return summary


def case_file(out: Path, case: int) -> Path:
    return Path(out) / CASES_DIR / f"case_{case:03d}.json"


def _write_json(path: Path, data) -> None:
    """Written beside, then renamed into place: a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=float) + "\n")
    tmp.replace(path)


def run_campaign(cases: list[Scenario], out=None, workers: int = 1, ray_address: str | None = None,
                 progress: bool = False) -> list[dict]:
    """Runs the cases (numbered from 1) and returns their summaries in case order. A case that
    raises, or whose worker dies, is tried once more; one that fails again gets a row with
    phase "error" and the error as its reason. With `out`, each row is written to
    out/cases/case_NNN.json as soon as its case finishes."""
    if out is not None:
        (Path(out) / CASES_DIR).mkdir(parents=True, exist_ok=True)
    rows = []
    jobs = {k: (k, scenario) for k, scenario in enumerate(cases, start=1)}
    for result in run_jobs(run_one, jobs, workers=workers, ray_address=ray_address, attempts=2):
        if result.ok:
            row = result.value
        else:
            row = {"case": result.key, "success": False, "phase": "error", "reason": result.error}
        if result.attempts > 1:
            row["attempts"] = result.attempts
        if out is not None:
            _write_json(case_file(out, result.key), row)
        rows.append(row)
        if progress:
            _print_progress(row, len(cases))
    return sorted(rows, key=lambda r: r["case"])


def _print_progress(r: dict, total: int) -> None:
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
        outcome = "yes" if r.get("success") else "NO: " + str(r.get("reason") or r.get("phase"))
        lines.append(f"| {r['case']} | " + " | ".join(f"{x:.2f}" for x in v) + f" | {cmds} | {outcome} |")
    with warnings.catch_warnings():  # a column no case has a value for is NaN in the mean: no warning
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(np.array(values), axis=0) if values else np.full(len(COLUMNS), math.nan)
    successes = sum(bool(r.get("success")) for r in rows)
    lines.append("| **mean** | " + " | ".join(f"**{x:.2f}**" for x in mean)
                 + f" | | **{successes}/{len(rows)}** |")
    lines.append("| paper | " + " | ".join("" if math.isnan(x) else f"{x:.2f}"
                                           for x in PAPER_MEAN) + " | | 10/10 |")
    mean_row = {c[0]: float(x) for c, x in zip(COLUMNS, mean)}
    mean_row["success"] = f"{successes}/{len(rows)}"
    return "\n".join(lines), mean_row


def campaign(base: Scenario, cases: int, seed: int, out, workers: int = 2, ray_address: str | None = None,
             progress: bool = True, overwrite: bool = False) -> tuple[list[dict], str, dict]:
    """`hdlr campaign`: makes and runs the cases, writes cases/case_NNN.json as each finishes,
    then cases.json, summary.json and table.md; returns (rows, table, mean row).

    Refuses an `out` that holds the cases of an earlier campaign unless `overwrite` (finished
    cases are never overwritten by accident)."""
    out = Path(out)
    earlier = sorted((out / CASES_DIR).glob("case_*.json")) if (out / CASES_DIR).is_dir() else []
    if earlier and not overwrite:
        raise ValueError(f"campaign: {out / CASES_DIR} holds {len(earlier)} cases of an earlier campaign; "
                         "choose another --out or pass --overwrite")
    for path in earlier:
        path.unlink()
    out.mkdir(parents=True, exist_ok=True)
    scenarios = make_cases(base, cases, seed)
    start = time.perf_counter()
    rows = run_campaign(scenarios, out, workers, ray_address, progress=progress)
    wall = time.perf_counter() - start
    table, mean = campaign_table(rows)
    estimators = sorted({str(r.get("estimator", "?")) for r in rows})
    odometry = base.perception.odometry
    _write_json(out / "cases.json", rows)
    _write_json(out / "summary.json", {"cases": len(rows), "seed": seed, "estimator": estimators,
                                       "odometry": odometry, "mean": mean, "wall_time_s": wall})
    note = ("ORACLE estimator: ground truth + configured noise, not a perception result. "
            if "oracle" in estimators else "")
    if odometry == "oracle":
        note += "ORACLE odometry: true camera pose + noise, not visual odometry. "
    (out / "table.md").write_text(
        f"# hdlr campaign: {len(rows)} cases, seed {seed}, estimator "
        f"{', '.join(estimators)}, odometry {odometry}\n\n{note}T1 = the paper's Table 1 (|Euler XYZ| orientation "
        "error, last 5 s), T2 = Table 2 (calibration matching residual, mean), T3 = Table 3 "
        "(|position error| in the camera frame, last 5 s); true = peg tip to hole centre in the "
        "hole frame and peg axis to hole normal, from the simulator.\n\n" + table + "\n")
    return rows, table, mean
