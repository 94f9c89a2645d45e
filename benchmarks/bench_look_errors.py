"""Per-look perception errors in the closed loop, per object: what the estimator tells the
sequencer against the truth, look by look.

One case of `hdlr run` (hdlr.experiments.positioning.run_case, no montage, no replay) with an
observer that records the true camera (X_WB · X_BT_true · X_TC_true, the mounting error included),
peg and slab poses at every step. Each raw estimate the consistency checker passed is then graded
against the truth at its image time, in the camera frame:
- the peg's axis direction error and the slab's normal direction error (deg), and the error of the
  angle between them, which is what the orientation phase aligns (its estimate minus the truth);
- the translation error of each object along camera x / y / z (mm);
- the eq:psm4 position error's lateral error in the hole frame, estimated minus true (mm).
Each row also keeps the checker's reasons (`peg_reason`, `slab_reason`) and, for an estimate it
rejected, that pose's camera-frame translation and axis errors (`*_rejected_t_mm`, `*_rejected_axis_deg`).
Estimates are grouped by phase and by whether the camera stood still (the looks the
look-then-move sequencer uses) or moved. Truth is read here, on the evaluation side only.

    .venv/bin/python benchmarks/bench_look_errors.py --out benchmarks/results/look_errors/NAME.json \
        [--scenario-text YAML]... [--campaign-case SEED:CASE]

`--campaign-case 7:1` runs case 1 of `hdlr campaign --seed 7` (the same scenario, from
hdlr.experiments.campaign.make_cases on the scenario given), to look into a campaign's failure.

Writes the JSON (per-estimate rows and per-phase medians) and prints the medians.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform

from hdlr import alignment
from hdlr.diagrams.crane_station import BASE_BODY
from hdlr.experiments.metrics import true_camera_mount, true_poses
from hdlr.experiments.positioning import run_case
from hdlr.kinematics import direction_angle
from hdlr.scenario import load_scenario

STILL_MM = 0.5  # the camera moved less than this (mm) over the 0.2 s around the image: still


class TruthRecorder:
    """`on_build` + `observer` of run_case: the true X_WC, X_WO1, X_WO2 at every step."""

    def __init__(self):
        self.pipeline = self.base = None
        self.t, self.X_WC, self.X_WO1, self.X_WO2, self.phase = [], [], [], [], []

    def bind(self, pipeline):
        self.pipeline = pipeline
        self.base = pipeline.vision.control.station.plant.GetBodyByName(BASE_BODY)

    def __call__(self, context, status):
        station = self.pipeline.vision.control.station
        plant = station.plant
        plant_context = plant.GetMyContextFromRoot(context)
        X_WB = plant.EvalBodyPoseInWorld(plant_context, self.base)
        X_BT = station.tcp_probe.X_AF_output.Eval(station.tcp_probe.GetMyContextFromRoot(context))
        X_WC = X_WB @ RigidTransform(X_BT) @ true_camera_mount(self.pipeline.vision)
        X_WO1, X_WO2 = true_poses(self.pipeline, context)
        self.t.append(context.get_time())
        self.X_WC.append(RigidTransform(X_WC))
        self.X_WO1.append(RigidTransform(X_WO1))
        self.X_WO2.append(RigidTransform(X_WO2))
        self.phase.append("done" if status.finished else status.phase)

    def at(self, stamp: float) -> int:
        i = bisect.bisect_left(self.t, stamp)
        if i >= len(self.t):
            return len(self.t) - 1
        if i > 0 and stamp - self.t[i - 1] < self.t[i] - stamp:
            return i - 1
        return i


def _axis_deg(a, b) -> float:
    return math.degrees(direction_angle(np.asarray(a), np.asarray(b)))


def grade(truth: TruthRecorder, logs) -> list[dict]:
    rows = []
    X_O2Hk, z_o = logs.X_O2Hk, logs.depth_offset
    for stamp in sorted(logs.raw):
        X1, X2 = logs.raw[stamp][:2]
        reasons = logs.raw[stamp][2]
        R1, R2 = logs.rejected.get(stamp, (None, None))
        i = truth.at(stamp)
        j0, j1 = truth.at(stamp - 0.1), truth.at(stamp + 0.1)
        moved_mm = 1e3 * np.linalg.norm(truth.X_WC[j1].translation() - truth.X_WC[j0].translation())
        X_CW = truth.X_WC[i].inverse()
        T1, T2 = X_CW @ truth.X_WO1[i], X_CW @ truth.X_WO2[i]
        row = {"stamp": float(stamp), "phase": truth.phase[i], "still": bool(moved_mm < STILL_MM),
               "camera_moved_mm": float(moved_mm)}
        if X1 is not None:
            row["peg_axis_deg"] = _axis_deg(X1.rotation().matrix()[:, 2], T1.rotation().matrix()[:, 2])
            row["peg_t_mm"] = [float(v) for v in 1e3 * (X1.translation() - T1.translation())]
        if X2 is not None:
            row["slab_normal_deg"] = _axis_deg(X2.rotation().matrix()[:, 2], T2.rotation().matrix()[:, 2])
            row["slab_t_mm"] = [float(v) for v in 1e3 * (X2.translation() - T2.translation())]
        for name, X, T, why in (("peg", R1, T1, reasons[0]), ("slab", R2, T2, reasons[1])):
            if why:
                row[f"{name}_reason"] = why
            if X is not None:  # what the checker refused, graded like the rest
                row[f"{name}_rejected_t_mm"] = [float(v) for v in 1e3 * (X.translation() - T.translation())]
                row[f"{name}_rejected_axis_deg"] = _axis_deg(X.rotation().matrix()[:, 2], T.rotation().matrix()[:, 2])
        if X1 is not None and X2 is not None:
            est = alignment.axis_angle_deg(X1.rotation(), X2.rotation())
            true = alignment.axis_angle_deg(T1.rotation(), T2.rotation())
            row["relative_axis_est_deg"], row["relative_axis_true_deg"] = est, true
            # The orientation command turns by the estimated swing: how far that swing is from
            # the true one (deg), the error the next look starts from.
            R_est = alignment.symmetric_rotation_difference(X1.rotation(), X2.rotation())
            R_true = alignment.symmetric_rotation_difference(T1.rotation(), T2.rotation())
            row["swing_error_deg"] = math.degrees((R_est.inverse() @ R_true).ToAngleAxis().angle())
            p_est = alignment.error_in_hole_frame(X2, X_O2Hk, alignment.position_error_C(X1, X2, X_O2Hk, z_o))
            p_true = alignment.error_in_hole_frame(T2, X_O2Hk, alignment.position_error_C(T1, T2, X_O2Hk, z_o))
            row["hole_error_est_mm"] = [float(v) for v in 1e3 * p_est]
            row["hole_error_true_mm"] = [float(v) for v in 1e3 * p_true]
            row["lateral_misjudged_mm"] = float(1e3 * np.hypot(*(p_est - p_true)[:2]))
        rows.append(row)
    return rows


def medians(rows: list[dict]) -> dict:
    out = {}
    for phase in ("orientation", "calibration", "position", "done"):
        for still in (True, False):
            group = [r for r in rows if r["phase"] == phase and r["still"] == still]
            if not group:
                continue
            entry = {"estimates": len(group)}
            for key in ("peg_axis_deg", "slab_normal_deg", "swing_error_deg", "lateral_misjudged_mm"):
                values = [r[key] for r in group if key in r]
                if values:
                    entry[key] = {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}
            for key in ("peg_t_mm", "slab_t_mm"):
                values = np.array([r[key] for r in group if key in r])
                if len(values):
                    entry[key + "_median_xyz"] = [float(v) for v in np.median(values, axis=0)]
                    entry[key + "_median_abs_xyz"] = [float(v) for v in np.median(np.abs(values), axis=0)]
            out[f"{phase}/{'still' if still else 'moving'}"] = entry
    return out


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="JSON to write")
    parser.add_argument("--scenario", type=Path, default=None, help="scenario YAML (default: the default case)")
    parser.add_argument("--scenario-text", action="append", default=[], help="YAML overrides (repeatable)")
    parser.add_argument("--campaign-case", default=None, metavar="SEED:CASE",
                        help="case CASE (numbered from 1, as in cases.json) of a campaign with seed SEED "
                             "instead of the scenario itself")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario, data=args.scenario_text)
    if args.campaign_case:
        from hdlr.experiments.campaign import make_cases

        seed, case = (int(v) for v in args.campaign_case.split(":"))
        if case < 1:
            parser.error(f"--campaign-case: cases are numbered from 1, got {case}")
        scenario = make_cases(scenario, case, seed)[case - 1]
    truth = TruthRecorder()
    start = time.perf_counter()
    summary, logs, _ = run_case(scenario, montage=False, observer=truth, on_build=truth.bind)
    rows = grade(truth, logs)
    result = {
        "scenario_text": args.scenario_text, "campaign_case": args.campaign_case,
        "scenario_seed": scenario.random_seed,
        "sensing": summary.get("sensing"), "mode": summary.get("mode"),
        "outcome": summary.get("outcome"), "reason": summary.get("reason"),
        "true_lateral_error_mm": summary.get("true_lateral_error_mm"),
        "true_orientation_error_deg": summary.get("true_orientation_error_deg"),
        "phases": summary.get("phases"), "wall_s": time.perf_counter() - start,
        "medians": medians(rows), "estimates": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in ("outcome", "reason", "true_lateral_error_mm", "medians")}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
