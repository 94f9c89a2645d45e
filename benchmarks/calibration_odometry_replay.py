"""Record the odometry stream of one simulated calibration, then replay odometry backends on it.

`record` runs `hdlr calibrate`'s simulation once (or, with `--campaign-case SEED:CASE`, one case of
`hdlr campaign --seed SEED` in the closed loop up to the end of its calibration path) and keeps what
the VisualOdometry system saw
(colour, depth, capture time), the K and tool mask it used, the encoder TCP trajectory the
calibrator recorded and, for the evaluation only, the true camera poses at each frame.
`replay` runs odometry backends on a recording offline and reports, per backend, the drift, the
trajectory's shape against the true camera path (per-segment length and direction) and the
calibration's camera rotation error, the same quantity `hdlr calibrate` reports.

    python benchmarks/calibration_odometry_replay.py record --seed 0 --out /tmp/rec0.npz
    python benchmarks/calibration_odometry_replay.py record --campaign-case 709:16 --out /tmp/rec709_16.npz
    python benchmarks/calibration_odometry_replay.py replay /tmp/rec0.npz \
        --variant '{backend: opencv}' --variant '{backend: features}' --json out.json
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import time

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.math import RotationMatrix


class _LoopDone(Exception):
    pass


@contextlib.contextmanager
def _recording_odometry():
    """Within: VisualOdometry keeps each frame it tracks; yields (frames, meta)."""
    from hdlr.systems import visual_odometry

    frames, meta = {"t": [], "color": [], "depth": []}, {}
    original = visual_odometry.VisualOdometry._update

    def _update(self, context, state):
        current = context.get_abstract_state(int(self._state)).get_value()
        original(self, context, state)
        after = state.get_mutable_abstract_state(int(self._state)).get_value()
        if after.status.enabled and after.odometry.num_frames > 0 and after.odometry is not current.odometry:
            frames["t"].append(context.get_time())
            frames["color"].append(np.array(self.color_image_input.Eval(context).data[:, :, :3]))
            frames["depth"].append(np.array(self.depth_image_32f_input.Eval(context).data[:, :, 0]))
            meta["K"], meta["mask"], meta["clock_offset"] = self._K, self._valid_mask, self._clock_offset

    visual_odometry.VisualOdometry._update = _update
    try:
        yield frames, meta
    finally:
        visual_odometry.VisualOdometry._update = original


def _save(out: str, frames: dict, meta: dict, X_BC_true: list, tcp, X_kin, summary: dict) -> None:
    np.savez(out, t=np.array(frames["t"]), color=np.array(frames["color"]), depth=np.array(frames["depth"]),
             K=meta["K"], mask=meta["mask"], clock_offset=meta["clock_offset"],
             X_BC_true=np.array([X.GetAsMatrix4() for X in X_BC_true]),
             tcp_t=tcp.times, tcp_R=tcp.R, tcp_p=tcp.p,
             R_BC_kinematic=X_kin.rotation().matrix(), summary=json.dumps(summary))


def record_loop(campaign_case: str, out: str, extra: list[str]) -> None:
    """The closed loop's calibration path of one campaign case (truth: evaluation side only)."""
    from pydrake.math import RigidTransform

    from hdlr.calibration.matching import kinematic_camera_pose
    from hdlr.experiments.campaign import make_cases
    from hdlr.experiments.metrics import true_camera_mount
    from hdlr.experiments.positioning import run_case
    from hdlr.kinematics import rotation_angle
    from hdlr.scenario import load_scenario

    seed, case = (int(v) for v in campaign_case.split(":"))
    scenario = make_cases(load_scenario(None, data=extra), case, seed)[case - 1]
    truth, found = {"t": [], "X_BT": []}, {}

    def bind(pipeline):
        found["pipeline"] = pipeline

    def observe(context, status):
        pipeline = found["pipeline"]
        probe = pipeline.vision.control.station.tcp_probe
        truth["t"].append(context.get_time())
        truth["X_BT"].append(np.array(probe.X_AF_output.Eval(probe.GetMyContextFromRoot(context))
                                      .GetAsMatrix4()))
        if status.phase == "calibration" and "start" not in found:
            found["start"] = context.get_time()
        if "start" in found and (status.phase != "calibration" or status.finished):
            calibrator = pipeline.calibrator
            found["outcome"] = calibrator.calibration_output.Eval(calibrator.GetMyContextFromRoot(context))
            found["X_TC"] = true_camera_mount(pipeline.vision)
            raise _LoopDone

    with _recording_odometry() as (frames, meta):
        try:
            run_case(scenario, montage=False, observer=observe, on_build=bind)
        except _LoopDone:
            pass
    if "outcome" not in found:
        raise SystemExit(f"case {campaign_case} ended before its calibration path")
    outcome, X_TC = found["outcome"], found["X_TC"]
    truth_t = np.array(truth["t"])

    def X_BT_true(stamp):
        return RigidTransform(truth["X_BT"][int(np.argmin(np.abs(truth_t - stamp)))])

    X_BC_true = [X_BT_true(tk) @ X_TC for tk in frames["t"]]
    start = found["start"]
    tcp = outcome.tcp
    k0 = int(np.argmin(np.abs(tcp.times - start)))
    X_BT0_measured = RigidTransform(RotationMatrix(tcp.R[k0]), tcp.p[k0])
    X_kin = kinematic_camera_pose(X_BT0_measured, X_BT_true(start), X_BT_true(start) @ X_TC)
    summary = {"campaign_case": campaign_case, "calibration_start_s": start,
               "loop_camera_rotation_error_deg": math.degrees(rotation_angle(
                   X_kin.rotation(), outcome.result.R_BC)) if outcome.calibrated else None}
    _save(out, frames, meta, X_BC_true, tcp, X_kin, summary)
    print(f"case {campaign_case}: {len(frames['t'])} frames, {summary}")


def record(seed: int, sensing: str, out: str, extra: list[str]) -> None:
    from hdlr.calibration.matching import kinematic_camera_pose
    from hdlr.experiments import calibration as experiment
    from hdlr.experiments.loggers import pose_from_vector
    from hdlr.scenario import load_scenario

    scenario = load_scenario(None, data=[f"{{random_seed: {seed}}}", f"{{sensing: {{preset: {sensing}}}}}", *extra])
    with _recording_odometry() as (frames, meta):
        summary, run = experiment.run_calibration(scenario, progress=False)
    X_BC_true = [pose_from_vector(run.X_BT_true[int(np.argmin(np.abs(run.log_times - tk)))]) @ run.X_TC_true
                 for tk in frames["t"]]
    X_BT0_true, X_BT0_measured = experiment._truth_at(run, run.outcome.vo.times[0])
    X_kin = kinematic_camera_pose(X_BT0_measured, X_BT0_true, X_BT0_true @ run.X_TC_true)
    _save(out, frames, meta, X_BC_true, run.outcome.tcp, X_kin, summary)
    print(f"seed {seed}: {len(frames['t'])} frames, rot {summary.get('camera_rotation_error_deg')}")


def _segments(times, tcp_t, tcp_p, count: int = 3):
    """Frame indices (start, end) of the `count` longest rests (encoder speed under 5 mm/s), in
    time order."""
    v = np.linalg.norm(np.gradient(tcp_p, tcp_t, axis=0), axis=1)
    moving = np.interp(times, tcp_t, (v > 5e-3).astype(float)) > 0.5
    rests, k = [], 0
    while k < len(moving):
        if not moving[k]:
            j = k
            while j < len(moving) and not moving[j]:
                j += 1
            rests.append((k, j))
            k = j
        else:
            k += 1
    return sorted(sorted(rests, key=lambda r: r[0] - r[1])[:count])


def shape_report(X_C0C_vo: np.ndarray, X_C0C_true: np.ndarray, rests) -> dict:
    """Per segment (rest to rest): true length, VO/true length ratio, angle between directions."""
    rows = []
    for (a0, a1), (b0, b1) in zip(rests[:-1], rests[1:]):
        d_true = X_C0C_true[b0:b1].mean(axis=0) - X_C0C_true[a0:a1].mean(axis=0)
        d_vo = X_C0C_vo[b0:b1].mean(axis=0) - X_C0C_vo[a0:a1].mean(axis=0)
        cosine = d_true @ d_vo / (np.linalg.norm(d_true) * np.linalg.norm(d_vo))
        rows.append({"true_mm": (1e3 * d_true).round(2).tolist(), "vo_mm": (1e3 * d_vo).round(2).tolist(),
                     "length_ratio": float(np.linalg.norm(d_vo) / np.linalg.norm(d_true)),
                     "direction_error_deg": math.degrees(math.acos(min(1.0, cosine)))})
    jitter = []
    for a, b in rests:
        deviation = (X_C0C_vo[a:b] - X_C0C_vo[a:b].mean(0)) - (X_C0C_true[a:b] - X_C0C_true[a:b].mean(0))
        jitter.append(float(1e3 * np.linalg.norm(deviation, axis=1).mean()))
    return {"segments": rows, "rest_jitter_mm": jitter}


def rest_direction_rotation(vo, tcp, rests, frame_times) -> np.ndarray:
    """R_BC from the rest-to-rest displacements alone (the later half of each rest, averaged):
    Kabsch on the displacement vectors and their cross product."""
    def rest_means(times, p, windows):
        means = []
        for a, b in windows:
            t0, t1 = frame_times[a + (b - a) // 2], frame_times[b - 1]
            inside = (times >= t0) & (times <= t1)
            means.append(p[inside].mean(axis=0))
        return np.array(means)
    x = np.diff(rest_means(vo.times, vo.p, rests), axis=0)
    y = np.diff(rest_means(tcp.times, tcp.p, rests), axis=0)
    x = np.vstack([x, np.cross(x[0], x[1]) / np.linalg.norm(x[0])])
    y = np.vstack([y, np.cross(y[0], y[1]) / np.linalg.norm(y[0])])
    U, _, Vt = np.linalg.svd(y.T @ x)
    return U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt


def replay(path: str, variants: list[str], out_json: str | None, matchings: list[str] = ()) -> list[dict]:
    """`matchings`: calibration-section YAML overrides (method, hybrid_mixture, ...) each row's
    trajectory is also matched with, as `rot_deg_by_matching` (the default matching is `rot_deg`)."""
    from hdlr.calibration.matching import calibrate
    from hdlr.calibration.trajectory import PoseTrajectory
    from hdlr.kinematics import rotation_angle
    from hdlr.perception.odometry import RgbdOdometryAccumulator, VisualOdometryConfig
    from hdlr.scenario.task import CalibrationSection

    data = dict(np.load(path))
    t, K, mask = data["t"], data["K"], data["mask"]
    X_BC_true = data["X_BC_true"]
    X_C00 = np.linalg.inv(X_BC_true[0])
    X_C0C_true = np.array([(X_C00 @ X)[:3, 3] for X in X_BC_true])
    tcp = PoseTrajectory(data["tcp_t"], data["tcp_R"], data["tcp_p"])
    rests = _segments(t, tcp.times, tcp.p)
    R_kin = RotationMatrix(data["R_BC_kinematic"])
    sections = {text: yaml_load_typed(schema=CalibrationSection, data=text, defaults=CalibrationSection())
                for text in matchings}

    def by_matching(vo):
        return {text: math.degrees(rotation_angle(R_kin, calibrate(vo, tcp, section).R_BC))
                for text, section in sections.items()}

    results = []
    for text in variants:
        if text == "truth":  # the evaluation's own floor: the true camera motion as the VO
            vo = PoseTrajectory(t + float(data["clock_offset"]), np.array([(X_C00 @ X)[:3, :3] for X in X_BC_true]),
                                X_C0C_true)
            result = calibrate(vo, tcp, CalibrationSection())
            row = {"variant": text, "rot_deg": math.degrees(rotation_angle(R_kin, result.R_BC)),
                   "rot_deg_by_matching": by_matching(vo)}
            print(json.dumps(row))
            results.append(row)
            continue
        config = yaml_load_typed(schema=VisualOdometryConfig, data=text, defaults=VisualOdometryConfig())
        accumulator = RgbdOdometryAccumulator(K, config, mask)
        start = time.perf_counter()
        times, poses = [], []
        for k in range(len(t)):
            status = accumulator.add_frame(data["color"][k], data["depth"][k])
            if status.success:
                times.append(t[k] + float(data["clock_offset"]))
                poses.append(status.X_C0C)
        wall = time.perf_counter() - start
        vo = PoseTrajectory.from_poses(times, poses)
        calibration = dataclasses.replace(CalibrationSection(), odometry=config)
        result = calibrate(vo, tcp, calibration)
        X_vo = np.array([X.translation() for X in poses]) if len(poses) == len(t) else None
        R_vo = [X.rotation() for X in poses]
        rest_R = rest_direction_rotation(vo, tcp, rests, t + float(data["clock_offset"]))
        row = {"variant": text,
               "rest_kabsch_rot_deg": math.degrees(rotation_angle(R_kin, RotationMatrix(rest_R))),
               "frames": len(t), "failures": accumulator.num_failures,
               "odometry_ms_per_frame": 1e3 * wall / len(t),
               "rot_deg": math.degrees(rotation_angle(R_kin, result.R_BC)),
               "rot_deg_by_matching": by_matching(vo),
               "success": bool(result.success),
               "mean_residual_mm": (1e3 * result.residual_mean_abs).round(3).tolist()}
        if X_vo is not None:
            row["drift_mm"] = float(1e3 * np.linalg.norm(X_vo[-1] - X_C0C_true[-1]))
            row["drift_max_mm"] = float(1e3 * np.max(np.linalg.norm(X_vo - X_C0C_true, axis=1)))
            rotation = [math.degrees(rotation_angle(RotationMatrix((X_C00 @ X)[:3, :3]), R))
                        for X, R in zip(X_BC_true, R_vo)]
            row["rotation_drift_deg"], row["rotation_drift_max_deg"] = rotation[-1], max(rotation)
            row["rotation_drift_at_rests_deg"] = [float(np.mean(rotation[a:b])) for a, b in rests]
            worst = int(np.argmax(np.linalg.norm(X_vo - X_C0C_true, axis=1)))
            row["worst_frame"] = worst
            row.update(shape_report(X_vo, X_C0C_true, rests))
        print(json.dumps(row))
        results.append(row)
    if out_json:
        with open(out_json, "w") as f:
            json.dump({"recording": path, "results": results}, f, indent=2)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("--seed", type=int, default=0)
    rec.add_argument("--sensing", default="realistic")
    rec.add_argument("--scenario-text", action="append", default=[])
    rec.add_argument("--campaign-case", default=None, metavar="SEED:CASE",
                     help="the closed loop's calibration path of case CASE of `hdlr campaign --seed SEED`")
    rec.add_argument("--out", required=True)
    rep = sub.add_parser("replay")
    rep.add_argument("recording")
    rep.add_argument("--variant", action="append", default=[])
    rep.add_argument("--json", default=None)
    rep.add_argument("--matching", action="append", default=[],
                     help="calibration YAML (e.g. '{method: kabsch}') to match each trajectory with as well")
    args = parser.parse_args()
    if args.command == "record" and args.campaign_case:
        record_loop(args.campaign_case, args.out, args.scenario_text)
    elif args.command == "record":
        record(args.seed, args.sensing, args.out, args.scenario_text)
    else:
        replay(args.recording, args.variant or ["{}"], args.json, args.matching)


if __name__ == "__main__":
    main()
