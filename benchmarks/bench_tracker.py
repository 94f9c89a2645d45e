"""Accuracy and rate of the contour pose tracker (hdlr.perception.pose_tracker) on a rendered sweep.

The eye-in-hand camera sweeps sideways before the slab at 60 mm/s (2 mm and 0.05 deg of yaw per frame
at 30 Hz), holding the peg, which sways 1.5 mm / 0.3 deg in the camera frame (the boom's bending) at
1 Hz. Frames are ideal flat-shaded ray-cast renders of the BOP meshes (tests/flat_render.py) at
1280x720, through the sensor model (`--sensing realistic`: lens, calibration residual, noise, motion
blur, exposure; the tracker gets the undistorted image and the calibrated intrinsics) or not
(`--sensing ideal`). Both objects start 9 mm / 1.4 deg off. Rate: tracking both objects per frame
(not the render or the sensor model), one thread. Writes benchmarks/results/bench_tracker.json. Run:
    .venv/bin/python benchmarks/bench_tracker.py [--frames 90] [--sensing realistic]
"""

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core: set before numpy / OpenCV load
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from flat_render import H, K, W, render, rotation, sweep  # noqa: E402

from hdlr.kinematics import rotation_angle  # noqa: E402
from hdlr.perception.pose_tracker import ContourTracker, PoseTrackerConfig, track_objects  # noqa: E402

FPS = 30.0
R_SLAB, T_SLAB = rotation([0.1, -0.15, 0.02]), np.array([-60.0, 30.0, 900.0])
R_PEG, T_PEG = rotation([0.22, -0.16, 1.72]), np.array([10.0, 60.0, 460.0])
WRONG = rotation([0.02, 0.01, -0.015]), np.array([3.0, -2.0, 8.0])  # 1.4 deg, 9 mm
VELOCITY_MM = np.array([2.0, 0.3, 0.0])  # per frame
YAW_DEG = 0.05  # per frame


def sequence(frames: int):
    poses = sweep(frames, [0, 0, 0], VELOCITY_MM, R_SLAB, T_SLAB, R_PEG, T_PEG, yaw_deg_per_frame=YAW_DEG)
    for k, p in enumerate(poses):
        phase = 2 * math.pi * k / FPS  # 1 Hz sway of the held peg
        p[1] = (rotation([math.radians(0.3) * math.sin(phase), 0.0, 0.0]) @ R_PEG,
                T_PEG + [1.5 * math.sin(phase), 0.0, 0.0])
    return poses


def camera_images(poses, sensing: str, seed: int):
    """(images, K the tracker uses)."""
    if sensing == "ideal":
        return [render(p)[0] for p in poses], K
    from hdlr.perception.sensor_lens import remap_undistorted, undistortion_maps
    from hdlr.perception.sensor_model import SensorModel, sensor_preset

    model = SensorModel(sensor_preset(sensing), K, W, H, np.random.default_rng(seed))
    K_used, distortion = model.case.K_calibrated, model.case.distortion_calibrated
    maps = undistortion_maps(K_used, distortion, W, H)
    # The camera's velocity in W, expressed in C (nearly W here): the sweep and the yaw rate about y.
    V_WC_C = np.array([0.0, math.radians(YAW_DEG) * FPS, 0.0, *(VELOCITY_MM * FPS / 1000.0)])
    images = []
    for k, p in enumerate(poses):
        rgb, _, depth_mm = render(p)
        color, _ = model.apply(rgb, depth_mm / 1000.0, generator=np.random.default_rng([seed, k]), V_WC_C=V_WC_C)
        images.append(remap_undistorted(color, maps))
    return images, K_used


def errors(obj_id, R, t, truth):
    R_true, t_true = truth
    if obj_id == 1:  # symmetric about its axis: the axes' angle
        angle = math.degrees(math.acos(float(np.clip(R[:, 2] @ R_true[:, 2], -1, 1))))
    else:
        angle = math.degrees(rotation_angle(R_true, R))
    return float(np.linalg.norm(t - t_true)), angle


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--sensing", default="realistic", choices=["ideal", "realistic"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--settle-frames", type=int, default=5, help="frames left out of the medians")
    parser.add_argument("--out", default=str(ROOT / "benchmarks/results/bench_tracker.json"))
    args = parser.parse_args()
    cv2.setNumThreads(1)
    poses = sequence(args.frames)
    started = time.perf_counter()
    images, K_used = camera_images(poses, args.sensing, args.seed)
    render_s = time.perf_counter() - started
    config = PoseTrackerConfig()
    trackers = {i: ContourTracker(i, config) for i in (1, 2)}
    tracks = {i: trackers[i].reinitialize(trackers[i].initial(), WRONG[0] @ poses[0][i][0],
                                          poses[0][i][1] + WRONG[1]) for i in (1, 2)}
    per_frame, rows = [], []
    for k, image in enumerate(images):
        t0 = time.perf_counter()
        tracks = track_objects(trackers, tracks, image, K_used)
        per_frame.append(time.perf_counter() - t0)
        row = {"frame": k, "time_ms": round(1000 * per_frame[-1], 2)}
        for i, name in ((1, "peg"), (2, "slab")):
            e_mm, e_deg = errors(i, tracks[i].R_published, tracks[i].t_published_mm, poses[k][i])
            row[name] = {"error_mm": round(e_mm, 3), "error_deg": round(e_deg, 3), "status": tracks[i].status,
                         "confidence": round(tracks[i].confidence, 3)}
        rows.append(row)
    settled = rows[args.settle_frames:]
    per_object = {}
    for name in ("peg", "slab"):
        e = np.array([[r[name]["error_mm"], r[name]["error_deg"]] for r in settled])
        per_object[name] = {"median_error_mm": float(np.median(e[:, 0])), "median_error_deg": float(np.median(e[:, 1])),
                            "max_error_mm": float(e[:, 0].max()), "max_error_deg": float(e[:, 1].max()),
                            "frames_tracking": sum(r[name]["status"] == "tracking" for r in rows)}
    both = np.array([[r[n]["error_mm"], r[n]["error_deg"]] for r in settled for n in ("peg", "slab")])
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    result = {
        "rate_hz": 1.0 / float(np.median(per_frame)),
        "median_error_mm": float(np.median(both[:, 0])),
        "median_error_deg": float(np.median(both[:, 1])),
        "objects": per_object,
        "rate_note": "both objects per frame, one thread, median frame time; measured under nice -n 19 on a "
                     "machine with two cores busy: a lower bound",
        "frame_time_ms": {"median": 1000 * float(np.median(per_frame)),
                          "p90": 1000 * float(np.percentile(per_frame, 90)), "max": 1000 * float(np.max(per_frame))},
        "resolution": f"{W}x{H} stream, ROI around the predicted silhouette at scale {config.scale}",
        "sensing": args.sensing,
        "renderer": "flat-shaded ray cast of the BOP meshes (tests/flat_render.py)",
        "frames": args.frames, "settle_frames": args.settle_frames, "fps": FPS,
        "motion": "camera sweep 60 mm/s lateral, 9 mm/s vertical, 1.5 deg/s yaw before the slab at 0.9 m; "
                  "peg held at 0.46 m, swaying 1.5 mm / 0.3 deg at 1 Hz",
        "start_error": "9 mm, 1.4 deg on both objects",
        "render_s": render_s,
        "commit": commit, "machine": platform.node(), "per_frame": rows,
    }
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(f"tracker ({args.sensing}, {args.frames} frames): {result['rate_hz']:.1f} Hz (both objects, one thread), "
          f"median error {result['median_error_mm']:.3f} mm / {result['median_error_deg']:.3f} deg")
    for name, o in per_object.items():
        print(f"  {name}: median {o['median_error_mm']:.3f} mm / {o['median_error_deg']:.3f} deg, max "
              f"{o['max_error_mm']:.3f} mm / {o['max_error_deg']:.3f} deg, "
              f"tracking {o['frames_tracking']}/{args.frames}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
